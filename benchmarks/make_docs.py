"""Write ``docs/results.md`` from the files under ``benchmarks/results``.

    python benchmarks/make_docs.py            # writes docs/results.md
    python benchmarks/make_docs.py --check    # exit 1 if docs/results.md is not what the files give

Every number in the page comes from a ``results.json`` (a sweep) or ``bench-full.json``
(``mixtune bench --full``); the figures are the PNGs the sweeps wrote beside them.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from mismatch_tables import LABELS, case_table, coverage, pct, targets_table

ROOT = Path(__file__).resolve().parent
RESULTS = ROOT / "results"
DOCS = ROOT.parent / "docs"
CASES = ("prototype", "arx22", "saturation", "drift")
TASKS = ("pi", "pid", "cartpole")


def _load(folder: Path) -> dict | None:
    f = folder / "results.json"
    return json.loads(f.read_text()) if f.is_file() else None


def _figures(folder: Path) -> list[str]:
    return [f"![{folder.name} {p.stem}](../benchmarks/results/{folder.name}/{p.name})" for p in sorted(folder.glob("*.png"))]


def mismatch_section() -> list[str]:
    out = ["## When the model is wrong: `mixtune reproduce mismatch --case CASE`", "",
           "Regret `J(theta*) / J_opt - 1` of every strategy, the queries whose true cost is over the cost limit "
           "(2 x the true cost of the open loop), and the one-sided Mann-Whitney p of `auto` lower.", ""]
    results = {}
    for case in CASES:
        d = _load(RESULTS / f"mismatch-{case}")
        if d is None:
            continue
        results[case] = d
        out += [f"### {case}", "", case_table(d), ""]
        if "band_coverage" not in next(iter(d["strategies"].values())):
            out += ["Measured by mixtune 0.1.0: its BO row is that of BO before 0.2.0 (which could ask the same theta "
                    "again); the other strategies decide as in 0.2.0 (their theta* agree with a 0.2.0 run to floating-point "
                    "differences, below the digits shown).", ""]
        if "auto-declared" in d["strategies"]:
            out += ["`auto-declared` is `auto` with the declared model kept where it misses its data "
                    "(`reference_model = false`), the output noise taken for white (`coloured_noise = false`) and no "
                    "gain correction (`gain_correction = false`), on `auto`'s random streams; the other variants of "
                    "`auto` in this table ran with those three too. These variants and the mixed-k splits "
                    "ran as the suite's variants did: they " + EARLIER_SEARCH_NOTE
                    .replace(", so it is not compared pair by pair with `auto`", "") + ".", ""]
        limits = d["strategies"].get("auto", {}).get("limits_found")
        if limits:
            found = [x for x in limits if x]
            out += [f"auto found actuator limits in {len(found)} of {len(limits)} runs.", ""]
        out += _figures(RESULTS / f"mismatch-{case}") + [""]
    if "prototype" in results:
        out += ["### Targets", "", targets_table(results), ""]
    return out


def suite_section() -> list[str]:
    d = _load(RESULTS / "mismatch-suite")
    if d is None:
        return []
    st = d["settings"]
    names = [n for n in next(iter(d["summary"].values())) if n not in ("queries_over_limit", "band_coverage")]
    out = ["## A distribution of wrong models: `mixtune reproduce mismatch --suite random`", "",
           f"{st['pairs']} plant/model pairs, seed {st['seed']} (held out: nothing was tuned on it), N_MC = {st['n_mc']}, "
           f"{st['wall_time_s']:.0f} s on {st['workers']} workers. Families:", ""]
    out += [f"* `{f}`: {text}" for f, text in d["families"].items()]
    out += ["", "Regret of theta*, median / p90, and (queries over the cost limit, runs whose 95 % band held the "
            "true cost):", "", "| family (pairs) | " + " | ".join(names) + " |", "|---" * (len(names) + 1) + "|"]
    for fam, s in d["summary"].items():
        n = s[names[0]]["n"]
        cov = s.get("band_coverage", {})
        out.append(f"| {fam} ({n}) | " + " | ".join(
            f"{pct(s[k]['median'], 2)} / {pct(s[k]['p90'], 1)} ({s['queries_over_limit'][k]}"
            + (f", {cov[k]:.0%}" if k in cov else "") + ")" for k in names) + " |")
    pairs = d["pairs"]
    better = sum(p["strategies"]["auto"]["regret"] <= min(p["strategies"]["model-based"]["regret"],
                                                          p["strategies"]["model-free"]["regret"]) + 1e-12 for p in pairs)
    out += ["", f"auto is at least as good as the better of model-based and model-free on {better} of {len(pairs)} pairs."]
    options = {"noisecorrected": "`noise_correction = true` (where the queries' outputs are quieter than the model's "
                                 "noise says, the sampled models run with the noise they show)",
               "nogain": "`gain_correction = false` (the sampled models keep their identified gain whatever the "
                         "queries' gain check finds)",
               "white": "`coloured_noise = false` and `gain_correction = false` (the checks take the output noise for "
                        "white)",
               "declared": "`reference_model = false` (a model that misses its data kept as declared)",
               "weighed": '`trust = "weighed"` and `confirm = "tested"` (without `reference_veto`)',
               "guarded": '`trust = "guarded"` and `confirm = "tested"` (without `reference_veto`)',
               "noreference": "`reference_veto = False`"}
    for variant, what in options.items():
        if f"auto-{variant}" not in names:
            continue
        base = _base(names, variant)
        a = [p["strategies"][base]["regret"] for p in pairs]
        w = [p["strategies"][f"auto-{variant}"]["regret"] for p in pairs]
        kept = {"auto": "", "auto-nogain": "", "auto-white": ", `coloured_noise = false` and `gain_correction = false`",
                "auto-declared": ", `reference_model = false`, `coloured_noise = false` and `gain_correction = false`"}[base]
        if base == "auto" and variant in EARLIER_SEARCH:
            out += ["", f"`auto-{variant}` is `auto` with {what}; its runs {EARLIER_SEARCH_NOTE}."]
            continue
        out += ["", f"`auto-{variant}` is `auto` with {what}{kept} on the same random streams, so it is compared with "
                f"`{base}` pair by pair: it is better on {sum(y < x - 1e-9 for x, y in zip(a, w))} "
                f"pairs, worse on {sum(y > x + 1e-9 for x, y in zip(a, w))} and the same on the others."]
    out += [""] + _figures(RESULTS / "mismatch-suite") + [""]
    return out


#: variants of ``auto`` whose runs in the stored sweeps kept the declared model (``reference_model = false``)
DECLARED_RUNS = ("weighed", "guarded", "noreference")


#: variants of ``auto`` whose runs in the stored sweeps took the output noise for white without a gain correction
#: (``coloured_noise = false``, ``gain_correction = false``) and are compared with ``auto-white``; those of
#: :data:`DECLARED_RUNS` did too, compared with ``auto-declared``
WHITE_RUNS = ("declared",)


#: variants of ``auto`` whose runs in the stored suites predate the search for dead zones and cubics
#: (they searched for actuator limits only, where the linear model missed its data): compared pair by
#: pair only with each other, not with ``auto``'s runs
EARLIER_SEARCH = ("nogain", "noisecorrected", "white", "declared", "weighed", "guarded", "noreference")
EARLIER_SEARCH_NOTE = ("searched for actuator limits only, where the linear model missed its data (no dead zones or "
                       "cubics), took the in-sample simulation residual for the output noise, with checks that did not "
                       "count that estimate's error, and did not bound theta* past the queries by the model's curve, so "
                       "it is not compared pair by pair with `auto`")


def _base(names, variant: str = "") -> str:
    """What a variant of ``auto`` is compared with pair by pair: ``auto-declared`` where the sweep has
    it and the variant ran with the declared model kept (:data:`DECLARED_RUNS`), ``auto-white`` where it
    ran with white-noise checks (:data:`WHITE_RUNS`), else ``auto``."""
    if "auto-declared" in names and variant in DECLARED_RUNS:
        return "auto-declared"
    if "auto-white" in names and variant in WHITE_RUNS:
        return "auto-white"
    return "auto-nogain" if "auto-nogain" in names and variant == "white" else "auto"


def variants_section() -> list[str]:
    """auto's variants on the suite's tuning seeds, on auto's random streams (pair by pair)."""
    d = _load(RESULTS / "mismatch-suite-variants")
    if d is None:
        return []
    st = d["settings"]
    names = list(st["strategies"])
    out = ["## auto's variants on the tuning seeds", "",
           f"`mixtune reproduce mismatch --suite random --pairs {st['pairs']} --seed {st['seed']} --strategies "
           f"{','.join(names)}`: the seeds the decisions were tuned on, each variant of `auto` on `auto`'s random streams; "
           f"N_MC = {st['n_mc']}, {st['wall_time_s']:.0f} s on {st['workers']} workers. "
           + ("`kg`: queries by the knowledge gradient (`acquisition = \"kg\"`); " if any("kg" in n for n in names) else "")
           + "`weighed`: `trust = \"weighed\"`, `confirm = \"tested\"`. "
           + ("`guarded`: `trust = \"guarded\"`, `confirm = \"tested\"` (the sampled models' veto weighed as in "
              "`weighed`, the guard's by its Bayes factor against the plant GP on the queries, capped at 1). "
              if any("guarded" in n for n in names) else "")
           + ("`noreference`: `reference_veto = False` (a misfitting model's safe set not vetoed where the flexible "
              "reference of the same records sees the return over the limit; `weighed` and `guarded` ran without that "
              "veto too). " if any("noreference" in n for n in names) else "")
           + ("`declared`: `reference_model = false` (a model that misses its data kept, not replaced by the flexible "
              "reference that reproduces them); `weighed`, `guarded` and `noreference` ran with it too, and are "
              "compared with it. " if "auto-declared" in names else "")
           + ("`nogain`: `gain_correction = false` (the sampled models keep their identified gain whatever the "
              "queries' gain check finds; compared with `auto`). " if "auto-nogain" in names else "")
           + ("`noisecorrected`: `noise_correction = true` (where the queries' outputs are quieter than the "
              "identification's noise can explain, the sampled models run with the noise they show; compared with "
              "`auto`). " if "auto-noisecorrected" in names else "")
           + ("`white`: `coloured_noise = false` and `gain_correction = false` (the checks take the output noise for "
              "white: no correlation, the misfit's floor the flexible reference's innovation variance; compared with "
              "`nogain`); `weighed`, `guarded`, `noreference` and `declared` ran with both too. "
              if "auto-white" in names else "")
           + "Regret median / p90 (queries over "
           "the cost limit):", "", "| family (pairs) | " + " | ".join(names) + " |", "|---" * (len(names) + 1) + "|"]
    for fam, sm in d["summary"].items():
        out.append(f"| {fam} ({sm[names[0]]['n']}) | " + " | ".join(
            f"{pct(sm[k]['median'], 2)} / {pct(sm[k]['p90'], 1)} ({sm['queries_over_limit'][k]})" for k in names) + " |")
    pairs = d["pairs"]
    rows = []
    for k in names[1:]:
        base = _base(names, k[5:]) if k.startswith("auto-") else "auto"
        if base == "auto" and k[5:] in EARLIER_SEARCH:
            rows.append(f"`{k}` {EARLIER_SEARCH_NOTE}")
            continue
        a = [p["strategies"][base]["regret"] for p in pairs]
        w = [p["strategies"][k]["regret"] for p in pairs]
        rows.append(f"`{k}` better than `{base}` on {sum(y < x - 1e-9 for x, y in zip(a, w))}, worse on "
                    f"{sum(y > x + 1e-9 for x, y in zip(a, w))}")
    out += ["", "Pair by pair: " + "; ".join(rows) + ".", ""]
    return out + _figures(RESULTS / "mismatch-suite-variants") + [""]


