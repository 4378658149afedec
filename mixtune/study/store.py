"""The study store: one embedded SQLite file that holds a study's config and every experiment.

SQLite through the standard library, WAL journal, one ``BEGIN IMMEDIATE``
transaction per change, a busy timeout, and the schema version in the file
(``PRAGMA user_version``) beside the application id that marks a mixtune store.
A process killed at any moment leaves every experiment either fully recorded or
still pending; two writers are serialised by SQLite (the second waits up to
``timeout`` seconds, then is refused with :class:`~mixtune.errors.StoreError`).
The budget is the ledger itself: ``used`` is the sum of told experiments,
``reserved`` the sum of pending ones.
"""

from __future__ import annotations

import contextlib
import json
import os
import sqlite3
import tempfile
import time
import urllib.parse
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .._files import umask
from ..errors import BudgetExhaustedError, StoreError

__all__ = ["Store", "StoredExperiment", "SCHEMA_VERSION", "APPLICATION_ID"]

#: Version of the layout below; a store with a larger one was written by a newer mixtune.
#: 2 added the ``rejections`` and ``answers`` tables; a version-1 store gets them the first time
#: one is written. 3 admits the ``relay`` kind; a version-1 or -2 store's experiments table is
#: rebuilt to admit it, in the transaction that asks its first relay experiment.
SCHEMA_VERSION = 3
#: The version the ``rejections`` and ``answers`` tables need (set by their first write).
_TABLES_VERSION = 2
#: ``PRAGMA application_id`` of every mixtune store ("MXTN").
APPLICATION_ID = 0x4D58544E

_SCHEMA = """
CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE experiments (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    step INTEGER NOT NULL UNIQUE,
    kind TEXT NOT NULL CHECK (kind IN ('identify', 'query', 'relay')),
    state TEXT NOT NULL CHECK (state IN ('pending', 'told', 'cancelled')),
    n_samples INTEGER NOT NULL CHECK (n_samples > 0),
    theta TEXT,
    u_asked TEXT,
    reference TEXT,
    u TEXT,
    y TEXT,
    asked_at REAL NOT NULL,
    told_at REAL,
    cancelled_at REAL,
    CHECK ((state = 'told') = (u IS NOT NULL AND y IS NOT NULL AND told_at IS NOT NULL))
);
CREATE TABLE IF NOT EXISTS rejections (
    id INTEGER PRIMARY KEY REFERENCES experiments (id),
    reason TEXT NOT NULL,
    rejected_at REAL NOT NULL
);
CREATE TABLE IF NOT EXISTS answers (
    key TEXT PRIMARY KEY,
    value TEXT NOT NULL,
    made_at REAL NOT NULL
);
"""
_EXPERIMENTS = _SCHEMA[_SCHEMA.index("CREATE TABLE experiments"):_SCHEMA.index("CREATE TABLE IF NOT EXISTS rejections")]
_REJECTIONS = _SCHEMA[_SCHEMA.index("CREATE TABLE IF NOT EXISTS rejections"):_SCHEMA.index("CREATE TABLE IF NOT EXISTS answers")]
_ANSWERS = _SCHEMA[_SCHEMA.index("CREATE TABLE IF NOT EXISTS answers"):]
_HEADER = b"SQLite format 3\x00"


def _version_at_least(c, version: int) -> None:
    if c.execute("PRAGMA user_version").fetchone()[0] < version:
        c.execute(f"PRAGMA user_version = {int(version)}")


def _admit_relays(c) -> None:
    """Rebuild an older store's experiments table so that its kind admits ``relay`` (in the caller's
    transaction: the store is rebuilt whole or not at all); the rows keep their ids and order."""
    sql = c.execute("SELECT sql FROM sqlite_master WHERE type = 'table' AND name = 'experiments'").fetchone()[0]
    if "'relay'" not in sql:
        c.execute(_EXPERIMENTS.replace("CREATE TABLE experiments", "CREATE TABLE experiments_new", 1))
        c.execute("INSERT INTO experiments_new SELECT * FROM experiments")
        c.execute("DROP TABLE experiments")
        c.execute("ALTER TABLE experiments_new RENAME TO experiments")
    _version_at_least(c, SCHEMA_VERSION)


def _arr(text):
    return None if text is None else np.asarray(json.loads(text), dtype=float)


def _txt(arr):
    return None if arr is None else json.dumps(np.asarray(arr, dtype=float).tolist())


