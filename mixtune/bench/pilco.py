"""PILCO on the pendulum swing-up: success rate, trials to success and wall time."""

from __future__ import annotations

import time

import numpy as np

from . import Figure

__all__ = ["run"]


def run(full: bool = False) -> list[Figure]:
    from ..baselines.pilco import PilcoPendulumConfig
    from ..experiments.baselines import _pendulum_task
    from ..experiments.sweep import run_sweep

    seeds, trials = (10, 10) if full else (2, 4)
    cfg = PilcoPendulumConfig(n_trials=trials)
    t0 = time.perf_counter()
    res = run_sweep(_pendulum_task, [(cfg, s) for s in range(seeds)], workers=2, description="PILCO pendulum seeds")
    wall = time.perf_counter() - t0
    ok = [r["first_success"] for r in res if r["first_success"] is not None]
    notes = {"seeds": seeds, "trials": trials, "first_success": [r["first_success"] for r in res],
             "restarts": [r.get("restarts") for r in res]}
    return [
        Figure("pilco", f"swing-ups within {trials} learned trials", len(ok), f"of {seeds} seeds",
               target=9 if full else None, target_is_max=False, notes=notes),
        Figure("pilco", "median learned trials to the first swing-up", float(np.median(ok)) if ok else float("nan"), "trials"),
        Figure("pilco", f"wall time, {seeds} seeds on 2 workers", wall, "s"),
    ]
