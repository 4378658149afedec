"""Files that are written once and never overwritten: a temporary name, then a hard link into place."""

from __future__ import annotations

import contextlib
import io
import json
import os
import signal
import tempfile
import threading
from pathlib import Path

from .errors import MixtuneError

__all__ = ["umask", "write_atomic", "replace_atomic", "save_figure", "OutputDir", "claimed"]


def umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _temporary(path: Path, data: bytes | str) -> str:
    """``data`` written and synced under a temporary name beside ``path``; returns that name."""
    raw = data.encode() if isinstance(data, str) else data
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.chmod(tmp, 0o666 & ~umask())
        with os.fdopen(fd, "wb") as fh:
            fh.write(raw)
            fh.flush()
            os.fsync(fh.fileno())
    except BaseException:
        os.unlink(tmp)
        raise
    return tmp


def write_atomic(path: Path, data: bytes | str) -> None:
    """Write ``path`` under a temporary name and link it into place; an existing file is refused."""
    path = Path(path)
    tmp = _temporary(path, data)
    try:
        os.link(tmp, path)  # fails if the file exists: never overwrite
    except FileExistsError:
        raise MixtuneError(f"{path} already exists; choose another --out (files are never overwritten)") from None
    finally:
        os.unlink(tmp)


def replace_atomic(path: Path, data: bytes | str) -> None:
    """Write ``path`` under a temporary name in its folder, then rename it into place (a reader never sees half a file)."""
    path = Path(path)
    tmp = _temporary(path, data)
    try:
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


