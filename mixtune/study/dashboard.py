"""A live, read-only page of one study: ``mixtune study dashboard STUDY.db``.

:func:`create_app` gives a Starlette application that serves one page and its JSON routes:

* ``/api/version`` -- a number that changes when another process commits to the store (the page
  polls it every second and reloads the rest when it changes);
* ``/api/status``, ``/api/best`` -- what ``mixtune study status`` and ``study best`` print;
* ``/api/surface`` -- the predicted plant cost over ``Theta`` (1-D: a curve with its 95 % band;
  2-D and more: a contour through ``theta*``), both kinds of points, the safe set, the cost limit,
  the model checks and the surrogate's scores;
* ``/api/records`` -- every told record's signals in the rig's units, with the reference and the
  output limits;
* ``/api/next`` -- what ``study ask`` would return, without reserving it.

The store is opened ``mode=ro``: nothing the page does can change the study. The page writes
every string it shows with ``textContent`` (never as HTML), and Plotly.js is served from the
installed ``plotly`` package, so the page works without internet.
"""

from __future__ import annotations

import contextlib
import html
import threading
from pathlib import Path

import numpy as np

from ..errors import BudgetExhaustedError, MixtuneError
from .study import Study, measured_output

__all__ = ["create_app", "Dashboard", "SURFACE_POINTS"]

#: Points of the predicted-cost curve (1-D) and per side of its contour (d > 1).
SURFACE_POINTS = {1: 301, 2: 41}


def _plotly_js() -> Path:
    import plotly

    return Path(plotly.__file__).parent / "package_data" / "plotly.min.js"


def _floats(a) -> list:
    """A float array as nested JSON lists (non-finite values as ``None``)."""
    a = np.asarray(a, dtype=float)
    out = a.astype(object)
    out[~np.isfinite(a)] = None
    return out.tolist()


def _clean(obj):
    """``obj`` with every non-finite float as ``None`` (JSON has no NaN or inf)."""
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, (float, np.floating)):
        return float(obj) if np.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


