import shutil
import tomllib
from pathlib import Path

import pytest

from mixtune.study import TEMPLATE, parse_config

FIXTURE = Path(__file__).parent / "data" / "schema1.db"


def config_dict(changes=None):
    cfg = tomllib.loads(TEMPLATE)
    for (section, key), value in (changes or {}).items():
        if value is None:
            cfg[section].pop(key, None)
        else:
            cfg.setdefault(section, {})[key] = value
    return cfg


@pytest.fixture
def small_config():
    """The template (the prototype, mixed-2) with 50 sampled models."""
    return parse_config(config_dict({("model", "n_mc"): 50}))


@pytest.fixture
def schema1_store(tmp_path):
    """A copy of the store written by the first schema (identify told, a query cancelled, one told, one pending)."""
    p = tmp_path / "schema1.db"
    shutil.copy(FIXTURE, p)
    return p