@contextlib.contextmanager
def ctrl_c_deferred():
    """Hold a Ctrl-C until the block ends, then raise it as :class:`KeyboardInterrupt`.

    matplotlib's Agg renderer turns an exception raised inside its C++ drawing code into
    ``ValueError('Invalid bounding box')``; a Ctrl-C there would read as a bug. Only the
    main thread can take signals, elsewhere the block runs as it is.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: caught.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if caught:
        raise KeyboardInterrupt


def save_figure(fig, path: Path, **kwargs) -> Path:
    """``fig.savefig`` through :func:`replace_atomic` (PNG); a Ctrl-C waits for the drawing."""
    buf = io.BytesIO()
    with ctrl_c_deferred():
        fig.savefig(buf, format="png", **kwargs)
    replace_atomic(Path(path), buf.getvalue())
    return Path(path)


_MARKER = ".mixtune-output.json"
_LOCK = ".mixtune-output.lock"


class OutputDir:
    """An output folder claimed by one run at a time; complete, or visibly incomplete.

    ``with OutputDir(path, default="out/prototype") as out:`` claims ``path`` (or,
    when ``path`` is None, the first of ``default``, ``default-2``, ... that it can
    create, atomically). A folder is accepted when it is new or empty, or when it
    holds the output of a run that was interrupted (its marker says so and no
    process holds its lock); it is refused when it holds complete results, files
    that are not mixtune's, or a run in progress. The marker
    ``.mixtune-output.json`` says ``running`` until the run ends and ``complete``
    after; results and figures are written under temporary names and renamed.
    """

    def __init__(self, path=None, default: str = "out/run"):
        self.requested = None if path is None else Path(path)
        self.default = default
        self.path: Path | None = None
        self.replaced_incomplete = False
        self._lock = None
        self._files: list[str] = []

    # --------------------------------------------------------------- claiming
    def _try_claim(self, p: Path, *, explicit: bool) -> bool:
        from filelock import FileLock, Timeout

        if p.exists() and not p.is_dir():
            raise MixtuneError(f"--out {p} is a file, not a folder; choose a folder")
        try:
            p.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise MixtuneError(f"cannot create --out {p}: {exc.strerror}; choose a folder you can write") from None
        lock = FileLock(str(p / _LOCK))
        try:
            lock.acquire(timeout=0)
        except Timeout:
            if explicit:
                raise MixtuneError(f"--out {p} is being written by another mixtune run; wait for it or choose "
                                   "another folder") from None
            return False
        except OSError as exc:
            raise MixtuneError(f"cannot write to --out {p}: {exc.strerror}; choose a folder you can write") from None
        try:
            state = self._state(p)
        except BaseException:
            lock.release()
            raise
        if state == "new":
            pass
        elif state == "incomplete":
            self.replaced_incomplete = True
            for name in os.listdir(p):  # temporaries of the interrupted run
                if name.startswith(".") and name.endswith(".tmp"):
                    with contextlib.suppress(FileNotFoundError):
                        os.unlink(p / name)
        else:
            lock.release()
            if not explicit:
                return False
            raise MixtuneError(state)
        self._lock, self.path = lock, p
        return True

    @staticmethod
    def _state(p: Path) -> str:
        names = [n for n in os.listdir(p) if n != _LOCK]
        if not names:
            return "new"
        if _MARKER in names:
            try:
                marker = json.loads((p / _MARKER).read_text())
            except (OSError, ValueError):
                marker = {}
            if marker.get("state") == "complete":
                return (f"--out {p} already holds the complete results of an earlier run; choose another folder "
                        "(results are never overwritten)")
            return "incomplete"
        return (f"--out {p} already holds files that mixtune did not write ({', '.join(sorted(names)[:3])}"
                f"{', ...' if len(names) > 3 else ''}); choose an empty or new folder")

    def __enter__(self) -> "OutputDir":
        if self.requested is not None:
            self._try_claim(self.requested, explicit=True)
        else:
            base = Path(self.default)
            for i in range(1, 10_000):
                cand = base if i == 1 else base.with_name(f"{base.name}-{i}")
                if not cand.exists() or self._claimable_default(cand):
                    if self._try_claim(cand, explicit=False):
                        break
            else:  # pragma: no cover - ten thousand folders
                raise MixtuneError(f"no free output folder {base}-N; pass --out")
        self._write_marker("running")
        return self

    @staticmethod
    def _claimable_default(p: Path) -> bool:
        # a default folder is reused only if it is empty (e.g. made by a run that failed to start)
        return p.is_dir() and not [n for n in os.listdir(p) if n != _LOCK]

    def _write_marker(self, state: str):
        doc = {"state": state, "pid": os.getpid(), "files": self._files}
        try:
            replace_atomic(self.path / _MARKER, json.dumps(doc))
        except OSError as exc:
            self._release()
            raise MixtuneError(f"cannot write to --out {self.path}: {exc.strerror}; choose a folder you can write") from None

    # --------------------------------------------------------------- writing
    def write(self, name: str, data: bytes | str) -> Path:
        """Write ``name`` in the folder (temporary name, then rename)."""
        replace_atomic(self.path / name, data)
        self._note(name)
        return self.path / name

    def figure(self, fig, name: str, **kwargs) -> Path:
        save_figure(fig, self.path / name, **kwargs)
        self._note(name)
        return self.path / name

    def _note(self, name):
        if name not in self._files:
            self._files.append(name)
            self._write_marker("running")

    def _release(self):
        if self._lock is not None:
            self._lock.release()
            self._lock = None

    def __exit__(self, exc_type, exc, tb):
        try:
            if exc_type is None:
                self._write_marker("complete")
            elif exc is not None and self.path is not None:
                exc.add_note(self.describe_incomplete())
        finally:
            self._release()
        return False

    def describe_incomplete(self) -> str:
        """What an interrupted run left (for the message after Ctrl-C)."""
        left = ", ".join(self._files) or "no result file yet"
        return (f"{self.path} is incomplete ({left}); rerun the same command with --out {self.path} to replace it")


@contextlib.contextmanager
def claimed(out, default: str):
    """``out`` if it is an entered :class:`OutputDir`, else a new claim of the folder ``out`` (or of ``default``)."""
    if isinstance(out, OutputDir):
        yield out
    else:
        with OutputDir(out, default) as od:
            yield od