class Dashboard:
    """What the page shows of one study, read through one read-only connection.

    Every request takes the lock (the connection and the strategy's fits are shared by the
    server's threads); the surface is computed once per set of told records and kept in memory.
    """

    def __init__(self, path):
        self.path = Path(path)
        self.study = Study.open(self.path, read_only=True)
        self._lock = threading.RLock()
        self._surface: tuple[tuple, dict] | None = None
        self._cache: dict = {}
        self._version: int | None = None

    def close(self):
        self.study.close()

    def _used(self) -> tuple:
        return tuple(self.study.store.used_ids())

    # ------------------------------------------------------------------ routes' payloads
    def _cached(self, name: str, compute):
        """``compute()`` once per state of the store: the answers are kept until another process
        commits a change (SQLite's ``data_version``), so a second browser or an unchanged poll
        costs a dictionary lookup."""
        with self._lock:
            v = self.study.store.data_version()
            if v != self._version:
                self._cache, self._version = {}, v
            if name not in self._cache:
                self._cache[name] = compute()
            return self._cache[name]

    def version(self) -> dict:
        with self._lock:
            return {"version": self.study.store.data_version(), "told": len(self._used())}

    def _rows(self) -> list:
        """The store's experiments, read once per state of the store."""
        return self._cached("rows", self.study.store.experiments)

    def status(self) -> dict:
        def compute():
            out = self.study.status(with_best=False, rows=self._rows())
            out["theta_star"] = self.best()["theta_star"]
            return out
        return self._cached("status", compute)

    def best(self) -> dict:
        return self._cached("best", self.study.best_dict)

    def meta(self) -> dict:
        """The study's name, strategy, policy, box and units (strings escaped by the page itself)."""
        cfg = self.study.config
        sig = cfg.signals
        return {"store": self.path.name, "strategy": cfg.strategy.name, "policy": cfg.policy.name,
                "param_names": list(self._problem().policy.param_names), "low": cfg.theta.low,
                "high": cfg.theta.high, "u_unit": sig.u_unit, "y_unit": sig.y_unit, "sample_time": sig.sample_time,
                "output_limits": self.study.output_limits}

    def _problem(self):
        return self.study.strategy.problem

    def records(self) -> dict:
        """The told records in the rig's raw units."""
        return self._cached("records", self._records)

    def _records(self) -> dict:
        rows = [r for r in self._rows() if r.state == "told"]
        out = []
        for r in rows:
            e = {"id": r.id, "kind": r.kind, "u": _floats(r.u), "y": _floats(measured_output(r)),
                 "theta": None if r.theta is None else _floats(r.theta),
                 "reference": None if r.reference is None else _floats(r.reference),
                 "rejected": r.rejected}
            out.append(e)
        return {"records": out, **self.meta()}

    def next_experiment(self) -> dict:
        """What ``study ask`` would return now, without reserving it."""
        return self._cached("next", self._next_experiment)

    def _next_experiment(self) -> dict:
        s = self.study
        pending = s.store.experiments("pending")
        if pending:
            return {"pending": True, "experiment": s._experiment(pending[0]).to_dict()}
        try:
            exp = s._next(s.store.n_asked(), s.store.budget()["left"])
        except BudgetExhaustedError as exc:
            return {"done": True, "message": str(exc)}
        if exp is None:
            return {"done": True, "message": "the study is complete: its strategy has run everything it planned"}
        return {"pending": False, "experiment": exp.to_dict()}

    def surface(self) -> dict:
        """The predicted cost over ``Theta`` with the points, the safe set and the checks (computed
        once per set of records the strategy uses)."""
        def compute():
            key = self._used()
            if self._surface is None or self._surface[0] != key:
                self._surface = (key, self._compute_surface())
            return self._surface[1]
        return self._cached("surface", compute)

    def _compute_surface(self) -> dict:
        rec = self.study.best()
        if rec is None:
            return {"empty": True, **self.meta()}
        problem = self._problem()
        box = problem.box
        d = box.shape[0]
        back = np.exp if rec.surrogate.design.warp == "log" else (lambda z: z)
        out = {"empty": False, "d": d, "theta_star": _floats(rec.theta_star), "predicted_cost": rec.predicted_cost,
               "band": _floats(rec.band), "cost_limit": rec.cost_limit, "surrogate": rec.surrogate_name,
               "scores": {k: float(v) for k, v in (rec.scores or {}).items()},
               "model_checks": None if rec.model_checks is None else rec.model_checks.to_dict(),
               "checks_line": None if rec.model_checks is None else rec.model_checks.line(),
               "input_limits": rec.input_limits, "input_nonlinearity": rec.input_nonlinearity, "model_replaced": rec.model_replaced, "noise_scale": rec.noise_scale,
               **self.meta()}
        if d == 1:
            grid = np.linspace(box[0, 0], box[0, 1], SURFACE_POINTS[1])
            m, v = rec.surrogate.predict(grid[:, None], warped=True)
            sd = np.sqrt(np.maximum(v, 0.0))
            out["curve"] = {"theta": _floats(grid), "mean": _floats(back(m)), "low": _floats(back(m - 1.96 * sd)),
                            "high": _floats(back(m + 1.96 * sd))}
        else:  # a contour over the first two parameters, the others at theta*
            n = SURFACE_POINTS[2]
            g0, g1 = np.linspace(*box[0], n), np.linspace(*box[1], n)
            pts = np.tile(rec.theta_star, (n * n, 1))
            pts[:, 0], pts[:, 1] = np.repeat(g0, n), np.tile(g1, n)
            m, _ = rec.surrogate.predict(pts, warped=True)
            out["contour"] = {"x": _floats(g0), "y": _floats(g1), "z": _floats(back(m).reshape(n, n).T),
                              "slice": d > 2}
        mb = rec.evidence.mb
        if mb is not None:
            out["model_points"] = {"theta": _floats(mb.theta), "mean": _floats(mb.mean), "sd": _floats(np.sqrt(mb.var))}
        mf = rec.evidence.mf
        out["queries"] = [{"n": i, "theta": _floats(e.theta), "mean": float(e.mean), "sd": float(np.sqrt(e.var_mean))}
                          for i, e in enumerate(mf, start=1)]
        safe = rec.safe_set
        if safe is not None:
            out["safe"] = {"theta": _floats(safe.theta), "mask": [bool(x) for x in safe.mask],
                           "interval": safe.interval()}
        return out


_PAGE = (Path(__file__).parent / "dashboard.html")


def create_app(path):
    """The Starlette application of the page of the study at ``path`` (opened read-only)."""
    from starlette.applications import Starlette
    from starlette.responses import FileResponse, HTMLResponse, JSONResponse, Response
    from starlette.routing import Route

    board = Dashboard(path)
    page = _PAGE.read_text(encoding="utf-8").replace("{{title}}", html.escape(board.path.name))

    def _json(fn):
        def endpoint(request):
            try:
                return JSONResponse(_clean(fn()))
            except MixtuneError as exc:  # a store that went away or is busy: said, not a traceback
                return JSONResponse({"error": str(exc)}, status_code=503)
        return endpoint

    routes = [
        Route("/", lambda request: HTMLResponse(page)),
        Route("/favicon.ico", lambda request: Response(status_code=204)),
        Route("/static/plotly.min.js", lambda request: FileResponse(_plotly_js(), media_type="text/javascript")),
        Route("/api/version", _json(board.version)),
        Route("/api/status", _json(board.status)),
        Route("/api/best", _json(board.best)),
        Route("/api/surface", _json(board.surface)),
        Route("/api/records", _json(board.records)),
        Route("/api/next", _json(board.next_experiment)),
    ]
    @contextlib.asynccontextmanager
    async def lifespan(app):
        try:
            yield
        finally:
            board.close()

    app = Starlette(routes=routes, lifespan=lifespan)
    app.state.board = board
    return app
