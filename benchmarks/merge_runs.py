"""Put one strategy's new runs into a stored sweep's results, and draw its figures again.

A sweep of one strategy on the same seeds gives that strategy's runs exactly as the full sweep
would (every strategy has its own streams, and a variant of ``auto`` runs on ``auto``'s), so a
change to one strategy is measured without running its peers again::

    python benchmarks/merge_runs.py results/mismatch-arx22 /tmp/new-arx22 --strategy auto --keep-old-as auto-declared

``STORED`` and ``NEW`` are folders with a ``results.json`` of the same experiment (``mismatch``,
``mismatch-suite`` or ``peers``) and settings; the strategy's runs in ``STORED`` are replaced by
``NEW``'s (with ``--keep-old-as``, the old ones stay under that name; with ``--as NAME`` the new
runs are stored as strategy ``NAME``, as when a variant became the default; ``--drop NAME``
removes a strategy's stored runs that no code runs any more), the summaries are computed
again as the sweep computes them, and the figures are drawn again. ``STORED`` is rewritten in place
(each file under a temporary name, then renamed).
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
from pathlib import Path

import numpy as np

SAME = {"mismatch": ("case", "N_tot", "runs", "seed", "n_mc"), "mismatch-suite": ("pairs", "seed", "n_mc"),
        "peers": ("runs", "budgets", "seed", "n_mc")}


def _setting(results: dict, key: str):
    settings = results.get("settings", {})
    return settings[key] if key in settings else results.get(key)


def renamed(results: dict, old: str, new: str | None) -> dict:
    """``results`` with strategy ``old``'s runs under the name ``new`` (removed when ``new`` is ``None``)."""
    out = json.loads(json.dumps(results))

    def move(d: dict) -> None:
        runs = d.pop(old, None)
        if new is not None and runs is not None:
            d[new] = runs

    for p in out.get("pairs", []):
        move(p["strategies"])
    if "strategies" in out and isinstance(out["strategies"], dict):
        move(out["strategies"])
    if "runs" in out:
        out["runs"] = [{**r, "strategy": new} if r["strategy"] == old else r for r in out["runs"]
                       if r["strategy"] != old or new is not None]
    for key in ("summary",):
        for fam in out.get(key, {}).values():
            for d in [fam] + [v for v in fam.values() if isinstance(v, dict)]:
                if isinstance(d, dict) and old in d:
                    move(d)
    settings = out.get("settings", {})
    for key in ("strategies", "strategies_merged"):
        if isinstance(settings.get(key), list):
            settings[key] = [n for n in (new if n == old else n for n in settings[key]) if n is not None]
    return out


def merge(stored: dict, new: dict, strategy: str, keep_old_as: str | None = None) -> dict:
    """``stored`` with ``strategy``'s runs taken from ``new`` (the old ones kept as ``keep_old_as``)."""
    kind = stored["experiment"]
    if new["experiment"] != kind:
        raise SystemExit(f"the new results are of {new['experiment']!r}, the stored ones of {kind!r}")
    for key in SAME[kind]:
        if _setting(stored, key) != _setting(new, key):
            raise SystemExit(f"{key} differs: stored {_setting(stored, key)!r}, new {_setting(new, key)!r}")
    if kind == "mismatch":
        return _merge_mismatch(stored, new, strategy, keep_old_as)
    if kind == "mismatch-suite":
        return _merge_suite(stored, new, strategy, keep_old_as)
    return _merge_peers(stored, new, strategy, keep_old_as)


def _merge_mismatch(stored, new, strategy, keep_old_as):
    from scipy import stats

    out = json.loads(json.dumps(stored))
    strategies = out["strategies"]
    if keep_old_as:
        strategies[keep_old_as] = strategies[strategy]
    strategies[strategy] = new["strategies"][strategy]
    if strategy == "auto" and new.get("example_run") is not None:
        out["example_run"] = new["example_run"]
    if "auto" in strategies:
        a = np.array(strategies["auto"]["regret"])
        out["auto_less_than_p"] = {n: float(stats.mannwhitneyu(a, np.array(s["regret"]), alternative="less").pvalue)
                                   for n, s in strategies.items() if n != "auto"}
    mixed = [n for n in strategies if n.startswith("mixed-")]
    out["best_mixed"] = min(mixed, key=lambda n: strategies[n]["summary"]["median"]) if mixed else None
    out["settings"]["strategies_merged"] = sorted({*out["settings"].get("strategies_merged", []), strategy})
    return out


