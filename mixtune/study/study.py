"""The ask/tell study: what to run on the plant next, and what it did.

A :class:`Study` joins a :class:`~mixtune.study.store.Store` (every experiment,
the budget, the config) and a sequential :class:`~mixtune.strategies.Strategy`.
``ask`` proposes the next experiment and reserves its budget, ``tell`` records
the plant's answer and returns the updated ``theta*``, ``cancel`` gives a pending
experiment's budget back. Nothing else is kept in memory, so a study stopped at
any moment resumes from its file.
"""

from __future__ import annotations

import hashlib
import io
import json
import random
import tempfile
import time
import zipfile
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Callable

import numpy as np

from .. import __version__
from ..asktell import Experiment, Recommendation, Record
from ..errors import BudgetExhaustedError, MixtuneError, StoreError
from .config import StudyConfig, upgrade_stored
from .store import Store, StoredExperiment

if TYPE_CHECKING:  # the strategies and plants import the numerical stack: not needed to read a study
    from ..plants import Plant
    from ..strategies import Strategy

__all__ = ["Study", "answer", "simulate"]


def _seed_to_json(seed):
    if isinstance(seed, np.random.SeedSequence):
        return {"entropy": int(seed.entropy), "spawn_key": [int(k) for k in seed.spawn_key]}
    return int(seed)


def _seed_from_json(value):
    if isinstance(value, dict):
        return np.random.SeedSequence(int(value["entropy"]), spawn_key=tuple(value["spawn_key"]))
    return int(value)


#: Largest magnitude of a told sample: its square (every cost is one) must not overflow.
MAX_SAMPLE = 1e150
#: Errors a strategy raises when a told record is one it cannot use (an exact fit, costs that are not
#: positive and finite, a singular matrix, an overflow): that record is kept but left out of the fit.
_DATA_ERRORS = (ValueError, ArithmeticError, np.linalg.LinAlgError)
#: The applied input of an identification experiment must correlate with the asked one at least this
#: well: below it, the file is another experiment's.
MIN_INPUT_CORRELATION = 0.5


#: :meth:`Study.best_dict` before any data
_BEFORE_DATA = {"theta_star": None, "predicted_cost": None, "band": None}


def measured_output(row: StoredExperiment) -> np.ndarray:
    """The measured output of a told record (its first column, for a state-feedback query's states)."""
    return np.asarray(row.y, dtype=float).reshape(row.n_samples, -1)[:, 0]


def _experiment_from(d: dict) -> Experiment:
    """An :class:`Experiment` from :meth:`Experiment.to_dict` (kept answers)."""
    arr = lambda k: None if d.get(k) is None else np.asarray(d[k], dtype=float)  # noqa: E731
    return Experiment(d["kind"], int(d["n_samples"]), u=arr("u"), theta=arr("theta"), reference=arr("reference"))


def _finite(x, name: str, rows: bool = False) -> np.ndarray:
    """``x`` as a finite 1-D array; with ``rows``, a 2-D ``samples x n`` array (a measured state) is kept."""
    a = np.asarray(x, dtype=float)
    a = a if rows and a.ndim == 2 else a.reshape(-1)
    bad = np.flatnonzero(~np.isfinite(a).reshape(a.shape[0], -1).all(axis=1))
    if bad.size:
        raise MixtuneError(f"column {name} has {bad.size} row(s) with NaN/inf (first in row {bad[0] + 1}); "
                           "fix the record before telling it")
    big = np.flatnonzero((np.abs(a) > MAX_SAMPLE).reshape(a.shape[0], -1).any(axis=1))
    if big.size:
        raise MixtuneError(f"column {name} has {big.size} value(s) beyond {MAX_SAMPLE:g} (first in row {big[0] + 1}: "
                           f"{a.reshape(a.shape[0], -1)[big[0]].max():.3g}), whose squares overflow; no sensor reads "
                           "that: fix the record before telling it")
    return a


