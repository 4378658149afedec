import shutil
import tomllib
from pathlib import Path

import pytest

from mixtune.study import TEMPLATE, parse_config

FIXTURE = Path(__file__).parent / "data" / "schema1.db"
#: config changes that select the thesis's mixed-2 split instead of the default auto
MIXED2 = {("strategy", "name"): "mixed", ("strategy", "n_queries"): 2, ("strategy", "acquisition"): None}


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
    """The template (the prototype, the default auto strategy) with 50 sampled models."""
    return parse_config(config_dict({("model", "n_mc"): 50}))


@pytest.fixture
def schema1_store(tmp_path):
    """A copy of the store written by the first schema (identify told, a query cancelled, one told, one pending)."""
    p = tmp_path / "schema1.db"
    shutil.copy(FIXTURE, p)
    return p


@pytest.fixture
def mixed2_config():
    """The template with the thesis's mixed-2 split (identify 100, two uniform queries), 50 sampled models."""
    return parse_config(config_dict({("model", "n_mc"): 50, **MIXED2}))
