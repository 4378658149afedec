"""The stored state changes no result: the mismatch and controllers sweeps run twice on the same
seeds, once with every study in memory and once through a study file driven as ``mixtune study
ask`` / ``tell`` drive one (the store opened and the strategy built again for every command, which
reads what earlier tells kept: the next proposal, ``theta*``, the GP fits, the sampled models'
curves). Prints, per sweep and strategy, in how many runs ``theta*`` and the band are the same to the
last digit, and the wall time of both ways; writes ``benchmarks/results/stored_state.json``.

    python benchmarks/stored_state.py [--runs-mismatch 20] [--runs-controllers 10] [--workers 2]
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np
from rich.table import Table

from mixtune.bench import machine
from mixtune.bench.report import console
from mixtune.experiments.controllers import ControllersConfig, run_controllers
from mixtune.experiments.mismatch import MismatchConfig, run_mismatch

#: the README's columns of the mismatch table
MISMATCH_STRATEGIES = ("auto", "model-based", "model-free", "bo-plant", "safeopt")


def compare(memory: dict, stored: dict) -> dict:
    """Per strategy: runs whose theta* and band are identical, the largest difference of theta*."""
    out = {}
    for name, m in memory["strategies"].items():
        s = stored["strategies"][name]
        same = [a == b and ba == bb for a, b, ba, bb in zip(m["theta_star"], s["theta_star"], m["band"], s["band"])]
        diff = float(np.max(np.abs(np.subtract(m["theta_star"], s["theta_star"]))))
        out[name] = {"runs": len(same), "identical": int(sum(same)), "max_theta_difference": diff,
                     "same_queries": m["queries"] == s["queries"]}
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs-mismatch", type=int, default=20)
    ap.add_argument("--runs-controllers", type=int, default=10)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--cases", default="prototype,arx22,saturation,drift")
    ap.add_argument("--tasks", default="pi,cartpole")
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "stored_state.json")
    args = ap.parse_args(argv)
    sweeps = {}
    with tempfile.TemporaryDirectory() as tmp:
        for case in filter(None, args.cases.split(",")):
            res = {}
            for through in (False, True):
                config = MismatchConfig(case=case, runs=args.runs_mismatch, strategies=MISMATCH_STRATEGIES,
                                        through_store=through)
                res[through] = run_mismatch(config, Path(tmp) / f"m-{case}-{through}", workers=args.workers)
            sweeps[f"mismatch {case}"] = {"runs": args.runs_mismatch, "strategies": compare(res[False], res[True]),
                                          "wall_s_memory": res[False]["settings"]["wall_time_s"],
                                          "wall_s_store": res[True]["settings"]["wall_time_s"]}
        for task in filter(None, args.tasks.split(",")):
            res = {}
            for through in (False, True):
                config = ControllersConfig(task=task, runs=args.runs_controllers, through_store=through)
                res[through] = run_controllers(config, Path(tmp) / f"c-{task}-{through}", workers=args.workers)
            sweeps[f"controllers {task}"] = {"runs": args.runs_controllers,
                                             "strategies": compare(res[False], res[True]),
                                             "wall_s_memory": res[False]["settings"]["wall_time_s"],
                                             "wall_s_store": res[True]["settings"]["wall_time_s"]}
    table = Table(title="theta* and band with the state kept in the store against in memory (same seeds)")
    for col in ("sweep", "strategy", "identical runs", "largest theta* difference", "same queries", "wall s (memory / store)"):
        table.add_column(col)
    for sweep, r in sweeps.items():
        for name, c in r["strategies"].items():
            table.add_row(sweep, name, f"{c['identical']} of {c['runs']}", f"{c['max_theta_difference']:.3g}",
                          str(c["same_queries"]), f"{r['wall_s_memory']:.0f} / {r['wall_s_store']:.0f}")
    console().print(table)
    result = {"machine": machine(), "workers": args.workers, "sweeps": sweeps}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp_out = args.out.with_suffix(".json.tmp")
    tmp_out.write_text(json.dumps(result, indent=1))
    tmp_out.replace(args.out)
    return result


if __name__ == "__main__":
    main()