def _checked_record(row: StoredExperiment, u, y, state_output: bool) -> tuple[np.ndarray, np.ndarray]:
    """``(u, y)`` of a record told for ``row``, or a one-line error when no plant could have produced it."""
    id = row.id
    shape = np.shape(y)
    if len(shape) > 2 or (len(shape) == 2 and shape[1] > 1 and not state_output):
        raise MixtuneError(f"the output of experiment {id} has shape {shape} ({shape[-1]} columns) but this study "
                           "reads one measured output per sample; tell one column y")
    u, y = _finite(u, "u"), _finite(y, "y", rows=state_output)
    if u.size != row.n_samples or y.shape[0] != row.n_samples:
        raise MixtuneError(f"experiment {id} asked for {row.n_samples} samples but the record has {u.size} inputs "
                           f"and {y.shape[0]} outputs; tell the whole record of that experiment")
    if row.kind == "identify":
        if np.ptp(y) == 0:
            raise MixtuneError(f"the output of experiment {id} is constant ({y[0]:.6g}) while its input varies: "
                               "nothing can be identified from it; check that the sensor is connected")
        off = np.flatnonzero(~np.isclose(u, row.u_asked, rtol=1e-6, atol=1e-9))
        if off.size and np.ptp(row.u_asked) > 0:
            r = np.corrcoef(u, row.u_asked)[0, 1] if np.ptp(u) > 0 else 0.0
            if not r >= MIN_INPUT_CORRELATION:
                raise MixtuneError(
                    f"the input told for experiment {id} is not the one asked (correlation {r:.2f} with it, "
                    f"below {MIN_INPUT_CORRELATION}); tell the record of that experiment")
    return u, y


