"""The ``mixtune`` command line."""

from __future__ import annotations

import functools
import json
import sys
from enum import Enum
from importlib import resources
from pathlib import Path
from typing import Optional

import typer
from rich.console import Console

from . import __version__

__all__ = ["app", "main"]

app = typer.Typer(
    help="Tune feedback-controller parameters under a budget of plant interactions.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
console = Console()
err_console = Console(stderr=True, soft_wrap=True)


class UserError(Exception):
    """An error caused by the user's input: reported without a traceback."""


def user_errors(func):
    """Turn bad-input exceptions into a clear message and exit code 2."""

    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        try:
            return func(*args, **kwargs)
        except (UserError, ValueError, TypeError, FileNotFoundError, FileExistsError, KeyError) as exc:
            msg = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
            err_console.print(f"[bold red]error:[/] {msg}", highlight=False)
            raise typer.Exit(code=2) from None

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


def _check_out(path: Path, force: bool) -> Path:
    if path.exists() and not force:
        raise FileExistsError(f"{path} already exists; choose another --out or pass --force to overwrite it")
    path.parent.mkdir(parents=True, exist_ok=True)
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
    force: bool = typer.Option(False, "--force", help="Overwrite --out if it exists."),
):
    """Identify a model (with its posterior covariance) from input/output data."""
    from .sysid import make_estimator, read_io_csv

    if data is None:
        data = Path(str(resources.files("mixtune") / "data" / "prototype_id.csv"))
    u, y = read_io_csv(data, u_col, y_col)
    orders = dict(n=n, na=na, nb=nb, nc=nc, nd=nd, nf=nf, nk=nk)
    if model == ModelName.fir and n is None:
        orders["n"] = 50
    if model == ModelName.arx:
        orders["na"] = 10 if na is None else na
        orders["nb"] = 10 if nb is None else nb
    est = make_estimator(model.value, None if kernel is None else kernel.value, **orders)
    est.fit(u, y)
    _check_out(out, force)
    summary = est.to_dict()
    summary["data"] = str(data)
    out.write_text(json.dumps(summary, indent=2))
    hyp = ", ".join(f"{k}={v:.4g}" for k, v in est.hyperparameters_.items()) or "none"
    lml = "n/a" if est.log_marginal_likelihood_ is None else f"{est.log_marginal_likelihood_:.2f}"
    console.print(
        f"[bold]{model.value.upper()}[/] kernel={summary['kernel']} orders={summary['orders']} on {u.size} samples\n"
        f"noise variance {est.noise_variance_:.4g} (simulation residual {est.output_noise_variance_:.4g}), "
        f"hyperparameters: {hyp}, log marginal likelihood: {lml}\n"
        f"unstable fraction of 1000 posterior samples: {est.unstable_fraction(1000, random_state=0):.3f}\n"
        f"wrote {out}"
    )


def main(argv=None):  # pragma: no cover - thin entry point
    """Entry point of the ``mixtune`` script."""
    try:
        app(args=argv, prog_name="mixtune")
    except SystemExit as exc:
        if exc.code not in (0, None):
            sys.exit(exc.code)