def weighed_section() -> list[str]:
    """``auto`` with ``trust = "weighed"`` and ``"guarded"`` on the named cases, on ``auto``'s random streams."""
    variants = ("weighed", "guarded")
    rows, shown = [], set()
    for case in CASES:
        base = _load(RESULTS / f"mismatch-{case}")
        if base is None:
            continue
        # the runs the variants were paired with: the declared model kept, or the noise taken for white
        a = base["strategies"].get("auto-declared", base["strategies"].get("auto-white", base["strategies"]["auto"]))
        cells = [f"{pct(a['summary']['median'], 3)} / {pct(a['summary']['p90'], 3)} ({a['unsafe_queries']}, {coverage(a)})"]
        for v in variants:
            d = _load(RESULTS / f"mismatch-{case}-{v}")
            w = None if d is None else d["strategies"].get(f"auto-{v}")
            if w is None:
                cells.append("")
                continue
            shown.add(v)
            same = sum(x == y for x, y in zip(a["theta_star"], w["theta_star"]))
            cells.append(f"{pct(w['summary']['median'], 3)} / {pct(w['summary']['p90'], 3)} "
                         f"({w['unsafe_queries']}, {coverage(w)}; {same} of {len(w['theta_star'])} the same)")
        rows.append(f"| {case} | " + " | ".join(cells) + " |")
    if not shown:
        return []
    return ["## A rejected model's veto weighed by the evidence: `trust = \"weighed\"` and `\"guarded\"`", "",
            "`mixtune reproduce mismatch --case CASE --strategies auto-weighed,auto-guarded`, on `auto`'s random streams, "
            "so each run is paired with `auto`'s run in the case's table above (with `reference_model = false`, "
            "`auto-declared` where the case has it, else `auto-white`, the noise taken for white without a gain correction; both with `confirm = \"tested\"`; "
            "`guarded` weighs the sampled models' veto as `weighed` does and the guard's by its Bayes factor against "
            "the plant GP). Regret median / p90 (queries over the cost limit, band coverage; runs whose theta* is "
            "`auto`'s):", "", "| case | auto, the declared model kept | auto-weighed | auto-guarded |", "|---|---|---|---|"] + rows + [""]