class Study:
    """A tuning study over a store.

    Use :meth:`create` for a new study file, :meth:`open` to resume one, and
    :meth:`simulated` for an in-memory study driven by a simulated plant.

    Examples
    --------
    >>> from mixtune.problem import TuningProblem
    >>> from mixtune.strategies import FixedSplit
    >>> from mixtune.plants import make_plant
    >>> study = Study.simulated(FixedSplit(TuningProblem(n_mc=50), n_queries=2, seed=0))
    >>> exp = study.ask()
    >>> print(exp.kind, exp.n_samples)
    identify 100
    >>> best = study.optimize(make_plant("prototype", random_state=0), progress=False)
    >>> study.status()["budget"]
    {'n_tot': 200, 'used': 200, 'reserved': 0, 'left': 0}
    """

    def __init__(self, store: Store, strategy: Strategy | None = None, config: StudyConfig | None = None, seed=None,
                 *, factory: Callable[[], Strategy] | None = None):
        self.store = store
        self._strategy = strategy
        self.config = config
        self.seed = seed
        #: builds the strategy when no config does (:func:`simulate` through a file store)
        self._factory = factory
        if strategy is None and config is None and factory is None:
            raise MixtuneError("a study needs a strategy or a config to build one")

    @property
    def strategy(self) -> Strategy:
        """The sequential strategy, built from the config on first use (reading a study's kept
        answers needs none)."""
        if self._strategy is None:
            self._strategy = self._factory() if self._factory is not None else self.config.strategy_object(self.seed)
            self._strategy.remember(self.store.answer(self._memo_key()))
            self._strategy.curve_source = self._stored_curves
        return self._strategy

    def _strategy_name(self) -> str:
        """The strategy's name, without building it for a study that only reads its kept answers."""
        if self._strategy is None and self.config is not None:
            return self.config.strategy.name
        return self.strategy.name

    def _memo_key(self) -> str:
        return "memo:" + json.dumps({"seed": _seed_to_json(self.seed), "version": __version__})

    def _curves_key(self, ids) -> str:
        """The prefix of the keys of an identification's kept curves (the parts they hold follow)."""
        return f"{self._memo_key()}:curves:{','.join(map(str, ids))}:"

    def _stored_curves(self, ids) -> dict | None:
        """The arrays of the fullest curves kept for identification ``ids`` (:meth:`Strategy.memo_curves`)."""
        prefix = self._curves_key(ids)
        keys = sorted(self.store.blob_keys(prefix), key=lambda k: len(k[len(prefix):].split("+")))
        if not keys:
            return None
        try:
            with np.load(io.BytesIO(self.store.blob(keys[-1])), allow_pickle=False) as z:
                return {k: z[k] for k in z.files}
        except (ValueError, OSError, EOFError, TypeError, zipfile.BadZipFile):
            return None  # damaged: computed again

    def _keep_memo(self) -> None:
        if self._strategy is not None and (self.config is not None or self._factory is not None) and self.seed is not None:
            memo = self._strategy.memo()
            if memo != self.store.answer(self._memo_key()):
                self.store.keep_answer(self._memo_key(), memo)
            for ids, arrays in self._strategy.memo_curves().items():
                prefix = self._curves_key(ids)
                parts = "+".join(sorted({name.partition(".")[0] for name in arrays}))
                kept = self.store.blob_keys(prefix)
                if prefix + parts in kept:
                    continue
                buf = io.BytesIO()
                np.savez(buf, **arrays)
                self.store.keep_blob(prefix + parts, buf.getvalue(), replaces=kept)

    # ------------------------------------------------------------------ construction
    @classmethod
    def create(cls, path, config: StudyConfig, seed=None) -> "Study":
        """Create a study file at ``path`` (refused if it exists).

        ``seed``: an int or a :class:`numpy.random.SeedSequence` (default: fresh
        entropy); it is recorded in the store, so the study is reproducible.
        """
        if seed is None:
            seed = int(np.random.SeedSequence().entropy % (2**63))
        strategy = config.strategy_object(seed)  # fails on a bad config before any file is touched
        meta = {"config": config.model_dump(mode="json"), "seed": _seed_to_json(seed), "n_tot": config.budget.n_tot,
                "mixtune_version": __version__, "stale_after_s": config.study.stale_after_hours * 3600.0}
        return cls(Store.create(path, meta), strategy, config, seed)

    @classmethod
    def open(cls, path, *, timeout: float = 30.0, read_only: bool = False) -> "Study":
        """Open an existing study file (``read_only``: ``mode=ro``, for a page that shows it)."""
        store = Store(path, timeout=timeout, read_only=read_only)
        meta = store.meta()
        try:
            # validated in full when the study was created: the strategy is built when it is needed
            config = StudyConfig.model_validate(upgrade_stored(meta["config"]), context={"stored": True})
            seed = _seed_from_json(meta["seed"])
        except (KeyError, TypeError, ValueError) as exc:
            store.close()
            raise StoreError(f"the config stored in {path} is not readable ({type(exc).__name__}); "
                             "the store is damaged or from another program") from None
        return cls(store, None, config, seed)

    @classmethod
    def simulated(cls, strategy: Strategy) -> "Study":
        """An in-memory study (same engine, nothing on disk)."""
        return cls(Store.memory({"n_tot": strategy.problem.n_total, "stale_after_s": None}), strategy)

    def close(self):
        self.store.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # ------------------------------------------------------------------ ask / tell
    @staticmethod
    def _experiment(row: StoredExperiment) -> Experiment:
        return Experiment(row.kind, row.n_samples, u=row.u_asked, theta=row.theta, reference=row.reference, id=row.id)

    @property
    def offsets(self) -> tuple[float, float]:
        """``(u_offset, y_offset)``: the rig's operating point (``[signals]``); the store holds raw signals."""
        s = None if self.config is None else self.config.signals
        return (0.0, 0.0) if s is None else (float(s.u_offset), float(s.y_offset))

    def _raw(self, exp: Experiment) -> Experiment:
        """A proposal of the strategy (deviations) in the rig's raw units."""
        u0, y0 = self.offsets
        return replace(exp, u=None if exp.u is None else exp.u + u0,
                       reference=None if exp.reference is None else exp.reference + y0)

    def history(self) -> tuple[Record, ...]:
        """The told experiments the strategy uses (not rejected), in the order they were asked, as
        deviations from the operating point."""
        u0, y0 = self.offsets
        return tuple(Record(r.id, r.kind, r.n_samples, r.u - u0, r.y - y0, r.theta,
                            None if r.reference is None else r.reference - y0)
                     for r in self.store.experiments("told") if r.rejected is None)

    def _guarded(self, fn):
        """``fn(history)``; when it fails on the data (:data:`_DATA_ERRORS`) and succeeds without the
        latest told record, that record is kept but rejected (left out of the fit, with the reason)."""
        from ..optim import kept_fits

        history = self.history()
        with kept_fits(self.strategy.kept_fits):  # the fits of earlier processes, and this one's for the next
            try:
                return fn(history)
            except _DATA_ERRORS as exc:
                if not history:
                    raise
                failure = exc
            try:
                out = fn(history[:-1])
            except _DATA_ERRORS:
                raise failure from None  # not that record's doing
            reason = f"the strategy cannot use this record: {failure}"
            try:
                self.store.reject(history[-1].id, reason)
            except StoreError:
                pass  # a read-only store: the answer stands, the rejection is made by the next writer
            return out

    def ask(self) -> Experiment:
        """The next experiment: the pending one if there is one, else a new proposal with its budget reserved.

        Raises :class:`~mixtune.errors.BudgetExhaustedError` when the strategy has
        nothing more to run or the budget cannot pay for it.
        """
        for attempt in range(50):
            if attempt >= 3:  # other processes keep winning the race: step aside for a moment
                time.sleep(random.uniform(0.0, 0.002 * attempt))
            pending = self.store.experiments("pending")
            if pending:
                return self._experiment(pending[0])
            step, budget = self.store.n_asked(), self.store.budget()
            exp = self._next(step, budget["left"])
            if exp is None:
                raise BudgetExhaustedError(
                    f"the study is complete: its strategy ({self._strategy_name()}) has run everything it planned "
                    f"({budget['used']} of {budget['n_tot']} samples used); see `mixtune study best`")
            new_id = self.store.add_pending(exp.kind, exp.n_samples, step=step, theta=exp.theta, u_asked=exp.u,
                                            reference=exp.reference)
            if new_id >= 0:
                return replace(exp, id=new_id)
            # another process asked or told in between: look again
        raise StoreError(f"the store {self.store.path} keeps changing under this process; is another one asking in a loop?")

    # ------------------------------------------------------------------ kept answers
    def _answer_key(self, what: str, **extra) -> str:
        """The key of an answer derived from the records the strategy uses: the same records, seed,
        config and mixtune version give the same answer in any process. It starts with the digest of
        the records used (:meth:`Store.keep_answer` drops the answers of other records)."""
        used = self.store.used_ids()
        digest = hashlib.sha256(json.dumps({"used": used, "version": __version__}).encode()).hexdigest()
        return digest + ":" + json.dumps({"what": what, **extra}, sort_keys=True)

    def _next(self, step: int, budget_left: int) -> Experiment | None:
        """The strategy's next proposal (kept in the store, so that an ``ask`` after a ``tell`` is instant)."""
        key = self._answer_key("next", step=int(step), budget_left=int(budget_left))
        kept = self.store.answer(key)
        if kept is not None:
            return None if kept.get("none") else _experiment_from(kept)
        exp = self._guarded(lambda history: self.strategy.propose(history, step, budget_left))
        exp = None if exp is None else self._raw(exp)
        key = self._answer_key("next", step=int(step), budget_left=int(budget_left))  # a rejection changes it
        self.store.keep_answer(key, {"none": True} if exp is None else exp.to_dict())
        self._keep_memo()
        return exp

    def best_dict(self) -> dict:
        """:meth:`best` as JSON (``theta_star`` etc. ``None`` before any data), read from the store when a
        process has computed it for these records; nothing numerical is imported then."""
        kept = self.store.answer(self._answer_key("best"))
        if kept is not None:
            return kept
        rec = self.best()
        return _BEFORE_DATA if rec is None else rec.to_dict()

    def tell(self, id: int, u, y, *, recommend: bool = True) -> Recommendation | None:
        """Record what the plant did for pending experiment ``id``; returns the updated ``theta*``.

        ``u`` is the input applied (for an identification experiment: the input
        that was asked) and ``y`` the measured output, ``n_samples`` of each.
        """
        row = self.store.get(int(id))
        if row is None:
            raise StoreError(f"there is no experiment {id} in {self.store.path}; see `mixtune study status` for the ids")
        if row.state != "pending":
            raise StoreError(f"experiment {id} is already {row.state}; only a pending experiment can be told")
        state_output = row.kind == "query" and getattr(self.strategy.problem.policy, "state_feedback", False)
        u, y = _checked_record(row, u, y, state_output)
        self.store.record(row.id, u, y)
        if not recommend:
            return None
        rec = self.best()
        # the next proposal too, while the fits are in memory: the next ask reads it
        budget = self.store.budget()
        if not self.store.experiments("pending"):
            try:
                self._next(self.store.n_asked(), budget["left"])
            except MixtuneError:
                pass  # the ask will say it
        return rec

    def input_difference(self, id: int) -> str | None:
        """One line on how the input applied in experiment ``id`` differs from the one asked (an actuator
        that clips or limits its rate), or ``None`` when it does not; the fit uses the applied input."""
        row = self.store.get(int(id))
        if row is None or row.u is None or row.u_asked is None:
            return None
        off = np.flatnonzero(~np.isclose(row.u, row.u_asked, rtol=1e-6, atol=1e-9))
        if not off.size:
            return None
        gap = np.abs(row.u - row.u_asked)
        return (f"the input applied in experiment {id} differs from the one asked in {off.size} of {row.n_samples} "
                f"samples (at most {gap.max():.3g}, first in row {off[0] + 1}); the fit uses the applied input")

    @property
    def output_limits(self) -> tuple[float, float] | None:
        """``[safety] output_low/high`` in raw units (an absent side is infinite), or ``None``."""
        if self.config is None:
            lim = self.strategy.problem.output_limits
            return None if lim is None else tuple(float(x) for x in lim)
        return self.config.safety.output_limits(0.0)

    def output_outside(self, id: int, row=None) -> int | None:
        """How many output samples of told experiment ``id`` (its stored ``row``, if the caller has
        it) left the output limits (``None``: no limits or not told)."""
        lim = self.output_limits
        row = self.store.get(int(id)) if row is None else row
        if lim is None or row is None or row.y is None:
            return None
        y = measured_output(row)
        return int(np.count_nonzero((y < lim[0]) | (y > lim[1])))

    def output_note(self, id: int) -> str | None:
        """One line when the plant's output in experiment ``id`` left the output limits, else ``None``."""
        row = self.store.get(int(id))
        n = self.output_outside(id, row)
        if not n:
            return None
        y = measured_output(row)
        lo, hi = self.output_limits
        return (f"the output of experiment {id} left the limits [{lo:g}, {hi:g}] in {n} of {row.n_samples} samples "
                f"(from {y.min():.4g} to {y.max():.4g})")

    def cancel(self, id: int) -> None:
        """Cancel pending experiment ``id`` and release its budget."""
        self.store.cancel(int(id))

    def best(self) -> Recommendation | None:
        """``theta*`` with its predicted cost and 95 % band from everything told (``None`` before any data).

        A told record the strategy cannot use is kept, rejected with the reason (:meth:`status` lists it).
        The answer's JSON is kept in the store for :meth:`best_dict`."""
        rec = self._guarded(self.strategy.recommend)
        self.store.keep_answer(self._answer_key("best"), _BEFORE_DATA if rec is None else rec.to_dict())
        self._keep_memo()
        return rec

    def status(self, *, with_best: bool = True, now: float | None = None, rows=None) -> dict:
        """Budget, every experiment with its state, the stale pending ones and ``theta*`` (``rows``: the
        store's experiments, when the caller has just read them)."""
        now = time.time() if now is None else now
        limit = self.store.meta().get("stale_after_s")
        rows = self.store.experiments() if rows is None else rows
        lims = self.output_limits
        exps = []
        for r in rows:
            e = {"id": r.id, "kind": r.kind, "state": "rejected" if r.rejected else r.state, "n_samples": r.n_samples,
                 "asked_at": r.asked_at}
            if r.rejected:
                e["reason"] = r.rejected
            if r.theta is not None:
                e["theta"] = r.theta.tolist()
            if r.told_at is not None:
                e["told_at"] = r.told_at
                outside = self.output_outside(r.id, r) if lims is not None else None
                if outside is not None:
                    e["output_outside"] = outside
            exps.append(e)
        stale = [r.id for r in rows if r.state == "pending" and limit is not None and now - r.asked_at > limit]
        best = self.best_dict() if with_best else _BEFORE_DATA
        return {"budget": self.store.budget(), "experiments": exps, "stale": stale, "theta_star": best["theta_star"]}

    # ------------------------------------------------------------------ driving a plant
    def optimize(self, plant: Plant, *, progress: bool = True) -> Recommendation | None:
        """Answer every ask with ``plant`` until the strategy is done or the budget is spent."""
        budget = self.store.budget()
        from ..plants import BudgetedPlant

        oracle = BudgetedPlant(plant, budget["left"] + budget["reserved"])
        policy = self.strategy.problem.policy
        bar = _Bar(budget["n_tot"], budget["used"], progress)
        with bar:
            while True:
                try:
                    exp = self.ask()
                except BudgetExhaustedError:
                    break
                u0, y0 = self.offsets  # the simulated plant lives in deviations
                dev = replace(exp, u=None if exp.u is None else exp.u - u0,
                              reference=None if exp.reference is None else exp.reference - y0)
                u, y = answer(dev, oracle, policy)
                self.tell(exp.id, u + u0, y + y0, recommend=False)
                bar.advance(exp.n_samples)
        return self.best()

    # ------------------------------------------------------------------ getting data out
    def export(self, out_dir) -> list[Path]:
        """Write every experiment as ``experiments.csv``, ``samples.csv`` and ``study.json`` in ``out_dir``."""
        from .export import export_store

        return export_store(self.store, self.strategy.problem.spec, out_dir)


