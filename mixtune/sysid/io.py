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


def _decode(path: Path, raw: bytes) -> str:
    if raw.startswith((b"\xff\xfe", b"\xfe\xff")):
        return raw.decode("utf-16")
    try:
        return raw.decode("utf-8-sig")  # a UTF-8 byte-order mark is dropped
    except UnicodeDecodeError:
        raise MixtuneError(f"{path} is not UTF-8 or UTF-16 text; save it as a UTF-8 CSV") from None


def _delimiter(header: str) -> str:
    counts = {d: header.count(d) for d in (",", ";", "\t")}
    best = max(counts, key=counts.get)
    return best if counts[best] else ","


def read_io_csv(path, u_col: str = "u", y_col: str = "y") -> tuple[np.ndarray, np.ndarray]:
    """Read the input and output columns of a CSV file with a header row.

    The delimiter (``,``, ``;`` or tab) is taken from the header; UTF-8 (with or
    without a byte-order mark) and UTF-16 are read. Duplicate column names,
    rows with missing or extra fields and non-numbers are refused with the line.
    """
    path = Path(path)
    if path.is_dir():
        raise MixtuneError(f"data file {str(path)!r} is a folder; pass the path of a CSV file with columns u,y")
    if not path.is_file():
        raise MixtuneError(f"data file {str(path)!r} does not exist; pass the path of a CSV with columns u,y")
    if u_col == y_col:
        raise MixtuneError(f"the input and output columns are both {u_col!r}; name two different columns")
    text = _decode(path, path.read_bytes())
    lines = text.splitlines()
    while lines and not lines[-1].strip():
        lines.pop()
    if not lines or not lines[0].strip():
        raise MixtuneError(f"{path} is empty; it needs a header row naming the columns (e.g. u,y)")
    delim = _delimiter(lines[0])
    try:
        rows = list(csv.reader(lines, delimiter=delim))
    except csv.Error as exc:
        raise MixtuneError(f"{path} is not a readable CSV file ({exc})") from None
    names = [n.strip() for n in rows[0]]
    seen = {}
    for i, n in enumerate(names):
        if n in seen:
            raise MixtuneError(f"{path}: the column name {n!r} appears twice (columns {seen[n] + 1} and {i + 1}); "
                               "rename one so it is clear which to use")
        seen[n] = i
    for col, opt in ((u_col, "--u-col"), (y_col, "--y-col")):
        if col not in seen:
            raise MixtuneError(f"{path} has no column {col!r} (columns: {', '.join(names)}); name the right one with {opt}")
    body = rows[1:]
    if not body:
        raise MixtuneError(f"{path} has a header but no data rows")
    out = ([], [])
    for line_no, row in enumerate(body, start=2):
        if len(row) != len(names):
            raise MixtuneError(f"{path}, line {line_no} has {len(row)} field(s) but the header has {len(names)}; "
                               "every row needs one value per column")
        for k, col in enumerate((u_col, y_col)):
            raw = row[seen[col]].strip()
            try:
                out[k].append(float(raw))
            except ValueError:
                raise MixtuneError(f"{path}, line {line_no}: column {col!r} has {raw!r}, which is not a number") from None
    return np.array(out[0]), np.array(out[1])