@dataclass(frozen=True)
class StoredExperiment:
    """One row of the store."""

    id: int
    step: int
    kind: str
    state: str
    n_samples: int
    theta: np.ndarray | None
    u_asked: np.ndarray | None
    reference: np.ndarray | None
    u: np.ndarray | None
    y: np.ndarray | None
    asked_at: float
    told_at: float | None
    cancelled_at: float | None
    #: why a told record is left out of the fit (:meth:`Store.reject`), or ``None``
    rejected: str | None = None

    @classmethod
    def from_row(cls, row, rejected: str | None = None) -> "StoredExperiment":
        (id_, step, kind, state, n, theta, u_asked, ref, u, y, asked, told, cancelled) = row
        try:
            arrays = [_arr(x) for x in (theta, u_asked, ref, u, y)]
        except (ValueError, TypeError):  # a hand-edited cell: not JSON numbers
            raise StoreError(f"experiment {id_} in the store holds a cell that is not a list of numbers; the store "
                             "was edited by hand: restore it from a backup") from None
        return cls(id_, step, kind, state, n, *arrays, asked, told, cancelled, rejected)


_COLUMNS = "id, step, kind, state, n_samples, theta, u_asked, reference, u, y, asked_at, told_at, cancelled_at"


class Store:
    """An open study store (a file, or ``':memory:'`` for simulated studies).

    Use :meth:`create` for a new store and ``Store(path)`` to open one.
    """

    def __init__(self, path, *, timeout: float = 30.0, read_only: bool = False,
                 _conn: sqlite3.Connection | None = None):
        self.path = str(path)
        self.timeout = float(timeout)
        #: opened ``mode=ro``: nothing through this object can change the file (a page that shows it)
        self.read_only = bool(read_only)
        if _conn is not None:
            self._conn = _conn
            return
        p = Path(path)
        if p.is_dir():
            raise StoreError(f"{p} is a folder, not a study store; give the path of a .db file")
        if not p.exists():
            raise StoreError(f"there is no study store at {p}; create one with `mixtune study create {p} --config study.toml`")
        with open(p, "rb") as fh:
            head = fh.read(len(_HEADER))
        if head != _HEADER:
            raise StoreError(f"{p} is not a mixtune study store (not an SQLite file); check the path")
        self._conn = self._connect(p)
        self._validate()

    def _connect(self, p) -> sqlite3.Connection:
        try:
            if self.read_only:  # one connection shared by a server's threads, behind its lock
                uri = "file:" + urllib.parse.quote(str(Path(p).resolve())) + "?mode=ro"
                conn = sqlite3.connect(uri, uri=True, timeout=self.timeout, isolation_level=None,
                                       check_same_thread=False)
                conn.execute(f"PRAGMA busy_timeout = {int(self.timeout * 1000)}")
                return conn
            conn = sqlite3.connect(str(p), timeout=self.timeout, isolation_level=None)
            conn.execute(f"PRAGMA busy_timeout = {int(self.timeout * 1000)}")
            conn.execute("PRAGMA journal_mode = WAL")
            conn.execute("PRAGMA synchronous = FULL")
        except sqlite3.DatabaseError as exc:
            raise self._db_error(exc) from None
        return conn

    def _db_error(self, exc) -> StoreError:
        msg = str(exc)
        if "locked" in msg or "busy" in msg:
            return StoreError(f"the store {self.path} is busy: another process has been writing it for more than "
                              f"{self.timeout:g} s; try again when it has finished")
        if "readonly" in msg or "read-only" in msg or "unable to open" in msg:
            return StoreError(f"cannot write the store {self.path} ({msg}): the file or its folder is read-only; "
                              "copy the store to a writable folder, or ask for write permission")
        if "closed database" in msg:
            return StoreError(f"the store {self.path} was closed; open the study again")
        if "disk" in msg and ("full" in msg or "I/O" in msg):
            return StoreError(f"cannot write the store {self.path} ({msg}); free some disk space and try again")
        return StoreError(f"the store {self.path} is corrupt or truncated ({msg}); restore it from a backup, "
                          "or start a new study from the data of `mixtune study export`")

    def _validate(self):
        try:
            app = self._conn.execute("PRAGMA application_id").fetchone()[0]
            version = self._conn.execute("PRAGMA user_version").fetchone()[0]
            if app != APPLICATION_ID:
                raise StoreError(f"{self.path} is an SQLite file but not a mixtune study store; check the path")
            if version > SCHEMA_VERSION:
                raise StoreError(f"{self.path} was written by a newer mixtune (store schema {version}; this version reads "
                                 f"up to {SCHEMA_VERSION}); upgrade mixtune to open it")
            check = self._conn.execute("PRAGMA quick_check").fetchone()[0]
            if check != "ok":
                raise StoreError(f"the store {self.path} is corrupt ({check}); restore it from a backup")
            if "format" not in self.meta():
                raise StoreError(f"{self.path} has no study metadata; it is not a complete mixtune store")
        except sqlite3.DatabaseError as exc:
            raise self._db_error(exc) from None

    # ------------------------------------------------------------------ creation
    @classmethod
    def create(cls, path, meta: dict, *, timeout: float = 30.0) -> "Store":
        """Create a new store at ``path`` atomically; an existing file is never touched."""
        p = Path(path)
        if p.exists():
            raise StoreError(f"{p} already exists; choose another store path (a study store is never overwritten)")
        if not p.parent.is_dir():
            raise StoreError(f"the folder {p.parent} does not exist; create it first")
        fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent)
        os.close(fd)
        os.chmod(tmp, 0o666 & ~umask())  # mkstemp's 0600 would keep a lab's group out
        try:
            conn = sqlite3.connect(tmp, isolation_level=None)
            try:
                cls._init_schema(conn, meta)
            except (sqlite3.Error, OSError) as exc:
                raise StoreError(f"cannot write the new store {p} ({exc}): the disk is full, a file-size limit "
                                 "(ulimit -f) is reached, or the folder is not writable; free space or choose "
                                 "another folder") from None
            finally:
                conn.close()
            try:
                os.link(tmp, p)  # atomic, and fails if another process created the store first
            except FileExistsError:
                raise StoreError(f"{p} already exists; choose another store path") from None
            except OSError as exc:
                raise StoreError(f"cannot create {p}: {exc.strerror}; check the folder's permissions") from None
        finally:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
        return cls(p, timeout=timeout)

    @classmethod
    def memory(cls, meta: dict) -> "Store":
        """An in-memory store (simulated studies): same code, nothing on disk."""
        conn = sqlite3.connect(":memory:", isolation_level=None)
        cls._init_schema(conn, meta)
        return cls(":memory:", _conn=conn)

    @staticmethod
    def _init_schema(conn, meta):
        conn.execute("BEGIN")
        for stmt in _SCHEMA.split(";"):
            if stmt.strip():
                conn.execute(stmt)
        rows = {"format": "mixtune-study", "created_at": repr(time.time())} | {k: json.dumps(v) for k, v in meta.items()}
        conn.executemany("INSERT INTO meta (key, value) VALUES (?, ?)", rows.items())
        conn.execute(f"PRAGMA application_id = {APPLICATION_ID}")
        conn.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")
        conn.execute("COMMIT")

    def close(self):
        self._conn.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # ------------------------------------------------------------------ reading
    def _query(self, sql, args=()):
        try:
            return self._conn.execute(sql, args).fetchall()
        except sqlite3.DatabaseError as exc:
            raise self._db_error(exc) from None

    def meta(self) -> dict:
        out = {}
        for k, v in self._query("SELECT key, value FROM meta"):
            try:
                out[k] = v if k in ("format", "created_at") else json.loads(v)
            except (ValueError, TypeError):
                raise StoreError(f"the study metadata {k!r} in {self.path} is not readable (not JSON); the store was "
                                 "edited by hand: restore it from a backup") from None
        return out

    def _has_table(self, name: str) -> bool:
        return bool(self._query("SELECT name FROM sqlite_master WHERE type = 'table' AND name = ?", (name,)))

    def answer(self, key: str):
        """The answer kept under ``key`` (:meth:`keep_answer`), or ``None``."""
        if not self._has_table("answers"):
            return None
        rows = self._query("SELECT value FROM answers WHERE key = ?", (key,))
        if not rows:
            return None
        try:
            return json.loads(rows[0][0])
        except ValueError:
            return None  # a damaged answer is computed again

    def keep_answer(self, key: str, value) -> bool:
        """Keep ``value`` (JSON) under ``key``: what the strategy derived from the records, so that the
        next process need not derive it again. Returns whether it was kept (not on a read-only store).

        A key starts with the 64-character digest of the records it was derived from; the answers of
        other records (a history that has grown since) are dropped, except a strategy's memo
        (``memo:...``), which holds what it derived from each identification."""
        text = json.dumps(value)
        try:
            self._conn.execute("PRAGMA busy_timeout = 200")  # a busy store: not worth waiting for
            with self._transaction() as c:
                c.execute(_ANSWERS)
                if not key.startswith("memo:"):
                    c.execute("DELETE FROM answers WHERE substr(key, 1, 64) != ? AND key NOT LIKE 'memo:%'",
                              (key[:64],))
                c.execute("INSERT OR REPLACE INTO answers (key, value, made_at) VALUES (?, ?, ?)",
                          (key, text, time.time()))
                _version_at_least(c, _TABLES_VERSION)
        except (StoreError, sqlite3.DatabaseError):
            return False
        finally:
            with contextlib.suppress(sqlite3.DatabaseError):
                self._conn.execute(f"PRAGMA busy_timeout = {int(self.timeout * 1000)}")
        return True

    def keep_blob(self, key: str, data: bytes, replaces=()) -> bool:
        """Keep binary ``data`` under ``key`` (``memo:...``: a strategy's arrays, kept like its memo), in
        place of the blobs under the keys ``replaces``; returns whether it was kept (not on a
        read-only store or a busy one)."""
        if not key.startswith("memo:"):
            raise StoreError(f"a kept blob's key must start with 'memo:', got {key[:40]!r}")
        try:
            self._conn.execute("PRAGMA busy_timeout = 200")
            with self._transaction() as c:
                c.execute(_ANSWERS)
                c.executemany("DELETE FROM answers WHERE key = ?", [(k,) for k in replaces if k != key])
                c.execute("INSERT OR REPLACE INTO answers (key, value, made_at) VALUES (?, ?, ?)",
                          (key, sqlite3.Binary(data), time.time()))
                _version_at_least(c, _TABLES_VERSION)
        except (StoreError, sqlite3.DatabaseError):
            return False
        finally:
            with contextlib.suppress(sqlite3.DatabaseError):
                self._conn.execute(f"PRAGMA busy_timeout = {int(self.timeout * 1000)}")
        return True

    def blob_keys(self, prefix: str) -> list[str]:
        """The keys of the blobs kept under ``prefix`` (:meth:`keep_blob`)."""
        if not self._has_table("answers"):
            return []
        rows = self._query("SELECT key FROM answers WHERE substr(key, 1, ?) = ? AND typeof(value) = 'blob'",
                           (len(prefix), prefix))
        return [r[0] for r in rows]

    def blob(self, key: str) -> bytes | None:
        """The blob kept under ``key``, or ``None``."""
        if not self._has_table("answers"):
            return None
        rows = self._query("SELECT value FROM answers WHERE key = ? AND typeof(value) = 'blob'", (key,))
        return bytes(rows[0][0]) if rows else None

    def data_version(self) -> int:
        """A number that changes whenever another connection commits a change to the store."""
        try:
            return int(self._conn.execute("PRAGMA data_version").fetchone()[0])
        except sqlite3.DatabaseError as exc:
            raise self._db_error(exc) from None

    def rejections(self) -> dict[int, str]:
        """``{id: reason}`` of the told records left out of the fit."""
        if not self._has_table("rejections"):
            return {}  # a version-1 store that never rejected a record
        return {int(i): r for i, r in self._query("SELECT id, reason FROM rejections")}

    def used_ids(self) -> list[int]:
        """Ids of the told records that are not rejected, in order (without reading their samples)."""
        rejected = self.rejections()
        return [int(i) for (i,) in self._query("SELECT id FROM experiments WHERE state = 'told' ORDER BY id")
                if int(i) not in rejected]

    def experiments(self, state: str | None = None) -> list[StoredExperiment]:
        sql = f"SELECT {_COLUMNS} FROM experiments" + (" WHERE state = ?" if state else "") + " ORDER BY id"
        rejected = self.rejections()
        return [StoredExperiment.from_row(r, rejected.get(r[0])) for r in self._query(sql, (state,) if state else ())]

    def get(self, id_: int) -> StoredExperiment | None:
        if not -2**63 <= int(id_) < 2**63:  # beyond SQLite's integers: no such experiment
            return None
        rows = self._query(f"SELECT {_COLUMNS} FROM experiments WHERE id = ?", (int(id_),))
        return StoredExperiment.from_row(rows[0], self.rejections().get(int(id_))) if rows else None

    def n_asked(self) -> int:
        return int(self._query("SELECT COUNT(*) FROM experiments")[0][0])

    def budget(self) -> dict:
        n_tot = int(self.meta()["n_tot"])
        used, reserved = self._query(
            "SELECT COALESCE(SUM(CASE WHEN state = 'told' THEN n_samples END), 0), "
            "COALESCE(SUM(CASE WHEN state = 'pending' THEN n_samples END), 0) FROM experiments")[0]
        return {"n_tot": n_tot, "used": int(used), "reserved": int(reserved), "left": n_tot - int(used) - int(reserved)}

    # ------------------------------------------------------------------ writing
    @contextlib.contextmanager
    def _transaction(self):
        try:
            self._conn.execute("BEGIN IMMEDIATE")
        except sqlite3.DatabaseError as exc:
            raise self._db_error(exc) from None
        try:
            yield self._conn
        except BaseException:
            self._conn.execute("ROLLBACK")
            raise
        else:
            try:
                self._conn.execute("COMMIT")
            except sqlite3.DatabaseError as exc:
                raise self._db_error(exc) from None

    def add_pending(self, kind: str, n_samples: int, *, step: int, theta=None, u_asked=None, reference=None) -> int:
        """Reserve the budget of a new experiment; returns its id.

        Refused if another experiment is pending or ``step`` is no longer the
        next step (another process asked first): the caller asks again.
        """
        with self._transaction() as c:
            pending = c.execute("SELECT id FROM experiments WHERE state = 'pending'").fetchone()
            if pending is not None or c.execute("SELECT COUNT(*) FROM experiments").fetchone()[0] != step:
                return -1
            b = self.budget()
            if n_samples > b["left"]:
                raise BudgetExhaustedError(
                    f"the budget cannot pay for the next experiment ({n_samples} samples): {b['used']} of {b['n_tot']} "
                    f"are used and {b['reserved']} reserved; the study is complete, see `mixtune study best`")
            if kind == "relay":
                _admit_relays(c)
            cur = c.execute(
                "INSERT INTO experiments (step, kind, state, n_samples, theta, u_asked, reference, asked_at) "
                "VALUES (?, ?, 'pending', ?, ?, ?, ?, ?)",
                (int(step), kind, int(n_samples), _txt(theta), _txt(u_asked), _txt(reference), time.time()))
            return int(cur.lastrowid)

    def _pending_row(self, c, id_: int, action: str):
        row = c.execute("SELECT state FROM experiments WHERE id = ?", (int(id_),)).fetchone()
        if row is None:
            raise StoreError(f"there is no experiment {id_} in {self.path}; see `mixtune study status` for the ids")
        if row[0] != "pending":
            raise StoreError(f"experiment {id_} is already {row[0]}; only a pending experiment can be {action}")

    def record(self, id_: int, u, y) -> None:
        """Record the plant's answer to pending experiment ``id_`` (one transaction)."""
        with self._transaction() as c:
            self._pending_row(c, id_, "told")
            c.execute("UPDATE experiments SET state = 'told', u = ?, y = ?, told_at = ? WHERE id = ?",
                      (_txt(u), _txt(y), time.time(), int(id_)))

    def reject(self, id_: int, reason: str) -> None:
        """Keep told record ``id_`` (and its charge to the budget) but leave it out of the fit, with ``reason``."""
        with self._transaction() as c:
            row = c.execute("SELECT state FROM experiments WHERE id = ?", (int(id_),)).fetchone()
            if row is None or row[0] != "told":
                raise StoreError(f"experiment {id_} is not a told record; only a told record can be rejected")
            c.execute(_REJECTIONS)
            c.execute("INSERT OR REPLACE INTO rejections (id, reason, rejected_at) VALUES (?, ?, ?)",
                      (int(id_), str(reason), time.time()))
            _version_at_least(c, _TABLES_VERSION)

    def cancel(self, id_: int) -> None:
        """Cancel pending experiment ``id_``: its reserved budget is released."""
        with self._transaction() as c:
            self._pending_row(c, id_, "cancelled")
            c.execute("UPDATE experiments SET state = 'cancelled', cancelled_at = ? WHERE id = ?", (time.time(), int(id_)))
