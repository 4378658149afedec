"""mixtune: controller tuning under a plant-interaction budget by mixing
model-based and model-free reinforcement learning."""

__version__ = "0.3.1"

__all__ = ["__version__", "sysid", "Study"]


def __getattr__(name):
    # lazy: `import mixtune` (and the CLI's start) stays cheap
    if name == "sysid":
        from . import sysid

        return sysid
    if name == "Study":
        from .study import Study

        return Study
    raise AttributeError(f"module 'mixtune' has no attribute {name!r}")
