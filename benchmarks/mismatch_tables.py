"""The README's tables for ``mixtune reproduce mismatch``, from its ``results.json`` files.

    python benchmarks/mismatch_tables.py benchmarks/results/mismatch-{prototype,arx22,saturation,drift}

prints, per case, the table of every strategy (median, IQR and p90 of the regret, queries
over the cost limit, one-sided Mann-Whitney p for ``auto`` lower) and then the table of the
targets, so that the README's numbers are the files' numbers.
"""

from __future__ import annotations

import json
import sys
from collections import Counter
from pathlib import Path

LABELS = {
    "model-based": "model-based (6-point grid, thesis)",
    "model-based-dense": "model-based (101-point grid)",
    "model-free": "model-free, 4 uniform queries",
    "bo-plant": "BO on the plant (4 queries)",
    "auto": "**auto** (the default)",
    "auto-fixed": "auto, fixed split 50 + 3 queries",
    "auto-density": "auto, model-density placement",
    "auto-total": "auto, safe set judged by the acquisition's GP (no shape guard)",
    "auto-cost": "auto, model judged by the queries' costs alone",
    "auto-own": "auto, each query's own variance (5.36), no model floor",
    "auto-floored": "auto, each query's own variance (5.36) floored by the model's run-to-run spread",
    "auto-sim": "auto, outputs' noise the in-sample residual",
    "auto-linear": "auto, no search for actuator limits (`find_limits=False`)",
    "auto-limits": "auto, told the actuator limits",
    "model-based-limits": "model-based (6 points), told the actuator limits",
    "model-based-dense-limits": "model-based (101 points), told the actuator limits",
    "safeopt": "SafeOpt on the plant",
    "simc": "SIMC rule on the identified model",
    "relay": "relay + Ziegler-Nichols PI",
}
TRUE_TARGET_CASES = ("prototype", "arx22", "saturation")


def pct(x: float, digits: int = 3) -> str:
    return f"{100 * x:.{digits}f} %"


def coverage(v: dict) -> str:
    """The share of runs whose 95 % band held the true cost (blank for results that did not record it)."""
    return "" if v.get("band_coverage") is None else f"{v['band_coverage']:.0%}"


def case_table(d: dict) -> str:
    s, st = d["strategies"], d["settings"]
    exact = d["true_cost"]["exact"]
    jopt = f"J_opt = {d['j_opt']:.4f} at theta = {d['theta_opt']:.4f}"
    if not exact:
        jopt += f" (Monte Carlo with common random numbers, largest standard error {d['true_cost']['max_standard_error']:.4f})"
    lines = [f"**{d['case']}**: {d['description']}. {jopt}; cost limit {st['cost_limit']:.2f}; "
             f"{st['runs']} runs, {st['wall_time_s']:.0f} s on {st['workers']} workers. Best fixed mixed: {d['best_mixed']}.",
             "", "| strategy | median regret | IQR | p90 | queries over the limit (runs) | band coverage | "
             "auto lower, MWU p |", "|---|---|---|---|---|---|---|"]
    for name, v in s.items():
        sm = v["summary"]
        p = d["auto_less_than_p"].get(name)
        lines.append(f"| {LABELS.get(name, name)} | {pct(sm['median'])} | {pct(sm['iqr'])} | {pct(sm['p90'])} | "
                     f"{v['unsafe_queries']} ({v['runs_with_unsafe_query']}) | {coverage(v)} | "
                     f"{'' if p is None else f'{p:.2g}'} |")
    if "auto" in s:
        per_run = Counter(len(q) for q in s["auto"]["queries"])
        lines += ["", f"auto's surrogate: {s['auto']['surrogates']}; queries per run: {dict(sorted(per_run.items()))}"]
    return "\n".join(lines)


def targets_table(results: dict) -> str:
    def med(d, n):
        return d["strategies"][n]["summary"]["median"]

    def p90(d, n):
        return d["strategies"][n]["summary"]["p90"]

    def verdict(ok: bool, text: str) -> str:
        return f"{'met' if ok else 'missed'}: {text}"

    cases = list(results)
    rows = {k: [] for k in ("median", "p90", "cut", "bo", "case1", "safe")}
    for c in cases:
        d = results[c]
        # model-based only: the better of its two grids, statistic by statistic (the stricter target)
        mb = [n for n in ("model-based", "model-based-dense") if n in d["strategies"]]
        mb_med, mb_p90 = min(med(d, n) for n in mb), min(p90(d, n) for n in mb)
        better = min(mb_med, med(d, "model-free"))
        better_p90 = min(mb_p90, p90(d, "model-free"))
        a, a90 = med(d, "auto"), p90(d, "auto")
        thesis = min(med(d, "model-based"), med(d, "model-free")), min(p90(d, "model-based"), p90(d, "model-free"))
        for key, mine, best, alone in (("median", a, better, thesis[0]), ("p90", a90, better_p90, thesis[1])):
            text = verdict(mine <= best, f"{pct(mine)} vs {pct(best)}")
            if (mine <= best) != (mine <= alone):  # the two model-based grids give different verdicts
                text += f" (101-point grid; {'met' if mine <= alone else 'missed'} against the thesis's grid, {pct(alone)})"
            rows[key].append(text)
        if c == "prototype":
            rows["cut"].append("-")
            rows["bo"].append("-")
            rows["case1"].append(f"median {'met' if a <= 5e-4 else 'missed'} ({pct(a)}), "
                                 f"p90 {'met' if a90 <= 2e-3 else 'missed'} ({pct(a90)})")
        else:
            cut = mb_med / 5
            rows["cut"].append(verdict(a <= cut, f"{pct(a, 2)} vs {pct(cut, 2)}"))
            mwu = d["auto_less_than_p"].get("bo-plant")
            rows["bo"].append(verdict(a < med(d, "bo-plant"), f"{pct(a, 3)} vs {pct(med(d, 'bo-plant'), 3)}")
                              + f" (p90 {pct(a90, 1)} vs {pct(p90(d, 'bo-plant'), 1)}; auto lower, MWU p = {mwu:.2g})")
            rows["case1"].append("-")
        n_q = sum(len(q) for q in d["strategies"]["auto"]["queries"])
        over = d["strategies"]["auto"]["unsafe_queries"]
        rows["safe"].append(verdict(over == 0, f"{over} of {n_q}") if c in TRUE_TARGET_CASES
                            else f"(not a target) {over} of {n_q}")
    names = {"median": "auto median <= better of model-based / model-free",
             "p90": "auto p90 <= better p90",
             "cut": "cases 2-4: median <= model-based's / 5",
             "bo": "cases 2-4: beats BO on the plant (median)",
             "case1": "case 1: median <= 0.05 %, p90 <= 0.2 %",
             "safe": "no query over the limit (cases 1-3)"}
    lines = ["| target | " + " | ".join(cases) + " |", "|---" * (len(cases) + 1) + "|"]
    lines += [f"| {names[k]} | " + " | ".join(v) + " |" for k, v in rows.items()]
    return "\n".join(lines)


def main(folders) -> None:
    results = {}
    for f in folders:
        d = json.loads((Path(f) / "results.json").read_text())
        results[d["case"]] = d
        print(case_table(d), end="\n\n")
    if all(c in results and "auto" in results[c]["strategies"] for c in ("prototype",)):
        print(targets_table(results))


if __name__ == "__main__":
    main(sys.argv[1:])
