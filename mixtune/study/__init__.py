"""Ask/tell tuning studies on an embedded SQLite store."""

from .config import TEMPLATE, StudyConfig, load_config, parse_config
from .store import SCHEMA_VERSION, Store
from .study import Study

__all__ = ["Study", "Store", "StudyConfig", "load_config", "parse_config", "TEMPLATE", "SCHEMA_VERSION"]
