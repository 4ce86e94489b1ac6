"""The orchestrator's persistent state in SQLite (WAL): jobs, learner checkpoints, trials, outbox.

Every state change of a job (a tell, the asks it caused, the checkpoint, new primitives) is
written in one transaction, so a restart resumes from a consistent point and never re-runs a
trial whose result was counted.
"""

from __future__ import annotations

import json
import sqlite3
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pydantic_core import to_json

_JSON_COLUMNS = frozenset({"result", "progress", "checkpoint", "spec"})
"""Job columns that hold JSON."""

_SCHEMA = """
CREATE TABLE IF NOT EXISTS jobs (
    id TEXT PRIMARY KEY, kind TEXT NOT NULL, name TEXT NOT NULL, spec TEXT NOT NULL,
    state TEXT NOT NULL, error TEXT, result TEXT, progress TEXT NOT NULL DEFAULT '{}',
    checkpoint TEXT, trials_done INTEGER NOT NULL DEFAULT 0,
    trials_failed INTEGER NOT NULL DEFAULT 0, consecutive_failures INTEGER NOT NULL DEFAULT 0,
    event_seq INTEGER NOT NULL DEFAULT 0, created_at REAL NOT NULL, updated_at REAL NOT NULL,
    checkpoint_version INTEGER);
CREATE INDEX IF NOT EXISTS jobs_state ON jobs(state);
CREATE TABLE IF NOT EXISTS trials (
    job_id TEXT NOT NULL, trial_id TEXT NOT NULL, kind TEXT NOT NULL, request TEXT NOT NULL,
    state TEXT NOT NULL, attempts INTEGER NOT NULL DEFAULT 0, worker_id TEXT, error TEXT,
    seq INTEGER NOT NULL, grp TEXT, PRIMARY KEY (job_id, trial_id));
CREATE INDEX IF NOT EXISTS trials_pending ON trials(job_id, state);
CREATE TABLE IF NOT EXISTS outbox (
    id TEXT PRIMARY KEY, job_id TEXT NOT NULL, payload TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS checkpoint_parts (
    job_id TEXT NOT NULL, idx INTEGER NOT NULL, state TEXT NOT NULL,
    PRIMARY KEY (job_id, idx));
CREATE TABLE IF NOT EXISTS checkpoint_logs (
    job_id TEXT NOT NULL, idx INTEGER NOT NULL, pos INTEGER NOT NULL, value TEXT NOT NULL,
    PRIMARY KEY (job_id, idx, pos));
"""


def dumps(value: Any) -> str:
    """JSON text of a checkpoint value, as `json.dumps` writes it (infinities included) at a
    quarter of its cost: pydantic's serializer."""
    return to_json(value, inf_nan_mode="constants").decode()


@dataclass
class Writes:
    """What one transaction writes, gathered over all its jobs and written at its end with one
    statement a table (`JobDB.write`): a commit of many small generations costs a few
    statements, not a few for each generation."""

    trials: list[tuple[str, str, str, str, int, str | None]] = field(default_factory=list)
    """New trials, as `insert_trials` takes them."""
    leases: list[tuple[int, str, str, str]] = field(default_factory=list)
    """Lease attempts granted, as `record_leases` takes them."""
    concluded: list[tuple[str, str | None, str | None, str, str]] = field(default_factory=list)
    """Counted trials, as `conclude_trials` takes them."""
    parts: list[tuple[str, int, str]] = field(default_factory=list)
    """Checkpoint parts `(job_id, idx, JSON)` to write or replace."""
    cleared: list[str] = field(default_factory=list)
    """Jobs whose checkpoint logs are replaced whole (before `logs` are added)."""
    logs: list[tuple[str, int, int, str]] = field(default_factory=list)
    """Checkpoint log values `(job_id, idx, pos, JSON)` to add."""
    jobs: dict[str, dict[str, Any]] = field(default_factory=dict)
    """Each job row's new fields; a later update of a field replaces an earlier one."""
    issued: dict[str, list[str]] = field(default_factory=dict)
    """Each job's new trials as published (`Publisher.trials`), once the write commits."""

    def update(self, job_id: str, **fields: Any) -> None:
        """Set fields of a job's row at the end of the transaction."""
        self.jobs.setdefault(job_id, {}).update(fields)


