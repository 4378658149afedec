"""The ``mixtune`` command line."""

from __future__ import annotations

import functools
import json
import os
import sys
from enum import Enum
from importlib import resources
from pathlib import Path
from typing import Optional

import typer
from rich.console import Console
from rich.markup import escape

from . import __version__
from .errors import MixtuneError

__all__ = ["app", "main"]

app = typer.Typer(
    help="Tune feedback-controller parameters under a budget of plant interactions.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)
console = Console()
err_console = Console(stderr=True, soft_wrap=True)


class UserError(MixtuneError):
    """An error caused by the user's input at the command line: reported without a traceback."""


def user_errors(func):
    """Bad input (:class:`~mixtune.errors.MixtuneError`) and OS errors at the edge: one line, exit 2.

    Ctrl-C: one line saying what was left, exit 130. Anything else is a bug and keeps its traceback.
    """

    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        try:
            return func(*args, **kwargs)
        except (UserError, MixtuneError) as exc:
            err_console.print(f"[bold red]error:[/] {escape(str(exc))}", highlight=False)
            raise typer.Exit(code=2) from None
        except OSError as exc:
            where = f" ({exc.filename})" if exc.filename else ""
            err_console.print(f"[bold red]error:[/] {escape(exc.strerror or str(exc))}{escape(where)}; check the path "
                              "and its permissions", highlight=False)
            raise typer.Exit(code=2) from None
        except KeyboardInterrupt as exc:
            notes = " ".join(getattr(exc, "__notes__", []))
            err_console.print(f"[bold]interrupted[/]{': ' + escape(notes) if notes else ''}", highlight=False)
            raise typer.Exit(code=130) from None

    return wrapper


def _version(value: bool):
    if value:
        console.print(f"mixtune {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True, help="Show the version and exit."),
):
    """mixtune: mix model-based and model-free RL to tune a controller on a budget."""


def _at_least(*checks: tuple[str, int, int]) -> None:
    """Refuse each ``(option, value, minimum)`` with ``value < minimum``."""
    for name, val, lo in checks:
        if val < lo:
            raise UserError(f"{name} {val} must be >= {lo}")


def _check_out(path: Path, force: bool, example: str = "model.json") -> Path:
    if path.is_dir():
        raise UserError(f"--out {path} is a folder; give the path of the file to write (e.g. {path / example})")
    if path.exists() and not force:
        raise UserError(f"--out {path} already exists; choose another --out or pass --force to overwrite it")
    if not path.parent.is_dir():
        raise UserError(f"the folder of --out {path} does not exist; create {path.parent} first")
    if not os.access(path.parent, os.W_OK):
        raise UserError(f"cannot write --out {path}: the folder {path.parent} is not writable; choose another --out")
    return path


class ModelName(str, Enum):
    fir = "fir"
    arx = "arx"
    armax = "armax"
    oe = "oe"
    bj = "bj"


class KernelName(str, Enum):
    tc = "tc"
    dc = "dc"
    di = "di"
    ss = "ss"
    none = "none"


@app.command()
@user_errors
def identify(
    data: Optional[Path] = typer.Argument(
        None, help="CSV file with a header and columns u, y. Default: the bundled prototype data set."
    ),
    model: ModelName = typer.Option(ModelName.arx, "--model", help="Model structure."),
    n: Optional[int] = typer.Option(None, "--n", help="FIR length (default 50)."),
    na: Optional[int] = typer.Option(None, "--na", help="Order of A (ARX default 10)."),
    nb: Optional[int] = typer.Option(None, "--nb", help="Order of B (ARX default 10)."),
    nc: Optional[int] = typer.Option(None, "--nc", help="Order of C."),
    nd: Optional[int] = typer.Option(None, "--nd", help="Order of D."),
    nf: Optional[int] = typer.Option(None, "--nf", help="Order of F."),
    nk: Optional[int] = typer.Option(None, "--nk", help="Input delay (default 1)."),
    kernel: Optional[KernelName] = typer.Option(
        None, "--kernel", help="Kernel of the regularised estimate (FIR/ARX; default tc). 'none' = least squares."
    ),
    u_col: str = typer.Option("u", "--u-col", help="Name of the input column."),
    y_col: str = typer.Option("y", "--y-col", help="Name of the output column."),
    out: Path = typer.Option(Path("model.json"), "--out", help="Where to write the model JSON."),
    force: bool = typer.Option(False, "--force/--no-force", help="Overwrite --out if it exists."),
    noise_variance: str = typer.Option("ls", "--noise-variance", help="FIR/ARX noise variance: 'ls' (least squares of the same orders), 'ml' (with the hyperparameters) or a value."),
):
    """Identify a model (with its posterior covariance) from input/output data."""
    import numpy as np

    from ._files import replace_atomic, write_atomic
    from .sysid import make_estimator, read_io_csv

    if data is None:
        data = Path(str(resources.files("mixtune") / "data" / "prototype_id.csv"))
    if u_col == y_col:
        raise UserError(f"--u-col and --y-col are both {u_col!r}; name two different columns")
    _check_out(out, force)
    u, y = read_io_csv(data, u_col, y_col)
    orders = dict(n=n, na=na, nb=nb, nc=nc, nd=nd, nf=nf, nk=nk)
    if model == ModelName.fir and n is None:
        orders["n"] = 50
    if model == ModelName.arx:
        orders["na"] = 10 if na is None else na
        orders["nb"] = 10 if nb is None else nb
    est = make_estimator(model.value, None if kernel is None else kernel.value, **orders)
    if noise_variance not in ("ls", "ml"):
        try:
            nv = float(noise_variance)
        except ValueError:
            nv = float("nan")
        if not (np.isfinite(nv) and nv > 0):
            raise UserError(f"--noise-variance {noise_variance!r} must be 'ls', 'ml' or a positive number")
        noise_variance = nv
    if hasattr(est, "noise_variance"):
        est.noise_variance = noise_variance
    elif noise_variance != "ls":
        raise UserError(f"--noise-variance applies to FIR/ARX only, not {model.value.upper()}")
    est.fit(u, y)
    summary = est.to_dict()
    summary["data"] = str(data)
    unstable = est.unstable_fraction(1000, random_state=0)
    if unstable > 0.5:
        summary["warnings"].append(f"{unstable:.0%} of the posterior samples are unstable: the data say little about "
                                   "the dynamics; check the input's excitation and the orders")
    text = json.dumps(summary, indent=2)
    if force:
        replace_atomic(out, text)
    else:
        write_atomic(out, text)
    hyp = ", ".join(f"{k}={v:.4g}" for k, v in est.hyperparameters_.items()) or "none"
    lml = "n/a" if est.log_marginal_likelihood_ is None else f"{est.log_marginal_likelihood_:.2f}"
    console.print(
        f"[bold]{model.value.upper()}[/] kernel={summary['kernel']} orders={summary['orders']} on {u.size} samples\n"
        f"noise variance {est.noise_variance_:.4g} (simulation residual {est.output_noise_variance_:.4g}), "
        f"hyperparameters: {hyp}, log marginal likelihood: {lml}\n"
        f"unstable fraction of 1000 posterior samples: {unstable:.3f}\n"
        f"wrote {out}", highlight=False
    )
    for w in summary["warnings"]:
        err_console.print(f"[bold yellow]warning:[/] {escape(w)}", highlight=False)


reproduce_app = typer.Typer(help="Reproduce the thesis's experiments (JSON + PNG).", no_args_is_help=True)
app.add_typer(reproduce_app, name="reproduce")


def _print_prototype_table(results: dict) -> None:
    from rich.table import Table

    j_opt = results["j_opt"]
    console.print(
        f"true optimum theta = {results['theta_opt']:.4f}, J_opt = {j_opt:.4f}; "
        f"asymptotic stability interval {[tuple(round(v, 4) for v in iv) for iv in results['stability_interval']]}"
    )
    for dname, d in results["designs"].items():
        table = Table(title=f"true expected cost of theta* over {results['settings']['runs']} runs, GP design '{dname}'")
        for col in ("strategy", "N_mb", "queries", "median", "IQR", "median regret", "mean", "max", "band coverage"):
            table.add_column(col, justify="right")
        for name, s in d["summary"].items():
            st = d["strategies"][name]
            table.add_row(name, str(st["n_mb"]), str(st["n_queries"]), f"{s['median']:.4f}", f"{s['iqr']:.4f}",
                          f"{s['median_regret']:.4f}", f"{s['mean']:.4g}", f"{s['max']:.4g}", f"{st['band_coverage']:.0%}")
        console.print(table)
        cl = d["claims"]
        spread = ", ".join(f"vs {k}: p={v:.2g}" for k, v in cl["model_free_larger_spread_p"].items())
        beats = ", ".join(f"vs {k}: p={v:.2g}" for k, v in cl["best_mixed_beats_p"].items())
        console.print(f"  claim 1, model-free has the larger spread (one-sided MWU on |dev|): {spread}")
        console.print(f"  claim 2, best mixed ({cl['best_mixed']}) has lower cost (one-sided MWU): {beats}")


@reproduce_app.command("prototype")
@user_errors
def reproduce_prototype(
    runs: int = typer.Option(20, "--runs", help="Independent repetitions (the thesis's figure uses many; 200 for the report)."),
    seed: int = typer.Option(0, "--seed", help="Seed of the whole sweep."),
    mc: int = typer.Option(1000, "--mc", help="Number N_MC of sampled models per run."),
    grid_points: int = typer.Option(6, "--grid-points", help="Model-based grid points in [0, 0.5] (6 = the thesis's 0:0.1:0.5)."),
    na: int = typer.Option(10, "--na", help="ARX order of A of the identified model."),
    nb: int = typer.Option(10, "--nb", help="ARX order of B of the identified model."),
    mb_noise: str = typer.Option("exact", "--mb-noise", help="'exact' (default, measured better): add the expected output-noise cost to model-based returns; 'none': the thesis's noise-free return."),
    workers: int = typer.Option(1, "--workers", help="Start a Dask LocalCluster with this many workers (1 = in process)."),
    scheduler: Optional[str] = typer.Option(None, "--scheduler", help="Address of an existing Dask scheduler (tcp://host:port)."),
    out: Optional[Path] = typer.Option(None, "--out", help="Output folder (must not hold results yet). Default: a new out/prototype[-N]."),
):
    """Reproduce the prototypical example (Sec. 5.3.1): every strategy, exact true cost of theta*."""
    from .experiments.prototype import PrototypeConfig, run_prototype

    if mb_noise not in ("none", "exact"):
        raise UserError(f"--mb-noise {mb_noise!r} must be 'none' or 'exact'")
    _at_least(("--mc", mc, 2), ("--workers", workers, 1))
    config = PrototypeConfig(runs=runs, seed=seed, n_mc=mc, grid_points=grid_points, na=na, nb=nb, mb_noise=mb_noise)
    results = run_prototype(config, out, workers=workers, scheduler=scheduler)
    _print_prototype_table(results)
    console.print(f"wall time {results['settings']['wall_time_s']:.1f} s; wrote {results['out_dir']}/results.json and figures",
                  highlight=False)


def _print_regret_table(name: str, runs: int, res: dict, theta_opt: str) -> None:
    """The regret / unsafe-query table of a mismatch or controllers run."""
    from rich.table import Table

    table = Table(title=f"{name}: regret J(theta*)/J_opt - 1 over {runs} runs (J_opt = {res['j_opt']:.4f} at theta = "
                        f"{theta_opt}; cost limit {res['settings']['cost_limit']:.2f})")
    for col in ("strategy", "median", "IQR", "p90", "unsafe queries", "runs with one", "band coverage",
                "auto lower (MWU p)"):
        table.add_column(col, justify="right")
    for strategy, s in res["strategies"].items():
        p = res["auto_less_than_p"].get(strategy)
        sm = s["summary"]
        table.add_row(strategy, f"{sm['median']:.5f}", f"{sm['iqr']:.5f}", f"{sm['p90']:.5f}", str(s["unsafe_queries"]),
                      str(s["runs_with_unsafe_query"]), f"{s['band_coverage']:.0%}", "" if p is None else f"{p:.2g}")
    console.print(table)


@reproduce_app.command("mismatch")
@user_errors
def reproduce_mismatch(
    case: str = typer.Option("prototype", "--case", help="prototype (the model is right), arx22 (biased model), saturation (actuator clip at 0.3), drift (plant gain x1.3 after identification)."),
    runs: int = typer.Option(200, "--runs", help="Independent repetitions."),
    seed: int = typer.Option(0, "--seed", help="Seed of the whole sweep."),
    mc: int = typer.Option(1000, "--mc", help="Number N_MC of sampled models per run."),
    strategies: Optional[str] = typer.Option(None, "--strategies", help="Comma-separated subset (default: all of model-based, model-based-dense, model-free, bo-plant, mixed-1..3, auto, auto-fixed, auto-density, auto-total, auto-cost, safeopt; also auto-logei, auto-n100, auto-n150, auto-n100-logei, auto-check, auto-adaptive, auto-sim, auto-own, auto-linear (no search for an input nonlinearity), auto-weighed (a rejected model's veto weighed against the plant GP, and only a query that could contradict the model confirms it), auto-grown (the weighed veto alone), auto-guarded (as auto-weighed, the guard's veto weighed by its Bayes factor against the plant GP), auto-noreference (no veto of a misfitting model's safe set by a flexible model of the same records), auto-declared (a misfitting model kept, not replaced by that flexible model), auto-noisecorrected (the models run with the noise the queries show where their outputs are quieter than the model's noise), auto-pooled (once the queries confirm the model, it is identified again from their records too), auto-floored (each query's variance (5.36) floored by the model's run-to-run spread instead of replaced by it), auto-kg (queries by the knowledge gradient), auto-weighed-kg (weighed and kg), on auto's random streams; with --case saturation model-based-limits, model-based-dense-limits, auto-limits: told the actuator limits)."),
    workers: int = typer.Option(1, "--workers", help="Dask LocalCluster workers (1 = in process)."),
    scheduler: Optional[str] = typer.Option(None, "--scheduler", help="Address of an existing Dask scheduler."),
    out: Optional[Path] = typer.Option(None, "--out", help="Output folder. Default: a new out/mismatch-CASE[-N]."),
    suite: Optional[str] = typer.Option(None, "--suite", help="random: instead of one case, --pairs plant/model pairs "
                                        "drawn from families (right, under-parameterised, wrong delay, nonlinear "
                                        "actuator, drift), auto against each pure strategy pair by pair."),
    pairs: int = typer.Option(40, "--pairs", help="With --suite: the number of pairs (the families in turn); "
                              "--strategies there: a subset of auto, model-based, model-free, bo-plant, safeopt, "
                              "auto-weighed, auto-kg, auto-weighed-kg, auto-grown, auto-floored, auto-guarded, auto-noreference, auto-declared, auto-nogain, auto-white, auto-noisecorrected, auto-pooled (default: the first six)."),
    through_store: bool = typer.Option(False, "--through-store", help="Drive every study through a study file as "
                                       "`mixtune study ask` / `tell` do, the store opened and the strategy built "
                                       "again for every command (it reads what earlier tells kept); the same seed "
                                       "gives the same theta* as in memory."),
):
    """Every strategy on a plant whose model is wrong: regret of theta*, unsafe queries (JSON + PNG)."""
    from .experiments.mismatch import CASES, STRATEGIES, MismatchConfig, run_mismatch

    if suite is not None:
        return _reproduce_suite(suite, pairs, seed, mc, workers, scheduler, out, strategies, through_store)
    if case not in CASES:
        raise UserError(f"--case {case!r} is not a case; choose from {', '.join(CASES)}")
    _at_least(("--runs", runs, 1), ("--mc", mc, 2), ("--workers", workers, 1))
    names = STRATEGIES if strategies is None else tuple(x.strip() for x in strategies.split(",") if x.strip())
    try:
        config = MismatchConfig(case=case, runs=runs, seed=seed, n_mc=mc, strategies=names,
                                through_store=through_store).check()
    except MixtuneError as exc:
        raise UserError(f"--strategies: {exc}") from None
    res = run_mismatch(config, out, workers=workers, scheduler=scheduler)
    st = res["settings"]
    _print_regret_table(case, runs, res, f"{res['theta_opt']:.4f}")
    if not res["true_cost"]["exact"]:
        console.print(f"true cost: Monte Carlo with common random numbers, largest standard error "
                      f"{res['true_cost']['max_standard_error']:.4f}")
    console.print(f"wall time {st['wall_time_s']:.1f} s; wrote {res['out_dir']}/results.json, regret.png, example.png",
                  highlight=False)


def _reproduce_suite(suite, pairs, seed, mc, workers, scheduler, out, strategies=None, through_store=False):
    from rich.table import Table

    from .experiments.suite import DEFAULT_STRATEGIES, SuiteConfig, run_suite

    if suite != "random":
        raise UserError(f"--suite {suite!r} is not a suite; the one suite is 'random'")
    _at_least(("--pairs", pairs, 1), ("--mc", mc, 2), ("--workers", workers, 1))
    names = DEFAULT_STRATEGIES if strategies is None else tuple(x.strip() for x in strategies.split(",") if x.strip())
    try:
        config = SuiteConfig(pairs=pairs, seed=seed, n_mc=mc, strategies=names, through_store=through_store).check()
    except MixtuneError as exc:
        raise UserError(f"--strategies: {exc}") from None
    res = run_suite(config, out, workers=workers, scheduler=scheduler)
    table = Table(title=f"regret of theta* (median / p90), {pairs} pairs, seed {seed}; (queries over the limit, "
                        "band coverage)")
    table.add_column("family")
    for name in names:
        table.add_column(name, justify="right")
    for fam, s in res["summary"].items():
        table.add_row(f"{fam} ({s[names[0]]['n']})", *[f"{s[n]['median']:.4f} / {s[n]['p90']:.4f} "
                                                       f"({s['queries_over_limit'][n]}, {s['band_coverage'][n]:.0%})"
                                                       for n in names])
    console.print(table)
    console.print(f"wall time {res['settings']['wall_time_s']:.1f} s; wrote {res['out_dir']}/results.json, suite.png, "
                  "pairs.png", highlight=False)


@reproduce_app.command("sensitivity")
@user_errors
def reproduce_sensitivity(
    pairs: int = typer.Option(200, "--pairs", help="Pairs of the random suite (the families in turn)."),
    seed: int = typer.Option(0, "--seed", help="Seed of the suite (the same pairs as `reproduce mismatch --suite "
                             "random --seed S`)."),
    mc: int = typer.Option(500, "--mc", help="Number N_MC of sampled models per run."),
    factors: str = typer.Option("0.5,2", "--factors", help="Comma-separated factors applied to each constant in turn."),
    constants: Optional[str] = typer.Option(None, "--constants", help="Comma-separated subset of auto's constants "
                                            "(default: all; the error for an unknown name lists them)."),
    workers: int = typer.Option(1, "--workers", help="Dask LocalCluster workers (1 = in process)."),
    scheduler: Optional[str] = typer.Option(None, "--scheduler", help="Address of an existing Dask scheduler."),
    out: Optional[Path] = typer.Option(None, "--out", help="Output folder. Default: a new out/sensitivity[-N]."),
):
    """auto with each of its constants halved and doubled on the random suite: how far each
    family's median regret moves, against its standard error (JSON + PNG)."""
    from rich.table import Table

    from .experiments.sensitivity import CONSTANTS, SensitivityConfig, run_sensitivity, variant_label

    try:
        fs = tuple(float(x) for x in factors.split(",") if x.strip())
    except ValueError:
        raise UserError(f"--factors {factors!r}: give numbers separated by commas, e.g. 0.5,2") from None
    _at_least(("--pairs", pairs, 1), ("--mc", mc, 2), ("--workers", workers, 1))
    names = tuple(CONSTANTS) if constants is None else tuple(x.strip() for x in constants.split(",") if x.strip())
    try:
        config = SensitivityConfig(pairs=pairs, seed=seed, n_mc=mc, factors=fs, constants=names).check()
    except MixtuneError as exc:
        raise UserError(f"--factors/--constants: {exc}") from None
    res = run_sensitivity(config, out, workers=workers, scheduler=scheduler)
    table = Table(title=f"auto's median regret with one constant changed, {pairs} pairs, seed {seed} "
                        "(*: moved by more than the unperturbed median's standard error)")
    table.add_column("variant")
    fams = list(res["summary"])
    for fam in fams:
        table.add_column(f"{fam} ({res['summary'][fam]['n']})", justify="right")
    table.add_row("s.e. of the median", *[f"{res['summary'][f]['median_standard_error']:.2%}" for f in fams])
    rows = res["summary"][fams[0]]["variants"]
    for k, r in enumerate(rows):
        label = variant_label(r["constant"], r["factor"])
        cells = []
        for fam in fams:
            v, se = res["summary"][fam]["variants"][k], res["summary"][fam]["median_standard_error"]
            cells.append(f"{v['median']:.2%}" + ("*" if k and abs(v["change"]) > se else ""))
        table.add_row(label, *cells)
    console.print(table)
    console.print(f"wall time {res['settings']['wall_time_s']:.1f} s; wrote {res['out_dir']}/results.json, "
                  "sensitivity.png", highlight=False)


@reproduce_app.command("rig")
@user_errors
def reproduce_rig(
    seeds: int = typer.Option(10, "--seeds", help="Studies per strategy (seeds 0 .. N-1)."),
    seed: int = typer.Option(0, "--seed", help="Seed of the rig's noise and of the true cost's Monte Carlo."),
    mc: int = typer.Option(1000, "--mc", help="Sampled models of each study (\\[model] n_mc)."),
    strategies: Optional[str] = typer.Option(None, "--strategies", help="Comma-separated subset of auto, "
                                             "model-based, model-free, bo, safeopt, simc, relay (default: all seven)."),
    workers: int = typer.Option(1, "--workers", help="Studies driven at once (each command is its own process)."),
    out: Optional[Path] = typer.Option(None, "--out", help="Output folder. Default: a new out/rig[-N]."),
):
    """A nonlinear two-tank rig with a pump limit and a level alarm, tuned through the CLI in raw
    volts and metres (PI, n_tot 400): regret, queries over the limit, samples outside the level
    limits, band coverage, seconds per command (JSON + PNG)."""
    import numpy as np
    from rich.table import Table

    from .experiments.rig import RIG_STRATEGIES, RigConfig, run_rig

    _at_least(("--seeds", seeds, 1), ("--mc", mc, 2), ("--workers", workers, 1))
    names = RIG_STRATEGIES if strategies is None else tuple(x.strip() for x in strategies.split(",") if x.strip())
    try:
        config = RigConfig(seeds=seeds, seed=seed, n_mc=mc, strategies=names, workers=workers).check()
    except MixtuneError as exc:
        raise UserError(f"--strategies: {exc}") from None
    res = run_rig(config, out)
    table = Table(title=f"the two-tank rig, {seeds} seeds through the CLI; optimum "
                        f"{np.round(res['optimum']['theta'], 3).tolist()}, J {res['optimum']['j']:.4f}")
    for col in ("strategy", "regret median / p90", "queries over the limit", "samples outside", "band coverage"):
        table.add_column(col, justify="left" if col == "strategy" else "right")
    for name, s in res["summary"].items():
        table.add_row(name, f"{s['median']:.2%} / {s['p90']:.2%}", str(s["queries_over_limit"]),
                      str(s["samples_outside"]), f"{s['band_coverage']:.0%}")
    console.print(table)
    t = res["cli_seconds"]
    console.print("seconds per command (median / max): " + ", ".join(f"{c} {v['median']:.1f} / {v['max']:.1f}"
                                                                      for c, v in t.items()), highlight=False)
    console.print(f"wall time {res['settings']['wall_time_s']:.1f} s; wrote {res['out_dir']}/results.json, rig.png",
                  highlight=False)


@reproduce_app.command("controllers")
@user_errors
def reproduce_controllers(
    task: str = typer.Option("pi", "--task", help="pi (d = 2) or pid (d = 3), velocity form, on the prototype plant; "
                             "cartpole: LQR weights (d = 2) on a cart-pole, the design model's pole 30 % short."),
    runs: int = typer.Option(100, "--runs", help="Independent repetitions."),
    seed: int = typer.Option(0, "--seed", help="Seed of the whole sweep."),
    mc: Optional[int] = typer.Option(None, "--mc", help="Sampled models (simulator variants) per run; default 1000 "
                                     "for pi / pid, 200 for cartpole."),
    workers: int = typer.Option(1, "--workers", help="Dask LocalCluster workers (1 = in process)."),
    scheduler: Optional[str] = typer.Option(None, "--scheduler", help="Address of an existing Dask scheduler."),
    out: Optional[Path] = typer.Option(None, "--out", help="Output folder. Default: a new out/controllers-TASK[-N]."),
    through_store: bool = typer.Option(False, "--through-store", help="Drive every study through a study file as "
                                       "`mixtune study ask` / `tell` do, the store opened and the strategy built "
                                       "again for every command (it reads what earlier tells kept); the same seed "
                                       "gives the same theta* as in memory."),
):
    """Vector theta (PI, PID, LQR weights): model-based only, BO on the plant only and auto (JSON + PNG)."""
    import numpy as np

    from .experiments.controllers import TASKS, ControllersConfig, run_controllers

    if task not in TASKS:
        raise UserError(f"--task {task!r} is not a task; choose from {', '.join(TASKS)}")
    _at_least(("--runs", runs, 1), ("--mc", 2 if mc is None else mc, 2), ("--workers", workers, 1))
    res = run_controllers(ControllersConfig(task=task, runs=runs, seed=seed, n_mc=mc, through_store=through_store), out,
                          workers=workers,
                          scheduler=scheduler)
    st = res["settings"]
    _print_regret_table(task, runs, res, str(np.round(res["theta_opt"], 4).tolist()))
    console.print(f"wall time {st['wall_time_s']:.1f} s; wrote {res['out_dir']}/results.json, regret.png"
                  + (", contour.png" if len(res["theta_opt"]) == 2 else ""), highlight=False)


@reproduce_app.command("peers")
@user_errors
def reproduce_peers(
    task: str = typer.Option("pi", "--task", help="pi, pid, cartpole (see `reproduce controllers`) or mismatch-CASE "
                             "(mismatch-prototype, mismatch-arx22, mismatch-saturation, mismatch-drift)."),
    runs: int = typer.Option(50, "--runs", help="Independent runs per strategy and budget."),
    budgets: str = typer.Option("100,200,400,800,1600", "--budgets", help="Comma-separated budgets N_tot (plant samples)."),
    strategies: Optional[str] = typer.Option(None, "--strategies", help="Comma-separated subset of auto, model-based, "
                                             "model-free, bo, safeopt, simc, relay (default: all that apply; simc "
                                             "and relay: PI only)."),
    seed: int = typer.Option(0, "--seed", help="Seed of the whole sweep."),
    mc: Optional[int] = typer.Option(None, "--mc", help="Sampled models per study; default 1000, 200 for cartpole."),
    workers: int = typer.Option(1, "--workers", help="Dask LocalCluster workers (1 = in process)."),
    scheduler: Optional[str] = typer.Option(None, "--scheduler", help="Address of an existing Dask scheduler."),
    out: Optional[Path] = typer.Option(None, "--out", help="Output folder. Default: a new out/peers-TASK[-N]."),
):
    """Budget curves against the peers a control engineer would use (SafeOpt, BO, SIMC, a relay, the
    model or the plant alone) and the plant samples each needs to reach 1 % regret (JSON + PNG)."""
    from rich.table import Table

    from .experiments.peers import PeersConfig, run_peers

    try:
        sizes = tuple(float(x) for x in budgets.split(",") if x.strip())
    except ValueError:
        raise UserError(f"--budgets {budgets!r}: give whole numbers separated by commas, e.g. 100,200,400") from None
    _at_least(("--runs", runs, 1), ("--mc", 2 if mc is None else mc, 2), ("--workers", workers, 1))
    names = None if strategies is None else tuple(x.strip() for x in strategies.split(",") if x.strip())
    try:
        config = PeersConfig(task=task, runs=runs, budgets=sizes, seed=seed, n_mc=mc, strategies=names).check()
    except MixtuneError as exc:
        raise UserError(f"--task/--budgets/--strategies: {exc}") from None
    res = run_peers(config, out, workers=workers, scheduler=scheduler)
    table = Table(title=f"{task}: median regret (queries over the limit, band coverage), {runs} runs per point; "
                        f"J_opt {res['j_opt']:.4g}")
    table.add_column("strategy")
    for n in config.budgets:
        table.add_column(f"N_tot {n}", justify="right")
    table.add_column("samples to 1 %", justify="right")
    for name, rows in res["curves"].items():
        hit = res["samples_to_target"][name]
        table.add_row(name, *[f"{r['median']:.2%} ({r['queries_over_limit']}, {r['band_coverage']:.0%})" for r in rows],
                      f"{hit['bound'] if hit['bound'] != '=' else ''}{hit['samples']:.0f}")
    console.print(table)
    ratios = [f"{name} {'' if r['bound'] == '=' else r['bound']}{r['ratio']:.2g}x"
              for name, r in res["auto_ratio"].items() if r is not None]
    if ratios:
        console.print("plant samples to 1 % regret, each peer's over auto's: " + ", ".join(ratios), highlight=False)
    console.print(f"wall time {res['settings']['wall_time_s']:.1f} s; wrote {res['out_dir']}/results.json, curves.png",
                  highlight=False)


@reproduce_app.command("moments")
@user_errors
def reproduce_moments(
    seed: int = typer.Option(0, "--seed", help="Seed of the identification data, the plant noise and the Monte Carlo."),
    mc: int = typer.Option(10000, "--mc", help="Number of Monte Carlo runs per theta."),
    out: Optional[Path] = typer.Option(None, "--out", help="Output folder (must not hold results yet). Default: a new out/moments[-N]."),
):
    """Reproduce Sec. 5.2.1: propagated moments of the return vs Monte Carlo (Figs. 5.1, 5.2)."""
    from rich.table import Table

    from .experiments.moments import MomentsConfig, run_moments

    res = run_moments(MomentsConfig(seed=seed, n_mc=mc), out)
    mom = Table(title=f"mean / variance of J: Monte Carlo ({mc} runs per theta) vs propagation")
    for col in ("theta", "MC", "1st order (thesis)", "2nd order"):
        mom.add_column(col, justify="right")
    for i, th in enumerate(res["theta"]):
        mom.add_row(f"{th:g}", *(f"{res[k]['mean'][i]:.3f} / {res[k]['var'][i]:.3f}" for k in ("mc", "gaussian", "second_order")))
    console.print(mom)
    dist = Table(title="KS / W1 distance to the Monte Carlo distribution")
    for col in ("theta", "Gaussian", "chi-square", "2nd-order Gaussian", "2nd-order chi-square"):
        dist.add_column(col, justify="right")
    for i, th in enumerate(res["theta"]):
        dist.add_row(f"{th:g}", *(f"{res[k]['ks'][i]:.3f} / {res[k]['w1'][i]:.3f}"
                                  for k in ("gaussian", "chi2", "second_order", "second_order_chi2")))
    console.print(dist)
    console.print(f"wrote {res['out_dir']}/results.json and figures", highlight=False)


@reproduce_app.command("baselines")
@user_errors
def reproduce_baselines(
    runs: int = typer.Option(20, "--runs", help="Independent repetitions."),
    seed: int = typer.Option(0, "--seed", help="Seed of the whole sweep."),
    budget: int = typer.Option(200, "--budget", help="N_tot, plant samples per strategy and run."),
    mc: int = typer.Option(1000, "--mc", help="N_MC of the mixed strategy."),
    curve_runs: int = typer.Option(20, "--curve-runs", help="REINFORCE learning-curve runs (0 = skip)."),
    curve_budget: int = typer.Option(2000, "--curve-budget", help="Budget of the REINFORCE learning curve."),
    workers: int = typer.Option(1, "--workers", help="Dask LocalCluster workers (1 = in process)."),
    scheduler: Optional[str] = typer.Option(None, "--scheduler", help="Address of an existing Dask scheduler."),
    out: Optional[Path] = typer.Option(None, "--out", help="Output folder. Default: a new out/baselines[-N]."),
):
    """PILCO, REINFORCE and BO on the plant vs the best mixed strategy, same budget (thesis ch. 4)."""
    from rich.table import Table

    from .experiments.baselines import BaselinesConfig, run_baselines

    _at_least(("--runs", runs, 1), ("--budget", budget, 1), ("--mc", mc, 2), ("--workers", workers, 1),
              ("--curve-runs", curve_runs, 0))
    res = run_baselines(BaselinesConfig(runs=runs, seed=seed, budget=budget, n_mc=mc, curve_runs=curve_runs,
                                        curve_budget=curve_budget), out, workers=workers, scheduler=scheduler)
    table = Table(title=f"true expected cost of theta* over {runs} runs, N_tot = {budget} (J_opt = {res['j_opt']:.4f})")
    for col in ("strategy", "median", "IQR", "median regret", "mean", "max", "mixed-best lower (MWU p)"):
        table.add_column(col, justify="right")
    for name, s in res["summary"].items():
        p = res["mixed_best_beats_p"].get(name)
        table.add_row(name, f"{s['median']:.4f}", f"{s['iqr']:.4f}", f"{s['median_regret']:.4f}", f"{s['mean']:.4g}",
                      f"{s['max']:.4g}", "" if p is None else f"{p:.2g}")
    console.print(table)
    curve = res["reinforce_learning_curve"]["median_true_cost"]
    if curve:
        console.print(f"REINFORCE with N_tot = {curve_budget}: median true cost of the search mean after "
                      f"1, 10, {len(curve)} queries: {curve[0]:.3f}, {curve[min(9, len(curve) - 1)]:.3f}, {curve[-1]:.3f}")
    console.print(f"wall time {res['settings']['wall_time_s']:.1f} s; wrote {res['out_dir']}/results.json and figures",
                  highlight=False)


@reproduce_app.command("pilco-pendulum")
@user_errors
def reproduce_pilco_pendulum(
    seeds: int = typer.Option(5, "--seeds", help="Number of seeds."),
    trials: int = typer.Option(10, "--trials", help="Maximum learned trials after the random one."),
    workers: int = typer.Option(1, "--workers", help="Dask LocalCluster workers (1 = in process)."),
    scheduler: Optional[str] = typer.Option(None, "--scheduler", help="Address of an existing Dask scheduler."),
    out: Optional[Path] = typer.Option(None, "--out", help="Output folder. Default: a new out/pilco-pendulum[-N]."),
):
    """PILCO swing-up of the pendulum (validation of the PILCO baseline): learning curves and success rate."""
    from .experiments.baselines import run_pilco_pendulum

    _at_least(("--workers", workers, 1))
    res = run_pilco_pendulum(seeds, out, trials=trials, workers=workers, scheduler=scheduler)
    for r in res["runs"]:
        console.print(f"seed {r['seed']}: first success at learned trial {r['first_success']}, "
                      f"trial costs {[round(c, 1) for c in r['trial_cost']]}")
    console.print(f"success rate {res['success_rate']:.0%} over {seeds} seeds; wall time {res['wall_time_s']:.0f} s; "
                  f"wrote {res['out_dir']}/results.json and fig_pilco_pendulum.png", highlight=False)


@app.command()
@user_errors
def cost(
    theta: list[float] = typer.Option(..., "--theta", help="Policy parameter(s); repeat --theta for several."),
    plant: str = typer.Option("prototype", "--plant", help="Registered plant."),
    policy: str = typer.Option("thesis-integrator", "--policy", help="proportional, thesis-integrator, integrator."),
    T: int = typer.Option(10, "--T", help="Window length."),
    L: int = typer.Option(50, "--L", help="Query length."),
    sigma2: float = typer.Option(0.01, "--sigma2", help="Output-noise variance."),
):
    """Print the exact expected cost of each theta on a known plant (and closed-loop stability)."""
    import numpy as np

    from .closed_loop import closed_loop_stable
    from .costs import ReturnSpec
    from .plants import make_plant
    from .policies import get_policy

    pol = get_policy(policy)
    if pol.n_params != 1:
        raise UserError(f"--policy {policy} takes a vector theta; `mixtune cost` handles scalar policies only")
    if not (np.isfinite(sigma2) and sigma2 >= 0):
        raise UserError(f"--sigma2 {sigma2} must be a finite output-noise variance >= 0")
    th = np.asarray(theta, dtype=float)
    if not np.all(np.isfinite(th)):
        raise UserError("--theta must be finite numbers")
    p = make_plant(plant, noise_variance=sigma2)
    j = p.expected_return(pol, th, ReturnSpec(T=T, L=L))
    stable = closed_loop_stable(p.num, p.den, pol, th)
    for t, v, s in zip(th, j, stable):
        if not np.isfinite(v) or v > 1e300:
            console.print(f"theta={t:g}  the closed loop diverges: the cost overflows within L={L} steps", highlight=False)
            continue
        console.print(f"theta={t:g}  J={v:.6g}  closed loop {'stable' if s else 'UNSTABLE (finite only over L steps)'}",
                      highlight=False)


study_app = typer.Typer(help="Tune a real plant: an ask/tell study on an SQLite store.", no_args_is_help=True)
app.add_typer(study_app, name="study")

#: Exit code of `study ask` when the budget cannot pay for another experiment.
EXIT_BUDGET = 3


def _echo_json(obj) -> None:
    typer.echo(json.dumps(obj))


def _open_study(store: Path):
    from .study import Study

    return Study.open(store)


def _best_json(rec) -> dict:
    """A recommendation (or its JSON) as JSON; a hyperparameter fit that did not converge is also said on stderr."""
    if rec is None:
        return {"theta_star": None, "predicted_cost": None, "band": None}
    d = rec if isinstance(rec, dict) else rec.to_dict()
    if d.get("fit_warning") is not None:
        err_console.print(f"[bold yellow]warning:[/] the surrogate's hyperparameter fit did not converge "
                          f"({escape(d['fit_warning'])}); its prior-based hyperparameters are used", highlight=False)
    return d


@study_app.command("template")
def study_template():
    """Print a commented example config (redirect it into study.toml)."""
    from .study import TEMPLATE

    typer.echo(TEMPLATE, nl=False)


@study_app.command("create")
@user_errors
def study_create(
    store: Path = typer.Argument(..., help="The study file to create (e.g. study.db); never overwritten."),
    config: Path = typer.Option(..., "--config", help="TOML config (see `mixtune study template`)."),
    seed: Optional[int] = typer.Option(None, "--seed", help="Seed of the study's random draws (default: fresh, recorded in the store)."),
):
    """Create a study store from a config."""
    from .study import Study, load_config

    cfg = load_config(config)
    with Study.create(store, cfg, seed=seed) as study:
        b = study.store.budget()
        console.print(f"created {store}: strategy {study.strategy.name}, budget {b['n_tot']} samples, "
                      f"seed {study.store.meta()['seed']}; next: mixtune study ask {store}", highlight=False)


@study_app.command("ask")
@user_errors
def study_ask(store: Path = typer.Argument(..., help="The study file.")):
    """Print the next experiment as JSON (the pending one again until it is told or cancelled)."""
    from .errors import BudgetExhaustedError

    with _open_study(store) as study:
        try:
            exp = study.ask()
        except BudgetExhaustedError as exc:
            err_console.print(f"[bold]done:[/] {escape(str(exc))}", highlight=False)
            raise typer.Exit(code=EXIT_BUDGET) from None
        _echo_json(exp.to_dict())


@study_app.command("tell")
@user_errors
def study_tell(
    store: Path = typer.Argument(..., help="The study file."),
    id: int = typer.Option(..., "--id", help="Id of the pending experiment (from `study ask`)."),
    data: Path = typer.Option(..., "--data", help="CSV with header u,y: the applied input and the measured output."),
):
    """Record what the plant did; prints the updated theta* as JSON."""
    from .sysid import read_io_csv

    u, y = read_io_csv(data)
    with _open_study(store) as study:
        rec = study.tell(id, u, y)
        note = study.input_difference(id)
        if note is not None:
            err_console.print(f"note: {escape(note)}", highlight=False)
        outside = study.output_note(id)
        if outside is not None:
            err_console.print(f"[bold yellow]warning:[/] {escape(outside)}", highlight=False)
        row = study.store.get(id)
        if row is not None and row.rejected:
            err_console.print(f"[bold yellow]warning:[/] experiment {id} is kept but left out of the fit: "
                              f"{escape(row.rejected)}", highlight=False)
        _echo_json(_best_json(rec))


@study_app.command("cancel")
@user_errors
def study_cancel(
    store: Path = typer.Argument(..., help="The study file."),
    id: int = typer.Option(..., "--id", help="Id of the pending experiment."),
):
    """Cancel a pending experiment and give its budget back."""
    with _open_study(store) as study:
        study.cancel(id)
        b = study.store.budget()
    console.print(f"cancelled experiment {id}; {b['left']} of {b['n_tot']} samples left", highlight=False)


@study_app.command("status")
@user_errors
def study_status(store: Path = typer.Argument(..., help="The study file.")):
    """Budget, experiments, stale pending ones and theta* as JSON."""
    with _open_study(store) as study:
        _echo_json(study.status())


@study_app.command("best")
@user_errors
def study_best(store: Path = typer.Argument(..., help="The study file.")):
    """theta* with its predicted cost and 95 % band as JSON."""
    with _open_study(store) as study:
        _echo_json(_best_json(study.best_dict()))


@study_app.command("simulate")
@user_errors
def study_simulate(
    store: Path = typer.Argument(..., help="The study file."),
    seed: int = typer.Option(0, "--seed", help="Seed of the simulated plant's noise."),
):
    """Answer every ask with the config's \\[plant] until the budget is spent."""
    from .plants import LTIPlant

    with _open_study(store) as study:
        plant = study.config.make_plant(random_state=seed)
        rec = study.optimize(plant, progress=True)
        out = _best_json(rec)
        if rec is not None and isinstance(plant, LTIPlant):
            st = study.strategy.problem
            out["true_cost"] = float(plant.expected_return(st.policy, rec.theta_star[None, :], st.spec, st.reference)[0])
        _echo_json(out)


@study_app.command("report")
@user_errors
def study_report(
    store: Path = typer.Argument(..., help="The study file."),
    out: Path = typer.Option(..., "--out", help="Folder for study.png (created if missing)."),
):
    """PNG of the fusion GP with its points, the budget and theta*."""
    from .study.report import study_figure

    with _open_study(store) as study:  # a store that cannot be read leaves no folder behind
        if out.exists() and not out.is_dir():
            raise UserError(f"--out {out} is a file; give a folder for study.png")
        out.mkdir(parents=True, exist_ok=True)
        path = study_figure(study, out / "study.png")
    console.print(f"wrote {path}", highlight=False)


@study_app.command("dashboard")
@user_errors
def study_dashboard(
    store: Path = typer.Argument(..., help="The study file (opened read-only: the page never changes it)."),
    host: Optional[str] = typer.Option(None, "--host", help="Address to bind (default 127.0.0.1, this machine "
                                       "only). The page has no authentication: bind elsewhere only on a trusted "
                                       "network."),
    port: int = typer.Option(8765, "--port", help="Port to serve on."),
):
    """A live page of the study in the browser: budget, experiments, predicted cost, checks, signals."""
    from .study.dashboard import create_app

    if not 0 < port < 65536:
        raise UserError(f"--port {port} must be between 1 and 65535")
    bind = "127.0.0.1" if host is None else host
    if host is not None and host not in ("127.0.0.1", "localhost", "::1"):
        err_console.print(f"[bold yellow]warning:[/] serving on {escape(host)}: anyone who can reach this address can "
                          "read the study; the page has no authentication", highlight=False)
    app = create_app(store)  # a store that cannot be opened is one line before anything is served
    import uvicorn

    console.print(f"mixtune dashboard of {escape(str(store))} on http://{escape(bind)}:{port}/ (Ctrl-C stops it)",
                  highlight=False)
    uvicorn.run(app, host=bind, port=port, log_level="warning")


@study_app.command("export")
@user_errors
def study_export(
    store: Path = typer.Argument(..., help="The study file."),
    out: Path = typer.Option(..., "--out", help="Folder for experiments.csv, samples.csv and study.json."),
):
    """Write every experiment (inputs, outputs, theta, costs, timestamps) as CSV and JSON."""
    with _open_study(store) as study:
        paths = study.export(out)
    console.print("wrote " + ", ".join(str(p) for p in paths), highlight=False)


def _bench_names():
    from .bench import BENCHMARKS

    return Enum("BenchName", {n.replace("-", "_"): n for n in BENCHMARKS}, type=str)


BenchName = _bench_names()


@app.command()
@user_errors
def bench(
    full: bool = typer.Option(False, "--full/--quick", help="The README's sizes (long: the sweep and PILCO take "
                              "most of an hour on 2 cores) instead of quick ones (a few minutes)."),
    only: list[BenchName] = typer.Option(None, "--only", help="Run only this benchmark; repeat for several."),
    out: Path = typer.Option(Path("bench.json"), "--out", help="Where to write the JSON of every figure."),
    force: bool = typer.Option(False, "--force/--no-force", help="Overwrite --out if it exists."),
):
    """Run the benchmarks; print each figure beside its peer and target, write them all to one JSON."""
    from ._files import replace_atomic, write_atomic
    from .bench import dumps, run_benchmarks
    from .bench.report import console as wide, figures_table

    _check_out(out, force, "bench.json")
    names = [b.value for b in only] if only else None
    result = run_benchmarks(names, full=full, progress=lambda n: err_console.print(f"[bold]running[/] {n}", highlight=False))
    text = dumps(result)
    (replace_atomic if force else write_atomic)(out, text)
    wide().print(figures_table(result["figures"], f"mixtune bench ({'full' if full else 'quick'}) on "
                               f"{result['machine']['cpu']}, {result['machine']['cores']} cores"))
    console.print(f"wrote {out}", highlight=False)


@app.command("run")
@user_errors
def run_cmd(
    config: Path = typer.Argument(..., help="TOML study config with a \\[plant] section."),
    runs: int = typer.Option(20, "--runs", help="Independent simulated studies."),
    seed: int = typer.Option(0, "--seed", help="Seed of the whole sweep."),
    workers: int = typer.Option(1, "--workers", help="Dask LocalCluster workers (1 = in process)."),
    scheduler: Optional[str] = typer.Option(None, "--scheduler", help="Address of an existing Dask scheduler."),
    out: Optional[Path] = typer.Option(None, "--out", help="Output folder. Default: a new out/run[-N]."),
):
    """Run R independent simulated studies of a config: results.json (theta*, true cost) + PNG."""
    from .experiments.run import run_config
    from .study import load_config

    _at_least(("--runs", runs, 1), ("--workers", workers, 1))
    cfg = load_config(config)
    res = run_config(cfg, out, runs=runs, seed=seed, workers=workers, scheduler=scheduler)
    s = res.get("true_cost_summary")
    if s:
        console.print(f"true cost of theta* over {runs} studies: median {s['median']:.5g}, IQR {s['iqr']:.3g}, "
                      f"p90 {s['p90']:.5g}, max {s['max']:.5g}", highlight=False)
    counts = [f"{res[k]} {what}" for k, what in (("queries_over_limit", "queries over the cost limit"),
                                                  ("samples_outside", "output samples outside [safety] output limits"))
              if k in res]
    if counts:
        console.print("; ".join(counts), highlight=False)
    console.print(f"wall time {res['wall_time_s']:.1f} s; wrote {res['out_dir']}/results.json and fig_run.png",
                  highlight=False)


def main(argv=None):  # pragma: no cover - thin entry point
    """Entry point of the ``mixtune`` script."""
    try:
        app(args=argv, prog_name="mixtune")
    except SystemExit as exc:
        if exc.code == 130:
            # Ctrl-C, reported and the files left consistent: leave without the interpreter's
            # shutdown, in which about 1 run in 20 was killed by the same SIGINT (exit -2, not 130)
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(130)
        if exc.code not in (0, None):
            sys.exit(exc.code)
