"""Printing benchmark figures as a table."""

from __future__ import annotations

from rich.console import Console
from rich.table import Table

__all__ = ["print_figures", "figures_table"]


def _fmt(v):
    return "" if v is None else f"{v:.4g}" if isinstance(v, float) else str(v)


def figures_table(figures: list[dict], title: str = "") -> Table:
    table = Table(title=title)
    for col in ("benchmark", "figure", "value", "peer", "peer value", "ratio", "target", "met"):
        table.add_column(col, overflow="fold")
    for f in figures:
        target = "" if f["target"] is None else ("<= " if f["target_is_max"] else ">= ") + _fmt(f["target"])
        met = {True: "yes", False: "[red]no[/]", None: ""}[f["met"]]
        table.add_row(f["benchmark"], f["name"], f"{_fmt(f['value'])} {f['unit']}", f["peer"] or "", _fmt(f["peer_value"]),
                      _fmt(f["ratio"]), target, met)
    return table


def print_figures(figures, title: str = "") -> None:
    """Print :class:`~mixtune.bench.Figure` objects (or their dicts) as one table."""
    rows = [f if isinstance(f, dict) else f.as_dict() for f in figures]
    console().print(figures_table(rows, title))


def console(stderr: bool = False) -> Console:
    """A console wide enough for the table when the output is not a terminal (a log, a pipe)."""
    c = Console(stderr=stderr)
    return c if c.is_terminal else Console(stderr=stderr, width=200)
