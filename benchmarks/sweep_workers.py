"""Wall time of the prototype sweep in process vs on a 2-worker Dask LocalCluster.

Runs the same sweep (same seed) with ``workers=1`` and ``workers=2``, prints both
wall times and their ratio, and checks that the results are identical.

    python benchmarks/sweep_workers.py [--runs 200]
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

from mixtune.experiments.prototype import PrototypeConfig, run_prototype


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--runs", type=int, default=200)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for workers in (1, 2):
            res = run_prototype(PrototypeConfig(runs=args.runs, seed=args.seed), Path(tmp) / f"w{workers}", workers=workers)
            out[workers] = res
    t1, t2 = (out[w]["settings"].pop("wall_time_s") for w in (1, 2))
    for w in (1, 2):
        out[w]["settings"].pop("workers")
    same = json.dumps(out[1], sort_keys=True) == json.dumps(out[2], sort_keys=True)
    print(f"prototype sweep, {args.runs} runs: 1 worker {t1:.1f} s, 2 workers {t2:.1f} s, ratio {t1 / t2:.2f}x; "
          f"identical results: {same}")


if __name__ == "__main__":
    main()
