"""The in-process sweep's Ctrl-C: remembered, and not shown as a traceback when a finalizer swallows it."""

import sys

from mixtune.experiments.sweep import _remembered_ctrl_c


class _RaisesOnDelete:
    def __init__(self, exc):
        self.exc = exc

    def __del__(self):
        raise self.exc


def test_a_swallowed_ctrl_c_is_not_reported_and_other_swallowed_errors_still_are(monkeypatch):
    reported = []
    monkeypatch.setattr(sys, "unraisablehook", lambda report: reported.append(report.exc_type))
    before = sys.unraisablehook
    with _remembered_ctrl_c() as interrupted:
        obj = _RaisesOnDelete(KeyboardInterrupt())
        del obj  # Python swallows it (as in an import lock's callback) and hands it to the hook
        assert reported == []  # no "Exception ignored ... Traceback" on the user's screen
        obj = _RaisesOnDelete(ValueError("a real bug in a finalizer"))
        del obj
        assert reported == [ValueError]  # reported as before
        assert not interrupted()  # no SIGINT came: nothing to remember
    assert sys.unraisablehook is before  # restored after the sweep
    obj = _RaisesOnDelete(KeyboardInterrupt())
    del obj
    assert reported == [ValueError, KeyboardInterrupt]


def test_a_sweep_s_one_thread_limit_is_lifted_after_each_task():
    """A sweep in the calling process runs each task on one BLAS and one torch thread and restores
    the caller's counts after: a study run in the same process later computes as a new process
    does (torch's reductions differ in the last digits with the thread count)."""
    import torch
    from threadpoolctl import threadpool_info

    from mixtune.experiments.sweep import limited_threads

    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        inside = limited_threads(lambda: (torch.get_num_threads(), {p["num_threads"] for p in threadpool_info()}))
        assert inside == (1, {1})
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)