@dataclass
class JobRow:
    """One row of `jobs`, decoded."""

    id: str
    kind: str
    name: str
    spec: dict[str, Any]
    state: str
    error: str | None
    result: dict[str, Any] | None
    progress: dict[str, Any]
    checkpoint: dict[str, Any] | None
    trials_done: int
    trials_failed: int
    consecutive_failures: int
    event_seq: int
    created_at: float
    updated_at: float
    checkpoint_version: int | None  # None: written before versions were recorded (0 or 1)


@dataclass
class TrialRow:
    """One row of `trials`: a trial the learner asked for and its fate."""

    job_id: str
    trial_id: str
    kind: str
    request: str
    state: str
    attempts: int
    worker_id: str | None
    error: str | None
    seq: int
    group: str | None = None
    """The learner's group (`Ask.group`), so a resumed job's trials are leased as asked."""


class JobDB:
    """Thread-safe access to the orchestrator's SQLite file."""

    def __init__(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self._conn = sqlite3.connect(path, check_same_thread=False, isolation_level=None)
        self._conn.execute("PRAGMA journal_mode=WAL")
        self._conn.execute("PRAGMA synchronous=NORMAL")
        self._conn.executescript(_SCHEMA)
        columns = {r[1] for r in self._conn.execute("PRAGMA table_info(jobs)")}
        if "checkpoint_version" not in columns:  # a file of data version 1 or older
            self._conn.execute("ALTER TABLE jobs ADD COLUMN checkpoint_version INTEGER")
        if "grp" not in {r[1] for r in self._conn.execute("PRAGMA table_info(trials)")}:
            self._conn.execute("ALTER TABLE trials ADD COLUMN grp TEXT")  # before groups
        self._lock = threading.RLock()
        self._after_commit: list[Callable[[], None]] = []

    def close(self) -> None:
        with self._lock:
            self._conn.close()

    @contextmanager
    def transaction(self) -> Iterator[sqlite3.Connection]:
        """One atomic unit of change; the `after_commit` callbacks run once it is committed."""
        with self._lock:
            self._conn.execute("BEGIN IMMEDIATE")
            try:
                yield self._conn
                self._conn.execute("COMMIT")  # a full disk may refuse the COMMIT itself
            except BaseException:
                self._after_commit = []
                if self._conn.in_transaction:
                    self._conn.execute("ROLLBACK")
                raise
            callbacks, self._after_commit = self._after_commit, []
            for fn in callbacks:
                fn()

    def after_commit(self, fn: Callable[[], None]) -> None:
        """Run `fn` when the open transaction commits (never, if it rolls back)."""
        self._after_commit.append(fn)

    def _read(self, sql: str, params: tuple[Any, ...]) -> list[tuple[Any, ...]]:
        """Every row `sql` selects, read under the lock (so after a transaction in progress)."""
        with self._lock:
            return self._conn.execute(sql, params).fetchall()

    # jobs -------------------------------------------------------------------------------
    def insert_job(self, c: sqlite3.Connection, job_id: str, kind: str, name: str,
                   spec: dict[str, Any], state: str) -> None:
        now = time.time()
        c.execute("INSERT INTO jobs (id, kind, name, spec, state, created_at, updated_at) "
                  "VALUES (?,?,?,?,?,?,?)", (job_id, kind, name, json.dumps(spec), state, now, now))

    def update_job(self, c: sqlite3.Connection, job_id: str, **fields: Any) -> None:
        self.update_jobs(c, {job_id: fields})

    @staticmethod
    def update_jobs(c: sqlite3.Connection, jobs: dict[str, dict[str, Any]]) -> None:
        """Set each job's fields: one statement for every set of fields updated together."""
        now = time.time()
        by_columns: dict[tuple[str, ...], list[tuple[Any, ...]]] = {}
        for job_id, fields in jobs.items():
            encoded = [dumps(v) if k in _JSON_COLUMNS and v is not None else v
                       for k, v in fields.items()]
            by_columns.setdefault(tuple(fields), []).append((*encoded, now, job_id))
        for columns, rows in by_columns.items():
            sets = ", ".join(f"{k}=?" for k in (*columns, "updated_at"))
            c.executemany(f"UPDATE jobs SET {sets} WHERE id=?", rows)

    def write(self, c: sqlite3.Connection, w: Writes) -> None:
        """Everything a transaction gathered, in an order that keeps each statement valid: new
        trials before their leases and outcomes, cleared logs before their new values."""
        if w.trials:
            self.insert_trials(c, w.trials)
        if w.leases:
            self.record_leases(c, w.leases)
        if w.concluded:
            self.conclude_trials(c, w.concluded)
        if w.parts:
            c.executemany("INSERT OR REPLACE INTO checkpoint_parts (job_id, idx, state) "
                          "VALUES (?,?,?)", w.parts)
        if w.cleared:
            c.executemany("DELETE FROM checkpoint_logs WHERE job_id=?",
                          [(j,) for j in w.cleared])
        if w.logs:
            c.executemany("INSERT INTO checkpoint_logs (job_id, idx, pos, value) "
                          "VALUES (?,?,?,?)", w.logs)
        if w.jobs:
            self.update_jobs(c, w.jobs)

    def job(self, job_id: str) -> JobRow | None:
        with self._lock:
            row = self._conn.execute("SELECT * FROM jobs WHERE id=?", (job_id,)).fetchone()
        return _job_row(row) if row else None

    def jobs(self, state: str | None = None, limit: int = 100,
             states: tuple[str, ...] | None = None) -> list[JobRow]:
        if states:
            marks = ",".join("?" * len(states))
            rows = self._read(f"SELECT * FROM jobs WHERE state IN ({marks}) ORDER BY created_at "
                              "LIMIT ?", (*states, limit))
        elif state:
            rows = self._read("SELECT * FROM jobs WHERE state=? ORDER BY created_at DESC LIMIT ?",
                              (state, limit))
        else:
            rows = self._read("SELECT * FROM jobs ORDER BY created_at DESC LIMIT ?", (limit,))
        return [_job_row(r) for r in rows]

    def put_parts(self, c: sqlite3.Connection, job_id: str,
                  parts: dict[int, dict[str, Any]]) -> None:
        """Write (or replace) the given parts of a job's checkpoint (`PartedLearner`)."""
        self.write(c, Writes(parts=[(job_id, i, dumps(v)) for i, v in parts.items()]))

    def append_logs(self, c: sqlite3.Connection, job_id: str, logs: dict[int, list[Any]],
                    full: bool) -> None:
        """Append values to parts' logs (their histories, one row a value, so a part's row
        keeps a constant size); `full` replaces every log of the job. Each grown log's end is
        read with one indexed `MAX` (the driver keeps its ends in memory and uses `write`)."""
        base: dict[int, int] = {} if full else {
            i: c.execute("SELECT COALESCE(MAX(pos) + 1, 0) FROM checkpoint_logs "
                         "WHERE job_id=? AND idx=?", (job_id, i)).fetchone()[0]
            for i, values in logs.items() if values}
        self.write(c, Writes(cleared=[job_id] if full else [], logs=[
            (job_id, i, base.get(i, 0) + k, dumps(v))
            for i, values in logs.items() for k, v in enumerate(values)]))

    def checkpoint(self, row: JobRow) -> dict[str, Any]:
        """A job's whole checkpoint: its row's state with the stored parts, in order, under
        ``"parts"`` when it has any, each with its log under ``"log"``."""
        with self._lock:  # the parts and their logs as one commit left them
            rows = self._read("SELECT idx, state FROM checkpoint_parts WHERE job_id=? ORDER BY idx",
                              (row.id,))
            logs = self._read("SELECT idx, value FROM checkpoint_logs WHERE job_id=? "
                              "ORDER BY idx, pos", (row.id,))
        state = dict(row.checkpoint or {})
        if rows:
            by_part: dict[int, list[Any]] = {}
            for i, v in logs:
                by_part.setdefault(i, []).append(json.loads(v))
            state["parts"] = [{**json.loads(s), **({"log": by_part[i]} if i in by_part else {})}
                              for i, s in rows]
        return state

    # trials -----------------------------------------------------------------------------
    def insert_trials(self, c: sqlite3.Connection,
                      rows: list[tuple[str, str, str, str, int, str | None]]) -> None:
        """New pending trials: `(job_id, trial_id, kind, request JSON, seq, group)` each."""
        c.executemany("INSERT INTO trials (job_id, trial_id, kind, request, state, seq, grp) "
                      "VALUES (?,?,?,?,'pending',?,?)", rows)

    def conclude_trials(self, c: sqlite3.Connection,
                        rows: list[tuple[str, str | None, str | None, str, str]]) -> None:
        """Concluded trials: `(state, worker_id, error, job_id, trial_id)` each."""
        c.executemany("UPDATE trials SET state=?, worker_id=?, error=? "
                      "WHERE job_id=? AND trial_id=?", rows)

    def record_leases(self, c: sqlite3.Connection, rows: list[tuple[int, str, str, str]]) -> None:
        """Lease attempts granted: `(attempt, worker_id, job_id, trial_id)` each (a restart
        then numbers the next attempt after them)."""
        c.executemany("UPDATE trials SET attempts=MAX(attempts, ?), worker_id=? "
                      "WHERE job_id=? AND trial_id=?", rows)

    def trials(self, job_id: str, state: str | None = None) -> list[TrialRow]:
        if state:
            rows = self._read("SELECT * FROM trials WHERE job_id=? AND state=? ORDER BY seq",
                              (job_id, state))
        else:
            rows = self._read("SELECT * FROM trials WHERE job_id=? ORDER BY seq", (job_id,))
        return [TrialRow(*r) for r in rows]

    def issued(self, job_id: str, trial_ids: list[str]) -> list[tuple[str, int, str]]:
        """`(trial_id, seq, request JSON)` of those of `trial_ids` the job issued, by seq (a
        read waits for a transaction in progress, so a trial already leased is found)."""
        marks = ",".join("?" * len(trial_ids))
        return self._read(f"SELECT trial_id, seq, request FROM trials WHERE job_id=? AND "
                          f"trial_id IN ({marks}) ORDER BY seq", (job_id, *trial_ids))

    def trial_count(self, job_id: str) -> int:
        with self._lock:
            return self._conn.execute(
                "SELECT COUNT(*) FROM trials WHERE job_id=?", (job_id,)).fetchone()[0]

    # outbox -----------------------------------------------------------------------------
    def add_outbox(self, c: sqlite3.Connection, primitive_id: str, job_id: str,
                   payload: str) -> None:
        c.execute("INSERT OR REPLACE INTO outbox (id, job_id, payload) VALUES (?,?,?)",
                  (primitive_id, job_id, payload))

    def outbox(self, limit: int = 100, skip: tuple[str, ...] = ()) -> list[tuple[str, str, str]]:
        """Primitives waiting for the store, but those of the jobs in `skip` (a newer
        Dexlab's, left for it)."""
        marks = ",".join("?" * len(skip))
        return self._read(f"SELECT id, job_id, payload FROM outbox WHERE job_id NOT IN ({marks}) "
                          "LIMIT ?", (*skip, limit))

    def outbox_count(self, job_id: str) -> int:
        with self._lock:
            return self._conn.execute(
                "SELECT COUNT(*) FROM outbox WHERE job_id=?", (job_id,)).fetchone()[0]

    def remove_outbox(self, primitive_id: str) -> None:
        with self._lock:
            self._conn.execute("DELETE FROM outbox WHERE id=?", (primitive_id,))


def _job_row(row: tuple) -> JobRow:
    (id_, kind, name, spec, state, error, result, progress, checkpoint, done, failed, consec,
     seq, created, updated, checkpoint_version) = row
    return JobRow(id_, kind, name, json.loads(spec), state, error,
                  json.loads(result) if result else None, json.loads(progress or "{}"),
                  json.loads(checkpoint) if checkpoint else None, done, failed, consec, seq,
                  created, updated, checkpoint_version)