def _merge_suite(stored, new, strategy, keep_old_as):
    from mixtune.experiments.suite import _summary

    out = json.loads(json.dumps(stored))
    fresh = {p["index"]: p for p in new["pairs"]}
    for p in out["pairs"]:
        if p["index"] not in fresh or fresh[p["index"]]["pair"] != p["pair"]:
            raise SystemExit(f"pair {p['index']} is not the same pair in both")
        if keep_old_as:
            p["strategies"][keep_old_as] = p["strategies"][strategy]
        p["strategies"][strategy] = fresh[p["index"]]["strategies"][strategy]
    names = list(out["pairs"][0]["strategies"])
    for fam in out["summary"]:
        ps = [p for p in out["pairs"] if fam == "all" or p["pair"]["family"] == fam]
        summary = {n: _summary([p["strategies"][n]["regret"] for p in ps]) for n in names}
        summary["queries_over_limit"] = {n: int(sum(p["strategies"][n]["queries_over_limit"] for p in ps)) for n in names}
        summary["band_coverage"] = {n: float(np.mean([p["strategies"][n]["in_band"] for p in ps])) for n in names}
        out["summary"][fam] = summary
    out["settings"]["strategies"] = names
    out["settings"]["strategies_merged"] = sorted({*out["settings"].get("strategies_merged", []), strategy})
    return out


def _merge_peers(stored, new, strategy, keep_old_as):
    from mixtune.experiments.peers import curves, sample_ratio, samples_to

    out = json.loads(json.dumps(stored))
    old = [r for r in out["runs"] if r["strategy"] == strategy]
    runs = [r for r in out["runs"] if r["strategy"] != strategy]
    runs += [r for r in new["runs"] if r["strategy"] == strategy]
    if keep_old_as:
        runs += [{**r, "strategy": keep_old_as} for r in old]
    names = list(dict.fromkeys(r["strategy"] for r in out["runs"]))
    names += [n for n in (strategy, keep_old_as) if n and n not in names]
    budgets = out["settings"]["budgets"]
    config = argparse.Namespace(strategies=names, budgets=budgets)
    out["runs"] = runs
    out["curves"] = curves(runs, config)
    out["samples_to_target"] = {s: samples_to(budgets, [p["median"] for p in c]) for s, c in out["curves"].items()}
    a = out["samples_to_target"].get("auto")
    out["auto_ratio"] = {s: sample_ratio(v, a) for s, v in out["samples_to_target"].items()
                         if a is not None and s != "auto"}
    out["settings"]["strategies_merged"] = sorted({*out["settings"].get("strategies_merged", []), strategy})
    return out


class _Folder:
    """What the experiments' figure functions write into (``figure``), a temporary folder."""

    def __init__(self, path: Path):
        self.path = path

    def figure(self, fig, name: str, **kw):
        from mixtune._files import save_figure

        save_figure(fig, self.path / name, **kw)


def figures(results: dict, folder: Path) -> None:
    kind = results["experiment"]
    if kind == "mismatch":
        from mixtune.experiments.mismatch import mismatch_figures as draw
    elif kind == "mismatch-suite":
        from mixtune.experiments.suite import suite_figures as draw
    else:
        from mixtune.experiments.peers import curves_figure as draw
    draw(results, _Folder(folder))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("stored", type=Path)
    ap.add_argument("new", type=Path)
    ap.add_argument("--strategy", required=True)
    ap.add_argument("--keep-old-as", default=None)
    ap.add_argument("--as", dest="as_name", default=None, help="store the new runs under this strategy name")
    ap.add_argument("--drop", action="append", default=[], help="remove this strategy's stored runs (repeatable)")
    args = ap.parse_args(argv)
    for folder in (args.stored, args.new):
        if not (folder / "results.json").is_file():
            raise SystemExit(f"{folder} holds no results.json; give a sweep's output folder")
    stored = json.loads((args.stored / "results.json").read_text())
    new = json.loads((args.new / "results.json").read_text())
    if not any(args.strategy == r.get("strategy") for r in new.get("runs", [])) and \
            args.strategy not in new.get("strategies", {}) and \
            not any(args.strategy in p["strategies"] for p in new.get("pairs", [])):
        raise SystemExit(f"--strategy {args.strategy!r} has no runs in {args.new}")
    for name in args.drop:
        stored = renamed(stored, name, None)
    strategy = args.strategy
    if args.as_name:
        new, strategy = renamed(new, strategy, args.as_name), args.as_name
    merged = merge(stored, new, strategy, args.keep_old_as)
    with tempfile.TemporaryDirectory(dir=args.stored) as tmp:
        tmp = Path(tmp)
        (tmp / "results.json").write_text(json.dumps(merged, indent=1))
        figures(merged, tmp)
        for f in sorted(tmp.iterdir()):
            shutil.move(str(f), str(args.stored / (f.name + ".tmp")))
            (args.stored / (f.name + ".tmp")).replace(args.stored / f.name)
            print("wrote", args.stored / f.name)


if __name__ == "__main__":
    main()