def sensitivity_section() -> list[str]:
    """``auto`` with each decision constant halved and doubled on the random suite."""
    d = _load(RESULTS / "sensitivity")
    if d is None:
        return []
    st, fams = d["settings"], list(d["summary"])
    out = ["## Sensitivity to auto's constants: `mixtune reproduce sensitivity`", "",
           f"`auto` on {st['pairs']} pairs of the random suite (seed {st['seed']}, the tuning seeds), N_MC = {st['n_mc']}, "
           f"with one constant at a time multiplied by {' or '.join(f'{f:g}' for f in st['factors'])}, on the same "
           f"pairs, plant noise and seeds as the unperturbed run; {st['wall_time_s']:.0f} s on {st['workers']} workers. "
           "The constants:", ""]
    out += [f"* `{c}` = {v['value']:g}: {v['what']}" for c, v in d["constants"].items()]
    out += ["", "Median regret per family; the second row is the bootstrap standard error of the unperturbed "
            "median; **bold**: moved by more than it.", "",
            "| variant | " + " | ".join(f"{f} ({d['summary'][f]['n']})" for f in fams) + " | pairs whose theta* moved |",
            "|---" * (len(fams) + 2) + "|"]
    rows = d["summary"][fams[0]]["variants"]
    for k, r in enumerate(rows):
        label = "as is" if r["constant"] is None else f"`{r['constant']}` x {r['factor']:g}"
        cells = []
        for f in fams:
            v, se = d["summary"][f]["variants"][k], d["summary"][f]["median_standard_error"]
            cell = pct(v["median"], 2)
            cells.append(f"**{cell}**" if k and abs(v["change"]) > se else cell)
        moved_pairs = sum(p["runs"][k]["regret"] != p["runs"][0]["regret"] for p in d["pairs"])
        out.append(f"| {label} | " + " | ".join(cells) + f" | {moved_pairs if k else ''} |")
        if k == 0:
            out.append("| s.e. of the median | " + " | ".join(pct(d["summary"][f]["median_standard_error"], 2)
                                                         for f in fams) + " | |")
    moved = d["summary"]["all"]["moved"]
    out += ["", f"Over all pairs, {len(moved)} of {len(rows) - 1} variants move the median by more than its standard "
            "error" + (f": {', '.join(moved)}." if moved else "."), ""]
    return out + _figures(RESULTS / "sensitivity") + [""]


