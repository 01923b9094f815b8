"""The session log: every observation of an exploration, persisted before the model sees it.

A real tactile exploration takes an hour of robot time; this log makes it survive a crash, a
kill or a power cut. It is one SQLite database (standard library ``sqlite3``) in the run folder,
``session.sqlite``, with four tables:

``meta`` (key TEXT, value JSON)
    ``schema_version``, ``package_version`` (``gpatlas.__version__``), ``created`` (ISO 8601,
    UTC), ``params`` (``Explorer.params_dict()``), ``strategy``, ``seed`` (the explorer's int
    seed or null), ``rng_initial`` (the explorer Generator's ``bit_generator.state`` at start),
    ``start`` (the ``Explorer.start`` arguments besides the cloud) and any caller keys (e.g.
    ``run``: what ``gpatlas.eval.run`` needs to resume a simulated run).
``initial_cloud`` (one row: n, float64 little-endian bytes)
    The exact initial surface cloud (metres).
``observations`` (one row per executed touch, ``touch`` = 0, 1, ...)
    ``action`` and ``observation`` (JSON, exact float64 round trip), ``plan_status``,
    ``plan`` (JSON summary: status, converged, max_variance, time_s, planner retries and the
    whole atlas as ``Plan.to_dict()`` when there is one), ``rng_state`` (JSON: the explorer
    Generator's state right after the proposal), ``target_index`` (position in the variance
    target schedule after the proposal), ``failures`` (consecutive failures after this touch),
    ``variance_target``, ``max_variance``, ``time_plan_s``, the wall-clock times ``t_proposed``
    and ``t_observed`` (Unix seconds); and, written by a second commit once the model has been
    updated: ``n_points``, ``renormalised``, ``time_update_s``, ``t_updated`` and ``extra``
    (JSON: the record's flags, e.g. ``contradicts_model``).
``refused`` (one row per refused observation; created at the first refusal)
    ``id``, ``touch`` (the touch number it was offered as), ``action``, ``observation``
    (JSON), ``reason`` (the one-line error ``Explorer.observe`` raised) and ``t_refused``.
    A refused reading is kept for audit (no data is lost) and is never replayed.

Transactions. ``Explorer.observe`` validates an observation before it touches anything; a
refused one goes to ``refused`` only. An accepted one is committed to ``observations``, the
model is updated, and the update's outcome is committed; if the update fails, one
transaction moves the row to ``refused`` (:meth:`SessionLog.withdraw`) and the explorer
rebuilds its model from the accepted touches, so model and log always agree.

Locking. A writer (``SessionLog.create``, ``SessionLog.open(path, lock=True)``) holds an
exclusive lock on ``<log>.lock`` (the ``filelock`` library: an OS file lock, released by the
operating system when the process dies, so a killed run never leaves a stale lock) and writes
its process id to ``<log>.owner``; a second writer is refused with
``"<folder>: in use by process N"`` (:class:`SessionInUseError`).

Durability. Every write is one transaction. The database is in WAL mode with
``synchronous=FULL``: each commit appends the transaction to the write-ahead log and fsyncs it
before returning, so a committed touch survives a SIGKILL *and* an operating-system crash or
power loss. (``synchronous=NORMAL`` in WAL mode would survive a killed process too, since the
WAL is in the page cache, but could lose the last commits on power loss.) The price, one fsync
per touch (milliseconds), is nothing next to seconds of robot motion. A killed writer leaves
an uncommitted tail that SQLite discards when the database is next opened: the log is never
corrupt, and at most the touch in flight (proposed, not yet observed) is lost.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
import sqlite3
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from filelock import FileLock, Timeout

from gpatlas._files import json_dumps, write_text_atomic
from gpatlas._validate import as_points

__all__ = ["FILENAME", "SCHEMA_VERSION", "LogEntry", "SessionInUseError", "SessionLock",
           "SessionLog", "differences", "json_dumps", "lock_session", "refuse_resume",
           "remove_session"]

#: Name of the log in a run folder.
FILENAME = "session.sqlite"
#: Version of the table layout below; a log with another version is refused.
SCHEMA_VERSION = 1
#: Seconds a connection waits for a lock held by another connection (a reader, a tool).
BUSY_TIMEOUT_S = 30.0

_SCHEMA = (
    "CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL)",
    "CREATE TABLE initial_cloud (id INTEGER PRIMARY KEY CHECK (id = 0), n INTEGER NOT NULL, "
    "data BLOB NOT NULL)",
    "CREATE TABLE observations ("
    " touch INTEGER PRIMARY KEY,"
    " action TEXT NOT NULL,"
    " observation TEXT NOT NULL,"
    " plan_status TEXT NOT NULL,"
    " plan TEXT,"
    " rng_state TEXT NOT NULL,"
    " target_index INTEGER NOT NULL,"
    " failures INTEGER NOT NULL,"
    " variance_target REAL NOT NULL,"
    " max_variance REAL,"
    " time_plan_s REAL NOT NULL,"
    " t_proposed REAL NOT NULL,"
    " t_observed REAL NOT NULL,"
    " n_points INTEGER,"
    " renormalised INTEGER,"
    " time_update_s REAL,"
    " t_updated REAL,"
    " extra TEXT)",
)
_REFUSED_SCHEMA = (
    "CREATE TABLE IF NOT EXISTS refused (id INTEGER PRIMARY KEY AUTOINCREMENT,"
    " touch INTEGER NOT NULL, action TEXT NOT NULL, observation TEXT NOT NULL,"
    " reason TEXT NOT NULL, t_refused REAL NOT NULL)")
#: Files beside the log that belong to it: SQLite's write-ahead log, its index and journal,
#: the lock holder's pid (the lock file itself stays: waiters must share its inode).
_COMPANIONS = ("-wal", "-shm", "-journal", ".owner")
_COLUMNS = ("touch", "action", "observation", "plan_status", "plan", "rng_state",
            "target_index", "failures", "variance_target", "max_variance", "time_plan_s",
            "t_proposed", "t_observed", "n_points", "renormalised", "time_update_s",
            "t_updated", "extra")


def differences(logged, given, prefix: str = "") -> list[str]:
    """Where two JSON-like parameter trees differ, as ``"dotted.key: log X, now Y"`` lines.

    Numbers compare by value (1 == 1.0), lists and tuples element-wise, dicts by key (a key
    present on one side only is a difference).
    """
    if isinstance(logged, dict) and isinstance(given, dict):
        out = []
        for key in sorted(set(logged) | set(given), key=str):
            name = f"{prefix}.{key}" if prefix else str(key)
            if key not in logged or key not in given:
                side = "log" if key in logged else "call"
                out.append(f"{name} (only in the {side})")
            else:
                out.extend(differences(logged[key], given[key], name))
        return out
    if isinstance(logged, list | tuple) and isinstance(given, list | tuple):
        if len(logged) == len(given) and all(
                not differences(a, b) for a, b in zip(logged, given, strict=True)):
            return []
        return [f"{prefix}: log {list(logged)!r}, now {list(given)!r}"]
    numbers = (int, float, np.integer, np.floating)
    if isinstance(logged, numbers) and isinstance(given, numbers) \
            and not isinstance(logged, bool | np.bool_) and not isinstance(given, bool | np.bool_):
        if logged == given or (math.isnan(logged) and math.isnan(given)):
            return []
    elif logged == given:
        return []
    return [f"{prefix}: log {logged!r}, now {given!r}"]


def refuse_resume(where, conflicts: list[str], what: str = "parameters",
                  advice: str | None = None) -> None:
    """Refuse to resume a logged run if anything differs from the log.

    Every resume is decided here, with one message: ``Explorer.from_log`` (the explorer's
    parameters), ``gpatlas.eval.run`` (a simulated run's spec and preset),
    ``gpatlas.eval.options`` (the options of ``gpatlas explore --resume``) and
    ``gpatlas.eval.benchmark`` (a restarted campaign's finished runs).

    Parameters
    ----------
    where : str or Path
        The log or run folder, first in the message.
    conflicts : list of str
        What differs, one line each (e.g. from :func:`differences`); none: resume.
    what : str
        What is compared ("parameters", "options").
    advice : str, optional
        What to do instead, appended as a sentence.

    Raises
    ------
    ValueError
        ``"<where>: refusing to resume with different <what>: <conflicts>[. <advice>]"``.
    """
    if conflicts:
        raise ValueError(f"{where}: refusing to resume with different {what}: "
                         + "; ".join(conflicts) + (f". {advice}" if advice else ""))


class SessionInUseError(ValueError):
    """The session log is held by another process (one line: ``"<folder>: in use by process
    N ..."``)."""


def _owner_file(path: Path) -> Path:
    return Path(f"{path}.owner")


class SessionLock:
    """The writer's hold on a session log (see :func:`lock_session`); ``release()`` it, or use
    it as a context manager."""

    def __init__(self, path: Path, lock: FileLock):
        self.path, self._lock, self._held = path, lock, True

    @property
    def is_locked(self) -> bool:
        return self._lock.is_locked

    def release(self) -> None:
        if not self._held:
            return
        self._held = False
        if self._lock.lock_counter == 1:  # the last hold in this process
            _owner_file(self.path).unlink(missing_ok=True)
        self._lock.release()

    def __enter__(self) -> SessionLock:
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def lock_session(path) -> SessionLock:
    """Take the writer's lock of the session log ``path`` (which need not exist yet).

    The lock is re-entrant within a process (one lock object per path), so a command may hold
    it around a whole run while the explorer takes it again for the log.

    Raises
    ------
    SessionInUseError
        Another process holds it: ``"<folder>: in use by process N (since ...)"``.
    """
    path = Path(path)
    lock = FileLock(f"{path}.lock", timeout=0, is_singleton=True)
    try:
        lock.acquire()
    except Timeout:
        try:
            info = json.loads(_owner_file(path).read_text())
            who = f"process {info['pid']} (since {info['since']})"
        except (OSError, ValueError, KeyError, TypeError):
            who = "another process"
        raise SessionInUseError(f"{path.parent}: in use by {who}; wait for it to finish or "
                                "stop it first") from None
    if lock.lock_counter == 1:  # the first hold in this process: say who holds it
        write_text_atomic(_owner_file(path), json_dumps({
            "pid": os.getpid(),
            "since": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")}))
    return SessionLock(path, lock)


def remove_session(path) -> None:
    """Delete the session log ``path`` and its companion files, refusing (
    :class:`SessionInUseError`) while another process writes it."""
    path = Path(path)
    with lock_session(path):
        for suffix in ("", *_COMPANIONS):
            Path(f"{path}{suffix}").unlink(missing_ok=True)


def _nan(value) -> float:
    return float("nan") if value is None else float(value)


@dataclass(frozen=True)
class LogEntry:
    """One logged touch (see the module docstring for the meaning of each field).

    ``n_points``, ``renormalised``, ``time_update_s``, ``t_updated`` and ``extra`` are None
    until the model update after the observation has been committed too.
    """

    touch: int
    action: dict
    observation: dict
    plan_status: str
    plan: dict | None
    rng_state: dict
    target_index: int
    failures: int
    variance_target: float
    max_variance: float
    time_plan_s: float
    t_proposed: float
    t_observed: float
    n_points: int | None = None
    renormalised: bool | None = None
    time_update_s: float | None = None
    t_updated: float | None = None
    extra: dict | None = field(default=None)

    @property
    def completed(self) -> bool:
        """Whether the model update after this observation was logged too."""
        return self.n_points is not None


class SessionLog:
    """Append-only SQLite log of one exploration (see the module docstring).

    Use :meth:`create` for a new log and :meth:`open` for an existing one; both return an
    open log (``close()`` it, or use it as a context manager).

    Parameters
    ----------
    path : str or Path
        The database file (conventionally ``RUN_DIR/session.sqlite``).
    """

    def __init__(self, path):
        self.path = Path(path)

    # ---------------------------------------------------------------- opening
    def _connect(self) -> SessionLog:
        con = sqlite3.connect(str(self.path), isolation_level=None, timeout=BUSY_TIMEOUT_S)
        con.execute("PRAGMA journal_mode=WAL")
        con.execute("PRAGMA synchronous=FULL")
        self.connection_ = con
        return self

    @classmethod
    def create(cls, path, meta: dict, initial_cloud) -> SessionLog:
        """Create a new log with its metadata and initial cloud, in one transaction.

        Parameters
        ----------
        path : str or Path
            Must not exist yet (an existing log is never overwritten: resume it or delete it).
        meta : dict
            JSON-able values by key; ``schema_version`` and ``created`` are added.
        initial_cloud : (n, 3) float, metres (n may be 0)

        Returns
        -------
        SessionLog (open)
        """
        log = cls(path)
        if not log.path.parent.is_dir():
            raise ValueError(f"{log.path}: folder {str(log.path.parent)!r} does not exist")
        cloud = np.ascontiguousarray(as_points(initial_cloud, "initial cloud"), dtype="<f8")
        values = {**meta, "schema_version": SCHEMA_VERSION,
                  "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")}
        rows = [(k, json_dumps(v)) for k, v in values.items()]
        log.lock_ = lock_session(log.path)
        if log.path.exists():
            log.close()
            raise ValueError(f"{log.path}: a session log exists already; resume it "
                             "(Explorer.resume / gpatlas explore --resume) or delete it")
        log._connect()
        con = log.connection_
        con.execute("BEGIN IMMEDIATE")
        try:
            for statement in _SCHEMA:
                con.execute(statement)
            con.executemany("INSERT INTO meta (key, value) VALUES (?, ?)", rows)
            con.execute("INSERT INTO initial_cloud (id, n, data) VALUES (0, ?, ?)",
                        (int(cloud.shape[0]), cloud.tobytes()))
            con.execute("COMMIT")
        except BaseException:
            con.execute("ROLLBACK")
            log.close()
            raise
        return log

    @classmethod
    def open(cls, path, lock: bool = False) -> SessionLog:
        """Open an existing log (``ValueError`` naming the file if it is missing, not a
        session log, unfinished — killed before its first commit — or of another schema).

        ``lock=True`` opens it to write (to resume it): the writer's lock is taken first
        (:class:`SessionInUseError` while another process holds it). Readers need no lock
        (SQLite's write-ahead log lets them read while a writer writes)."""
        log = cls(path)
        if not log.path.is_file():
            raise ValueError(f"{log.path}: no session log (no such file)")
        if lock:
            log.lock_ = lock_session(log.path)
        try:
            log._connect()
            names = {r[0] for r in log.connection_.execute(
                "SELECT name FROM sqlite_master WHERE type = 'table'")}
        except sqlite3.DatabaseError as err:
            log.close()
            raise ValueError(f"{log.path}: not a session log ({err})") from None
        if not {"meta", "initial_cloud", "observations"} <= names:
            log.close()
            raise ValueError(f"{log.path}: not a session log, or its creation never committed "
                             "(the run was stopped before it started): start a new run")
        version = log.meta().get("schema_version")
        if version != SCHEMA_VERSION:
            log.close()
            raise ValueError(f"{log.path}: session log schema version {version!r}, this "
                             f"gpatlas reads version {SCHEMA_VERSION}")
        return log

    def close(self) -> None:
        """Close the connection and release the writer's lock (if held)."""
        con = getattr(self, "connection_", None)
        if con is not None:
            con.close()
            del self.connection_
        lock = getattr(self, "lock_", None)
        if lock is not None:
            lock.release()
            self.lock_ = None

    def __enter__(self) -> SessionLog:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def con_(self) -> sqlite3.Connection:
        con = getattr(self, "connection_", None)
        if con is None:
            raise RuntimeError(f"{self.path}: the session log is closed")
        return con

    # ---------------------------------------------------------------- reading
    def meta(self) -> dict:
        """Every metadata value by key (decoded JSON)."""
        return {k: json.loads(v) for k, v in self.con_.execute("SELECT key, value FROM meta")}

    def initial_cloud(self) -> np.ndarray:
        """The initial cloud, (n, 3) float64, exactly as given to :meth:`create`."""
        n, data = self.con_.execute("SELECT n, data FROM initial_cloud WHERE id = 0").fetchone()
        return np.frombuffer(data, dtype="<f8").astype(float).reshape(n, 3)

    def __len__(self) -> int:
        return int(self.con_.execute("SELECT COUNT(*) FROM observations").fetchone()[0])

    def entries(self) -> list[LogEntry]:
        """Every logged touch, in order (touch 0, 1, ...)."""
        rows = self.con_.execute(
            f"SELECT {', '.join(_COLUMNS)} FROM observations ORDER BY touch").fetchall()
        out = []
        for i, row in enumerate(rows):
            r = dict(zip(_COLUMNS, row, strict=True))
            if r["touch"] != i:
                raise ValueError(f"{self.path}: touch {i} is missing from the session log")
            out.append(LogEntry(
                touch=r["touch"], action=json.loads(r["action"]),
                observation=json.loads(r["observation"]), plan_status=r["plan_status"],
                plan=None if r["plan"] is None else json.loads(r["plan"]),
                rng_state=json.loads(r["rng_state"]), target_index=r["target_index"],
                failures=r["failures"], variance_target=float(r["variance_target"]),
                max_variance=_nan(r["max_variance"]), time_plan_s=float(r["time_plan_s"]),
                t_proposed=float(r["t_proposed"]), t_observed=float(r["t_observed"]),
                n_points=r["n_points"],
                renormalised=None if r["renormalised"] is None else bool(r["renormalised"]),
                time_update_s=r["time_update_s"], t_updated=r["t_updated"],
                extra=None if r["extra"] is None else json.loads(r["extra"])))
        return out

    def refused(self) -> list[dict]:
        """Every refused observation, in order: ``touch``, ``action``, ``observation``
        (decoded JSON), ``reason``, ``t_refused``."""
        if not self.con_.execute("SELECT 1 FROM sqlite_master WHERE type = 'table' AND "
                                 "name = 'refused'").fetchone():
            return []
        return [{"touch": t, "action": json.loads(a), "observation": json.loads(o),
                 "reason": r, "t_refused": float(when)}
                for t, a, o, r, when in self.con_.execute(
                    "SELECT touch, action, observation, reason, t_refused FROM refused "
                    "ORDER BY id")]

    def last_plan(self) -> dict | None:
        """The atlas (``Plan.to_dict()``) of the last logged touch that had one, or None."""
        for (text,) in self.con_.execute(
                "SELECT plan FROM observations WHERE plan IS NOT NULL ORDER BY touch DESC"):
            atlas = json.loads(text).get("atlas")
            if atlas is not None:
                return atlas
        return None

    # ---------------------------------------------------------------- writing
    def set_meta(self, key: str, value) -> None:
        """Add or replace one metadata value (committed)."""
        self.con_.execute("INSERT OR REPLACE INTO meta (key, value) VALUES (?, ?)",
                          (str(key), json_dumps(value)))

    def append(self, entry: LogEntry) -> None:
        """Commit one observation (the touch number must be the next one)."""
        expected = len(self)
        if entry.touch != expected:
            raise ValueError(f"{self.path}: appending touch {entry.touch}, the log has "
                             f"{expected} touch(es)")
        values = (entry.touch, json_dumps(entry.action), json_dumps(entry.observation),
                  entry.plan_status, None if entry.plan is None else json_dumps(entry.plan),
                  json_dumps(entry.rng_state), int(entry.target_index), int(entry.failures),
                  float(entry.variance_target),
                  None if not math.isfinite(entry.max_variance) else float(entry.max_variance),
                  float(entry.time_plan_s), float(entry.t_proposed), float(entry.t_observed))
        self.con_.execute(
            f"INSERT INTO observations ({', '.join(_COLUMNS[:13])}) "
            f"VALUES ({', '.join('?' * 13)})", values)

    def refuse(self, touch: int, action: dict, observation: dict, reason: str) -> None:
        """Commit a refused observation to ``refused`` (it never enters ``observations``)."""
        con = self.con_
        con.execute("BEGIN IMMEDIATE")
        try:
            self._insert_refused(touch, action, observation, reason)
            con.execute("COMMIT")
        except BaseException:
            con.execute("ROLLBACK")
            raise

    def withdraw(self, touch: int, reason: str) -> None:
        """Move the last observation (``touch``), whose model update failed, to ``refused``
        in one transaction."""
        con = self.con_
        con.execute("BEGIN IMMEDIATE")
        try:
            row = con.execute("SELECT action, observation FROM observations WHERE touch = ? "
                              "AND touch = (SELECT MAX(touch) FROM observations)",
                              (int(touch),)).fetchone()
            if row is None:
                raise ValueError(f"{self.path}: touch {touch} is not the last logged touch")
            self._insert_refused(touch, json.loads(row[0]), json.loads(row[1]), reason)
            con.execute("DELETE FROM observations WHERE touch = ?", (int(touch),))
            con.execute("COMMIT")
        except BaseException:
            con.execute("ROLLBACK")
            raise

    def _insert_refused(self, touch, action, observation, reason) -> None:
        self.con_.execute(_REFUSED_SCHEMA)
        self.con_.execute(
            "INSERT INTO refused (touch, action, observation, reason, t_refused) "
            "VALUES (?, ?, ?, ?, ?)", (int(touch), json_dumps(action), json_dumps(observation),
                                       str(reason), time.time()))

    def complete(self, touch: int, n_points: int, renormalised: bool, time_update_s: float,
                 extra: dict | None = None) -> None:
        """Commit what the model update after observation ``touch`` gave."""
        cur = self.con_.execute(
            "UPDATE observations SET n_points = ?, renormalised = ?, time_update_s = ?, "
            "t_updated = ?, extra = ? WHERE touch = ?",
            (int(n_points), int(bool(renormalised)), float(time_update_s), time.time(),
             None if extra is None else json_dumps(extra), int(touch)))
        if cur.rowcount != 1:
            raise ValueError(f"{self.path}: no touch {touch} to complete")

    def integrity_check(self) -> str:
        """SQLite's ``PRAGMA integrity_check`` ("ok" for a sound database)."""
        return str(self.con_.execute("PRAGMA integrity_check").fetchone()[0])
