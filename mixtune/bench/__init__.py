"""Benchmarks: every speed and accuracy figure the README states, each beside a peer.

Each benchmark is a function ``run(full: bool) -> list[Figure]``. ``mixtune bench``
runs them all (quick sizes by default, ``--full`` for the README's sizes) and writes
one JSON with every figure, its peer, the ratio and the target, so a regression
shows in one command. The scripts in ``benchmarks/`` print the same figures as tables.
"""

from __future__ import annotations

import json
import os
import platform
import time
from dataclasses import asdict, dataclass, field
from typing import Callable

__all__ = ["Figure", "BENCHMARKS", "run_benchmarks", "machine", "timed"]


@dataclass
class Figure:
    """One measured figure.

    ``ratio`` is ``peer_value / value`` for times (higher: we are faster) and is set by the
    benchmark; ``target`` is the stated bound and ``met`` whether the value satisfies it.
    """

    benchmark: str
    name: str
    value: float
    unit: str
    peer: str | None = None
    peer_value: float | None = None
    ratio: float | None = None
    target: float | None = None
    target_is_max: bool = True
    notes: dict = field(default_factory=dict)

    @property
    def met(self) -> bool | None:
        if self.target is None:
            return None
        return self.value <= self.target if self.target_is_max else self.value >= self.target

    def as_dict(self) -> dict:
        d = asdict(self)
        d["met"] = self.met
        return d


def timed(fn, repeat: int = 1):
    """Best-of-``repeat`` wall time of ``fn()`` and its last result."""
    best, out = float("inf"), None
    for _ in range(max(1, repeat)):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def machine() -> dict:
    """What the figures were measured on."""
    import numpy
    import scipy

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next((line.split(":", 1)[1].strip() for line in f if line.startswith("model name")), cpu)
    except OSError:
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version(),
            "numpy": numpy.__version__, "scipy": scipy.__version__, "platform": platform.platform()}


def _registry() -> dict[str, Callable[[bool], list[Figure]]]:
    from . import dashboard, engine, fusion, pilco, study, sweep, sysid

    return {"sysid-speed": sysid.speed, "sysid-accuracy": sysid.accuracy, "mc-engine": engine.run,
            "fusion-acquisition": fusion.run, "answer-time": study.run, "answer-time-cli": study.cli, "sweep": sweep.run,
            "pilco": pilco.run, "dashboard": dashboard.run}


#: Benchmark names, in the order ``mixtune bench`` runs them.
BENCHMARKS = ("sysid-speed", "sysid-accuracy", "mc-engine", "fusion-acquisition", "answer-time", "answer-time-cli",
              "sweep", "pilco", "dashboard")


def run_benchmarks(names=None, full: bool = False, progress: Callable[[str], None] | None = None) -> dict:
    """Run the named benchmarks (all by default) and collect their figures in one JSON-ready dict."""
    reg = _registry()
    names = list(BENCHMARKS if not names else names)
    figures, walls = [], {}
    for name in names:
        if progress:
            progress(name)
        t0 = time.perf_counter()
        figures.extend(reg[name](full))
        walls[name] = round(time.perf_counter() - t0, 2)
    return {"full": full, "machine": machine(), "wall_s": walls, "figures": [f.as_dict() for f in figures]}


def dumps(result: dict) -> str:
    return json.dumps(result, indent=2, default=float)