def rig_section() -> list[str]:
    d = _load(RESULTS / "rig")
    if d is None:
        return []
    st, rig, opt = d["settings"], d["rig"], d["optimum"]
    out = ["## A nonlinear rig through the CLI: `mixtune reproduce rig`", "",
           f"A coupled two-tank process (Torricelli outflows, a pump of 0-{rig['u_max']:g} V, tanks that spill at "
           f"{rig['h_max']:g} m, level noise sd {rig['noise_sd']:g} m, {rig['sample_time']:g} s per sample), "
           f"simulated outside mixtune's model classes. Each study is driven through the CLI, a new process per "
           f"command, in raw volts and metres: PI on [0, {st['box_high'][0]:g}] x [0, {st['box_high'][1]:g}], "
           f"n_tot {st['n_tot']}, T {st['T']}, L {st['L']}, set point {st['setpoint']:g} m from rest at "
           f"{rig['u_offset']:g} V, u_weight {st['u_weight']:g}, level limits [{st['output_low']:g}, "
           f"{st['output_high']:g}] m, PRBS identification clipped to the pump's range, {st['seeds']} seeds per "
           f"strategy, {st['wall_time_s']:.0f} s on {st['workers']} studies at once.", "",
           f"True optimum (CRN Monte Carlo over {st['truth_runs']} noise sequences): theta = "
           f"{[round(x, 3) for x in opt['theta']]}, J = {opt['j']:.4f} (the open loop: {opt['j_safe']:.3f}).", "",
           "| strategy | regret median / p90 | largest s.e. | queries over the cost limit | samples outside the "
           "level limits | runs whose 95 % band holds the true cost |", "|---|---|---|---|---|---|"]
    for name, s in d["summary"].items():
        out.append(f"| {name} | {pct(s['median'], 2)} / {pct(s['p90'], 2)} | {pct(s['max_standard_error'], 2)} | "
                   f"{s['queries_over_limit']} | {s['samples_outside']} | {s['band_coverage']:.0%} of {s['n']} |")
    t = d["cli_seconds"]
    out += ["", "Seconds per CLI command, median / max (two studies at once on 2 cores): "
            + ", ".join(f"`{c}` {v['median']:.1f} / {v['max']:.1f}" for c, v in t.items()) + ".", "",
            "The study's config, as each run writes it (`[strategy] name` varies):", "", "```toml",
            d["config_toml"].rstrip(), "```", ""] + _figures(RESULTS / "rig") + [""]
    return out


