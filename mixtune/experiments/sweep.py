"""Repeated independent runs, locally or on a Dask cluster, with a rich progress bar."""

from __future__ import annotations

import logging
from typing import Callable, Sequence

from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from ..errors import MixtuneError

__all__ = ["run_sweep", "limited_threads"]

log = logging.getLogger(__name__)


def limited_threads(fn: Callable, *args):
    """Call ``fn(*args)`` with one BLAS and one torch thread (tiny matrices, many workers)."""
    import torch
    from threadpoolctl import threadpool_limits

    torch.set_num_threads(1)
    with threadpool_limits(1):
        return fn(*args)


def _progress(description: str):
    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        transient=False,
    )


def run_sweep(fn: Callable, tasks: Sequence, *, workers: int = 1, scheduler: str | None = None, description: str = "runs"):
    """Evaluate ``fn(task)`` for every task; results in task order.

    ``workers <= 1`` and no ``scheduler``: in this process. ``workers > 1``: a
    ``dask.distributed.LocalCluster`` of that many single-threaded processes.
    ``scheduler``: the address of an existing Dask scheduler (``tcp://host:port``).
    """
    results = [None] * len(tasks)
    if scheduler is None and workers <= 1:
        with _progress(description) as prog:
            tid = prog.add_task(description, total=len(tasks))
            for i, task in enumerate(tasks):
                results[i] = limited_threads(fn, task)
                prog.advance(tid)
        return results
    from dask.distributed import Client, LocalCluster, as_completed

    if scheduler is not None:
        try:
            client = Client(scheduler, timeout="10s")
        except (OSError, TimeoutError) as exc:
            raise MixtuneError(f"cannot reach the Dask scheduler at {scheduler!r} ({exc}); check the address") from None
        cluster = None
    else:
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
