"""A study's data out of the store: ``experiments.csv``, ``samples.csv`` and ``study.json``."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import numpy as np

from .._files import write_atomic
from ..errors import MixtuneError
from .store import Store

__all__ = ["export_store"]


def export_store(store: Store, spec, out_dir) -> list[Path]:
    """Write every experiment of ``store`` in ``out_dir`` (refused if a file of the export is there);
    ``spec``: the study's return, for each query's model-free cost ``J_mf``."""
    out = Path(out_dir)
    names = ("experiments.csv", "samples.csv", "study.json")
    clash = [n for n in names if (out / n).exists()]
    if clash:
        raise MixtuneError(f"{out / clash[0]} already exists; choose another --out (exports are never overwritten)")
    out.mkdir(parents=True, exist_ok=True)
    rows = store.experiments()
    exp_csv, smp_csv = io.StringIO(), io.StringIO()
    w = csv.writer(exp_csv)
    d = max([r.theta.size for r in rows if r.theta is not None] or [0])
    w.writerow(["id", "kind", "state", "n_samples", *[f"theta{i}" for i in range(d)], "J_mf", "asked_at",
                "told_at", "cancelled_at", "rejected"])
    s = csv.writer(smp_csv)
    ny = max([r.y.shape[1] for r in rows if r.y is not None and r.y.ndim == 2] or [0])
    s.writerow(["id", "t", "u", *([f"y{i}" for i in range(ny)] if ny else ["y"]), "r"])
    records = []
    for r in rows:
        j = ""
        if r.state == "told" and r.kind == "query":
            with np.errstate(over="ignore", invalid="ignore"):
                j = repr(float(spec.returns(spec.stage_costs(r.y, r.u, r.reference))))
        th = [] if r.theta is None else [repr(float(v)) for v in r.theta]
        w.writerow([r.id, r.kind, r.state, r.n_samples, *th, *[""] * (d - len(th)), j, r.asked_at,
                    r.told_at or "", r.cancelled_at or "", r.rejected or ""])
        if r.state == "told":
            ref = r.reference if r.reference is not None else np.full(r.n_samples, np.nan)
            for t in range(r.n_samples):
                ys = [repr(float(v)) for v in np.atleast_1d(r.y[t])]
                s.writerow([r.id, t, repr(float(r.u[t])), *ys, *[""] * (max(ny, 1) - len(ys)),
                            "" if np.isnan(ref[t]) else repr(float(ref[t]))])
        records.append({k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in vars(r).items()})
    meta = store.meta()
    doc = {"meta": meta, "budget": store.budget(), "experiments": records}
    paths = [out / n for n in names]
    for p, text in zip(paths, (exp_csv.getvalue(), smp_csv.getvalue(), json.dumps(doc, indent=1))):
        write_atomic(p, text)
    return paths