def simulate(factory: Callable[[], Strategy], plant: Plant, *, through_store: bool = False,
             folder=None) -> tuple[Recommendation | None, tuple[Record, ...]]:
    """Drive ``plant`` with the strategy ``factory()`` builds until it is done: ``theta*`` and the history.

    By default an in-memory study, whose strategy keeps what it derives in memory. ``through_store``: a
    study file ``study.db`` in ``folder`` (an existing folder without one; default: a temporary folder,
    removed after) driven as ``mixtune study ask`` and ``tell`` drive one, a process per command: every ask and every tell opens the store again and
    builds the strategy again, which takes what earlier tells derived (the kept answers, fits and
    model curves) from the store; ``theta*`` is the one a last ``best`` computes again from the store,
    and a kept ``best`` answer that differs from it is a bug (``RuntimeError``). The same seed gives the
    same ``theta*`` both ways (``reproduce mismatch --through-store`` shows it).

    A simulated plant's record that the strategy cannot use is a bug, not a lab's bad day: where a
    study would keep it as rejected and go on, this raises ``RuntimeError`` with the reason.
    """
    if not through_store:
        with Study.simulated(factory()) as study:
            rec = study.optimize(plant, progress=False)
            _no_rejection(study)
            return rec, study.history()
    if folder is None:
        with tempfile.TemporaryDirectory(prefix="mixtune-") as tmp:
            return simulate(factory, plant, through_store=True, folder=tmp)
    from ..plants import BudgetedPlant

    first = factory()
    path = Path(folder) / "study.db"
    Store.create(path, {"n_tot": first.problem.n_total, "stale_after_s": None}).close()
    oracle = BudgetedPlant(plant, first.problem.n_total)

    def opened() -> Study:
        return Study(Store(path), config=None, seed=0, factory=factory)

    while True:
        with opened() as study:
            try:
                exp = study.ask()
            except BudgetExhaustedError:
                break
        u, y = answer(exp, oracle, first.problem.policy)
        with opened() as study:
            study.tell(exp.id, u, y)
    with opened() as study:
        kept = study.best_dict()
    with opened() as study:
        rec = study.best()
        history = study.history()
        _no_rejection(study)
    theta = None if rec is None else np.asarray(rec.theta_star).tolist()
    if kept["theta_star"] != theta:
        raise RuntimeError(f"the kept theta* {kept['theta_star']} is not the one computed again from the store, {theta}")
    return rec, history


