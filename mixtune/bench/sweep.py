"""The prototype sweep: in process vs 2 Dask workers, and on a ``LocalCluster`` passed by address."""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

from . import Figure

__all__ = ["run", "compare"]


def _strip(res):
    res = json.loads(json.dumps(res))
    for key in ("wall_time_s", "workers"):
        res["settings"].pop(key, None)
    res.pop("out_dir", None)
    return res


def compare(runs: int, seed: int = 0) -> dict:
    """Wall times of the same sweep with 1 worker, 2 workers and an external 2-worker cluster."""
    import dask
    from dask.distributed import LocalCluster

    from ..experiments.prototype import PrototypeConfig, run_prototype
    from ..experiments.sweep import WORKER_CONFIG

    out, walls = {}, {}
    with tempfile.TemporaryDirectory() as tmp:
        for label, kw in (("1", {"workers": 1}), ("2", {"workers": 2})):
            res = run_prototype(PrototypeConfig(runs=runs, seed=seed), Path(tmp) / f"w{label}", **kw)
            walls[label] = res["settings"]["wall_time_s"]
            out[label] = _strip(res)
        # as a user would start it, with the settings the README recommends
        with dask.config.set(WORKER_CONFIG), LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                                          dashboard_address=":0") as cluster:
            res = run_prototype(PrototypeConfig(runs=runs, seed=seed), Path(tmp) / "addr", scheduler=cluster.scheduler_address)
            walls["address"] = res["settings"]["wall_time_s"]
            out["address"] = _strip(res)
    same = json.dumps(out["1"], sort_keys=True) == json.dumps(out["2"], sort_keys=True) == json.dumps(out["address"], sort_keys=True)
    return {"runs": runs, "walls": walls, "identical": same}


def run(full: bool = False) -> list[Figure]:
    res = compare(200 if full else 24)
    w = res["walls"]
    notes = {"runs": res["runs"], "identical_results": res["identical"]}
    return [
        Figure("sweep", f"{res['runs']}-run prototype sweep, 2 workers (LocalCluster)", w["2"], "s", "1 worker, in process",
               w["1"], w["1"] / w["2"], notes=notes),
        Figure("sweep", "speed-up on 2 workers", w["1"] / w["2"], "x", target=1.8, target_is_max=False, notes=notes),
        Figure("sweep", "speed-up on a user's 2-worker LocalCluster passed by address", w["1"] / w["address"], "x",
               target=1.8, target_is_max=False, notes=notes),
    ]
