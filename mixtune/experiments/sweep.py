"""Repeated independent runs, locally or on a Dask cluster, with a rich progress bar."""

from __future__ import annotations

import contextlib
import ctypes
import logging
import signal
import sys
import threading
from typing import Callable, Sequence

from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from ..errors import MixtuneError

__all__ = ["run_sweep", "limited_threads", "tune_malloc", "WORKER_CONFIG", "SEEDED_AS", "run_streams"]

#: Dask settings for workers that run many one-second numerical tasks, used for the
#: ``LocalCluster`` that ``run_sweep`` starts; start your own cluster inside
#: ``dask.config.set(WORKER_CONFIG)`` to get the same speed. Measured on the 40-run
#: prototype sweep (2 workers, 2 cores), seconds per run in a worker against 1.02 in
#: process: 1.41 with Dask's defaults, 1.10 with glibc's thresholds restored
#: (:func:`tune_malloc`) and the statistical profiler and the GIL monitor off, 1.05
#: with the event-loop tick and the memory monitor at 1 s (instead of 20 ms and 100 ms).
WORKER_CONFIG = {
    "distributed.worker.profile.enabled": False,
    "distributed.admin.system-monitor.gil.enabled": False,
    "distributed.admin.system-monitor.interval": "5s",
    "distributed.admin.tick.interval": "1s",
    "distributed.worker.memory.monitor-interval": "1s",
    "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None,
}

log = logging.getLogger(__name__)

#: variants that run on another strategy's random streams (common random numbers: a paired comparison)
SEEDED_AS = {"auto-weighed": "auto", "auto-guarded": "auto", "auto-noreference": "auto", "auto-declared": "auto", "auto-nogain": "auto", "auto-white": "auto", "auto-noisecorrected": "auto", "auto-pooled": "auto", "auto-kg": "auto", "auto-weighed-kg": "auto", "auto-grown": "auto",
             "auto-floored": "auto"}


def run_streams(streams, name: str):
    """``(plant, strategy)`` seed sequences of strategy ``name``'s run from ``streams`` (a mapping
    from strategy names to one :class:`numpy.random.SeedSequence` each); a variant of
    :data:`SEEDED_AS` gets its peer's, from a fresh copy (spawning from the shared one would
    advance it)."""
    import numpy as np

    child = streams[SEEDED_AS.get(name, name)]
    return tuple(np.random.SeedSequence(child.entropy, spawn_key=child.spawn_key).spawn(2))


_MALLOC_TUNED = False


def tune_malloc() -> bool:
    """Keep glibc from mapping and unmapping every large temporary array (Linux; once per process).

    Dask's nanny starts its workers with ``MALLOC_TRIM_THRESHOLD_=65536``, which also pins
    glibc's mmap threshold at 128 KiB: each numpy or torch temporary above that is then a
    fresh mapping with page faults on first touch, and a run slower in a worker than in
    process (``benchmarks/sweep_workers.py`` measures it). Returns whether the thresholds were set.
    """
    global _MALLOC_TUNED
    if _MALLOC_TUNED or not sys.platform.startswith("linux"):
        return _MALLOC_TUNED
    try:
        libc = ctypes.CDLL("libc.so.6")
        ok = libc.mallopt(-3, 64 * 2**20) == 1 and libc.mallopt(-1, 256 * 2**20) == 1  # M_MMAP_, M_TRIM_THRESHOLD
    except (OSError, AttributeError):
        ok = False
    _MALLOC_TUNED = ok
    return ok


def limited_threads(fn: Callable, *args):
    """Call ``fn(*args)`` with one BLAS and one torch thread (tiny matrices, many workers), and
    glibc's thresholds raised (:func:`tune_malloc`). The caller's thread counts are restored after:
    a sweep run in the calling process leaves its later work as it found it (torch's reductions
    depend on the thread count in the last digits)."""
    import torch
    from threadpoolctl import threadpool_limits

    tune_malloc()
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        with threadpool_limits(1):
            return fn(*args)
    finally:
        torch.set_num_threads(previous)


def _progress(description: str):
    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        transient=False,
    )


@contextlib.contextmanager
def _remembered_ctrl_c():
    """Ctrl-C raises :class:`KeyboardInterrupt` as usual and is also remembered: one that a finalizer
    or an import lock's callback swallowed stops the sweep after the task at hand, and Python's
    "Exception ignored" report of it (a traceback on the user's screen) is not printed. Other
    exceptions a finalizer swallows are reported as before."""
    if threading.current_thread() is not threading.main_thread():
        yield lambda: False
        return
    seen = []

    def handler(signum, frame):
        seen.append(signum)
        raise KeyboardInterrupt

    previous_hook = sys.unraisablehook

    def unraisable(report):
        if not issubclass(report.exc_type, KeyboardInterrupt):
            previous_hook(report)

    previous = signal.signal(signal.SIGINT, handler)
    sys.unraisablehook = unraisable
    try:
        yield lambda: bool(seen)
    finally:
        sys.unraisablehook = previous_hook
        signal.signal(signal.SIGINT, previous)


def run_sweep(fn: Callable, tasks: Sequence, *, workers: int = 1, scheduler: str | None = None, description: str = "runs"):
    """Evaluate ``fn(task)`` for every task; results in task order.

    ``workers <= 1`` and no ``scheduler``: in this process. ``workers > 1``: a
    ``dask.distributed.LocalCluster`` of that many single-threaded processes.
    ``scheduler``: the address of an existing Dask scheduler (``tcp://host:port``).
    """
    results = [None] * len(tasks)
    if scheduler is None and workers <= 1:
        with _progress(description) as prog, _remembered_ctrl_c() as interrupted:
            tid = prog.add_task(description, total=len(tasks))
            for i, task in enumerate(tasks):
                results[i] = limited_threads(fn, task)
                prog.advance(tid)
                if interrupted():
                    raise KeyboardInterrupt
        return results
    from dask.distributed import Client, LocalCluster, as_completed

    if scheduler is not None:
        try:
            client = Client(scheduler, timeout="10s")
        except (OSError, TimeoutError) as exc:
            raise MixtuneError(f"cannot reach the Dask scheduler at {scheduler!r} ({exc}); check the address") from None
        cluster = None
    else:
        import dask

        with dask.config.set(WORKER_CONFIG):
            cluster = LocalCluster(n_workers=int(workers), threads_per_worker=1, processes=True, dashboard_address=":0")
        client = Client(cluster)
    try:
        futures = {client.submit(limited_threads, fn, task, pure=False): i for i, task in enumerate(tasks)}
        with _progress(description) as prog:
            tid = prog.add_task(description, total=len(tasks))
            for fut in as_completed(futures):
                results[futures[fut]] = fut.result()
                prog.advance(tid)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return results