def _no_rejection(study: Study) -> None:
    rejected = study.store.rejections()
    if rejected:
        i, why = next(iter(rejected.items()))
        raise RuntimeError(f"the strategy rejected simulated record {i} ({len(rejected)} in all): {why}")


def answer(exp: Experiment, plant: Plant, policy) -> tuple[np.ndarray, np.ndarray]:
    """Run experiment ``exp`` on ``plant``: the applied input and the measured output."""
    if exp.kind == "identify":
        return exp.u, plant.identify(exp.u)
    if exp.kind == "relay":
        from ..policies import Relay

        policy = Relay()
    traj = plant.run(policy, exp.theta, exp.n_samples, exp.reference)
    return traj.u, traj.y


class _Bar:
    """A rich progress bar over the budget (silent when disabled)."""

    def __init__(self, total: int, done: int, enabled: bool):
        self.enabled = enabled
        if enabled:
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

            self._p = Progress(TextColumn("[bold]plant samples"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
            self._t = self._p.add_task("samples", total=total, completed=done)

    def __enter__(self):
        if self.enabled:
            self._p.start()
        return self

    def __exit__(self, *exc):
        if self.enabled:
            self._p.stop()

    def advance(self, n: int):
        if self.enabled:
            self._p.advance(self._t, n)
