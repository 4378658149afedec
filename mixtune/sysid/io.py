"""Reading identification data and building estimators by name (used by the CLI)."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from .linear import ARX, FIR
from .pem import ARMAX, BJ, OE
from ..errors import MixtuneError

__all__ = ["ESTIMATORS", "make_estimator", "read_io_csv"]

ESTIMATORS = {"fir": FIR, "arx": ARX, "armax": ARMAX, "oe": OE, "bj": BJ}
_ORDER_KEYS = {
    "fir": ("n", "nk"),
    "arx": ("na", "nb", "nk"),
    "armax": ("na", "nb", "nc", "nk"),
    "oe": ("nb", "nf", "nk"),
    "bj": ("nb", "nc", "nd", "nf", "nk"),
}


def make_estimator(model: str, kernel=None, **orders):
    """Build an estimator from its name, a kernel name and the orders that apply.

    Orders given as ``None`` keep the estimator's default; orders that do not
    belong to the structure are rejected.
    """
    key = str(model).lower()
    if key not in ESTIMATORS:
        raise MixtuneError(f"unknown model {model!r}; choose one of {', '.join(ESTIMATORS)}")
    allowed = _ORDER_KEYS[key]
    given = {k: v for k, v in orders.items() if v is not None}
    extra = sorted(set(given) - set(allowed))
    if extra:
        raise MixtuneError(
            f"{key.upper()} has no order(s) {', '.join(extra)}; its orders are {', '.join(allowed)}"
        )
    kw = dict(given)
    if key in ("fir", "arx"):
        kw["kernel"] = "tc" if kernel is None else kernel
    elif kernel not in (None, "none"):
        raise MixtuneError(
            f"kernel-based PEM is available for FIR and ARX only, not {key.upper()}; "
            "use --kernel none or --model fir/arx"
        )
    return ESTIMATORS[key](**kw)


def read_io_csv(path, u_col: str = "u", y_col: str = "y") -> tuple[np.ndarray, np.ndarray]:
    """Read the input and output columns of a CSV file with a header row."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"data file {str(path)!r} does not exist; pass the path of a CSV with columns u,y")
    with path.open(newline="") as fh:
        reader = csv.DictReader(fh)
        if reader.fieldnames is None:
            raise MixtuneError(f"{path} is empty; it needs a header row naming the columns (e.g. u,y)")
        names = [n.strip() for n in reader.fieldnames]
        for col, opt in ((u_col, "--u-col"), (y_col, "--y-col")):
            if col not in names:
                raise MixtuneError(
                    f"{path} has no column {col!r} (columns: {', '.join(names)}); "
                    f"name the right one with {opt}"
                )
        rows = list(reader)
    if not rows:
        raise MixtuneError(f"{path} has a header but no data rows")
    out = []
    for col in (u_col, y_col):
        vals = []
        for i, row in enumerate(rows, start=2):
            raw = {k.strip(): v for k, v in row.items() if k is not None}.get(col)
            try:
                vals.append(float(raw))
            except (TypeError, ValueError):
                raise MixtuneError(f"{path}, line {i}: column {col!r} has {raw!r}, which is not a number") from None
        out.append(np.array(vals))
    return out[0], out[1]
