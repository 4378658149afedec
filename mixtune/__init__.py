"""mixtune: controller tuning under a plant-interaction budget by mixing
model-based and model-free reinforcement learning."""

__version__ = "0.1.0"

from . import sysid  # noqa: E402
from .study import Study  # noqa: E402

__all__ = ["__version__", "sysid", "Study"]