def controllers_section() -> list[str]:
    out = ["## Vector theta: `mixtune reproduce controllers --task TASK`", ""]
    for task in TASKS:
        d = _load(RESULTS / f"controllers-{task}")
        if d is None:
            continue
        st = d["settings"]
        out += [f"### {task}: {d['description']}", "",
                f"J_opt = {d['j_opt']:.4g} at theta = {[round(x, 4) for x in d['theta_opt']]}; cost limit "
                f"{st['cost_limit']:.3g}; {st['runs']} runs, {st['wall_time_s']:.0f} s on {st['workers']} workers.", "",
                "| strategy | median regret | IQR | p90 | queries over the limit (runs) | band coverage | "
                "auto lower, MWU p |", "|---|---|---|---|---|---|---|"]
        for name, v in d["strategies"].items():
            sm, p = v["summary"], d["auto_less_than_p"].get(name)
            out.append(f"| {LABELS.get(name, name)} | {pct(sm['median'])} | {pct(sm['iqr'])} | {pct(sm['p90'])} | "
                       f"{v['unsafe_queries']} ({v['runs_with_unsafe_query']}) | {coverage(v)} | "
                       f"{'' if p is None else f'{p:.2g}'} |")
        out += [""] + _figures(RESULTS / f"controllers-{task}") + [""]
    return out


def peers_section() -> list[str]:
    out = []
    for folder in sorted(RESULTS.glob("peers-*")):
        d = _load(folder)
        if d is None:
            continue
        st = d["settings"]
        if not out:
            out = ["## Against what an engineer would use instead: `mixtune reproduce peers --task TASK`", "",
                   "Median regret at each budget (queries over the cost limit, runs whose 95 % band held the true "
                   "cost), and the plant samples to a median regret of 1 %, interpolated log-log on the curve "
                   "(`<=`: reached at the smallest budget, `>`: not reached at the largest).", ""]
        out += [f"### {d['task']}: {d['description']}", "",
                f"J_opt = {d['j_opt']:.4g} at theta = {[round(x, 4) for x in d['theta_opt']]}; cost limit "
                f"{d['cost_limit']:.3g}; {st['runs']} runs per point, {st['wall_time_s']:.0f} s on {st['workers']} "
                "workers.", "",
                "| strategy | " + " | ".join(f"N_tot {n}" for n in st["budgets"]) + " | samples to 1 % | auto's "
                "advantage |", "|---" * (len(st["budgets"]) + 3) + "|"]
        for name, rows in d["curves"].items():
            hit, ratio = d["samples_to_target"][name], d["auto_ratio"].get(name)
            cells = [f"{pct(r['median'], 2)} ({r['queries_over_limit']}, {r['band_coverage']:.0%})" for r in rows]
            bound = "" if hit["bound"] == "=" else hit["bound"]
            adv = "" if ratio is None else ("" if ratio["bound"] == "=" else ratio["bound"]) + f"{ratio['ratio']:.2g}x"
            out.append(f"| {LABELS.get(name, name)} | " + " | ".join(cells) + f" | {bound}{hit['samples']:.0f} | "
                       + adv + " |")
        out += [""] + _figures(folder) + [""]
    return out


def _num(x) -> str:
    if x is None:
        return ""
    if isinstance(x, bool):
        return str(x)
    if isinstance(x, int):
        return str(x)
    return f"{x:.4g}"


