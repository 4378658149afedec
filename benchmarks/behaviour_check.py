"""Behaviour check: the same seeds give the same theta* before and after a refactor.

Runs, through the CLI (a new process each, as an engineer drives it), the prototype sweep,
each mismatch case and the PI controllers task, collects every strategy's ``theta*`` run by
run, and writes them to one JSON file; ``--compare BEFORE.json`` then reports every
``theta*`` that moved (exit 1 if any did).

    python benchmarks/behaviour_check.py --out benchmarks/results/behaviour/before.json
    python benchmarks/behaviour_check.py --out /tmp/after.json --compare benchmarks/results/behaviour/before.json
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

SWEEPS = {
    "prototype": ["reproduce", "prototype"],
    "mismatch-prototype": ["reproduce", "mismatch", "--case", "prototype"],
    "mismatch-arx22": ["reproduce", "mismatch", "--case", "arx22"],
    "mismatch-saturation": ["reproduce", "mismatch", "--case", "saturation"],
    "mismatch-drift": ["reproduce", "mismatch", "--case", "drift"],
    "controllers-pi": ["reproduce", "controllers", "--task", "pi"],
}


def theta_stars(results: dict) -> dict:
    """``{strategy: [theta* of each run]}`` from a sweep's ``results.json``."""
    return {name: s["theta_star"] for name, s in results["strategies"].items()}


def run(names, runs: int, workers: int, seed: int) -> dict:
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name in names:
            folder = Path(tmp) / name
            cmd = [sys.executable, "-m", "mixtune", *SWEEPS[name], "--runs", str(runs), "--seed", str(seed),
                   "--workers", str(workers), "--out", str(folder)]
            print(" ".join(cmd[2:]), flush=True)
            subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
            out[name] = theta_stars(json.loads((folder / "results.json").read_text()))
    return {"runs": runs, "seed": seed, "sweeps": out}


def compare(before: dict, after: dict) -> list[str]:
    moved = []
    for sweep, strategies in before["sweeps"].items():
        got = after["sweeps"].get(sweep)
        if got is None:
            moved.append(f"{sweep}: not run")
            continue
        for name, thetas in strategies.items():
            if got.get(name) != thetas:
                n = sum(a != b for a, b in zip(thetas, got.get(name) or [None] * len(thetas)))
                moved.append(f"{sweep} {name}: {n} of {len(thetas)} runs moved")
    return moved


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--compare", type=Path)
    p.add_argument("--runs", type=int, default=20)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--only", default=",".join(SWEEPS), help="comma-separated sweeps: " + ", ".join(SWEEPS))
    a = p.parse_args(argv)
    result = run(a.only.split(","), a.runs, a.workers, a.seed)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(result, indent=1))
    if a.compare is None:
        return 0
    before = json.loads(a.compare.read_text())
    before["sweeps"] = {k: v for k, v in before["sweeps"].items() if k in result["sweeps"]}
    moved = compare(before, result)
    n = sum(len(t) for s in before["sweeps"].values() for t in s.values())
    print(f"{n} theta* compared; " + ("all identical" if not moved else f"{len(moved)} strategies moved:"))
    for m in moved:
        print("  " + m)
    return 1 if moved else 0


if __name__ == "__main__":
    sys.exit(main())