def bench_section() -> list[str]:
    f = RESULTS / "bench-full.json"
    if not f.is_file():
        return []
    d = json.loads(f.read_text())
    # benchmarks run apart (``mixtune bench --only NAME``) add the figures the full run lacks
    have = {r["benchmark"] for r in d["figures"]}
    for extra in sorted(RESULTS.glob("bench-*.json")):
        if extra.name != f.name:
            e = json.loads(extra.read_text())
            d["figures"] += [r for r in e["figures"] if r["benchmark"] not in have]
            d["wall_s"].update({k: v for k, v in e["wall_s"].items() if k not in have})
    m = d["machine"]
    out = ["## Benchmarks: `mixtune bench --full`", "",
           f"{m['cpu']}, {m['cores']} cores, Python {m['python']}, NumPy {m['numpy']}, SciPy {m['scipy']}. "
           "Each figure beside a peer measured in the same run.", "",
           "| benchmark | figure | value | peer | peer value | ratio | target | met |", "|---|---|---|---|---|---|---|---|"]
    for r in d["figures"]:
        target = "" if r["target"] is None else ("<= " if r["target_is_max"] else ">= ") + _num(r["target"])
        met = {True: "yes", False: "**no**", None: ""}[r["met"]]
        out.append(f"| {r['benchmark']} | {r['name']} | {_num(r['value'])} {r['unit']} | {r['peer'] or ''} | "
                   f"{_num(r['peer_value'])} | {_num(r['ratio'])} | {target} | {met} |")
    out += ["", "Wall time per benchmark (s): " + ", ".join(f"{k} {v:.0f}" for k, v in d["wall_s"].items()), ""]
    return out


def stored_state_section() -> list[str]:
    f = RESULTS / "stored_state.json"
    if not f.is_file():
        return []
    d = json.loads(f.read_text())
    out = ["## The state kept in the store changes no result: `benchmarks/stored_state.py`", "",
           "Each sweep run twice on the same seeds: every study in memory, and every study through a study file "
           "driven as `mixtune study ask` / `tell` drive one (the store opened and the strategy built again for "
           "every ask and every tell, reading what earlier tells kept: `--through-store`).", "",
           "| sweep | strategies | runs with theta* and band identical | largest theta* difference | same queries | "
           "wall s, memory / store |", "|---|---|---|---|---|---|"]
    for sweep, r in d["sweeps"].items():
        c = r["strategies"]
        same = sum(x["identical"] for x in c.values())
        out.append(f"| {sweep} | {', '.join(c)} | {same} of {sum(x['runs'] for x in c.values())} | "
                   f"{_num(max(x['max_theta_difference'] for x in c.values()))} | "
                   f"{all(x['same_queries'] for x in c.values())} | {r['wall_s_memory']:.0f} / {r['wall_s_store']:.0f} |")
    return out + ["", f"{d['machine']['cpu']}, {d['workers']} workers.", ""]


def behaviour_section() -> list[str]:
    f = RESULTS / "behaviour" / "before.json"
    if not f.is_file():
        return []
    d = json.loads(f.read_text())
    n = sum(len(t) for s in d["sweeps"].values() for t in s.values())
    return ["## Behaviour check", "",
            f"`benchmarks/behaviour_check.py` records every strategy's theta* run by run ({n} in all: "
            + ", ".join(f"{k} {len(v)} strategies" for k, v in d["sweeps"].items())
            + f"; {d['runs']} runs each, seed {d['seed']}) through the CLI, and compares a later run with "
            "`benchmarks/results/behaviour/before.json` to the last digit.", ""]


def page() -> str:
    lines = ["# Results", "",
             "Generated by `python benchmarks/make_docs.py` from `benchmarks/results`; do not edit by hand.", ""]
    for section in (mismatch_section, weighed_section, suite_section, variants_section, sensitivity_section, rig_section, controllers_section, peers_section, bench_section,
                    stored_state_section, behaviour_section):
        lines += section()
    return "\n".join(lines).rstrip() + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--check", action="store_true", help="fail if docs/results.md is out of date")
    a = p.parse_args(argv)
    text, target = page(), DOCS / "results.md"
    if a.check:
        ok = target.is_file() and target.read_text() == text
        print("docs/results.md is " + ("up to date" if ok else "out of date: run python benchmarks/make_docs.py"))
        return 0 if ok else 1
    DOCS.mkdir(exist_ok=True)
    tmp = target.with_suffix(".md.tmp")
    tmp.write_text(text)
    tmp.replace(target)
    print(f"wrote {target} ({len(text.splitlines())} lines)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
