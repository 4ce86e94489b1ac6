"""The primitive store's SQLite file (WAL): one row per primitive, its JSON and its index columns.

Writes go through one connection under a lock; every reader thread gets its own connection, so
lookups run concurrently with each other and with writes (WAL readers never block).
"""

from __future__ import annotations

import sqlite3
import threading
from pathlib import Path

from schemas.store import Primitive

_SCHEMA = """
CREATE TABLE IF NOT EXISTS primitives (
    id TEXT PRIMARY KEY, kind TEXT NOT NULL, tbl TEXT NOT NULL, job_id TEXT NOT NULL,
    quality REAL, created_at REAL NOT NULL, body TEXT NOT NULL);
CREATE INDEX IF NOT EXISTS primitives_kind_tbl ON primitives(kind, tbl);
CREATE INDEX IF NOT EXISTS primitives_job ON primitives(job_id);
"""


class PrimitiveDB:
    """Primitives by id, kind, table and job; implements `lookups.PrimitiveReader`."""

    def __init__(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self._write = self._connect()
        self._write.execute("PRAGMA journal_mode=WAL")
        self._write.executescript(_SCHEMA)
        self._wlock = threading.Lock()
        self._local = threading.local()
        self._readers: list[sqlite3.Connection] = []

    def _connect(self) -> sqlite3.Connection:
        conn = sqlite3.connect(self.path, check_same_thread=False, isolation_level=None,
                               timeout=30)
        conn.execute("PRAGMA synchronous=FULL")
        return conn

    def _reader(self) -> sqlite3.Connection:
        conn = getattr(self._local, "conn", None)
        if conn is None:
            conn = self._local.conn = self._connect()
            self._readers.append(conn)
        return conn

    def close(self) -> None:
        for conn in [*self._readers, self._write]:
            conn.close()

    def put(self, primitive: Primitive) -> bool:
        """Insert or replace; returns True when the id was new. Durable when it returns."""
        with self._wlock:
            existed = self._write.execute("SELECT 1 FROM primitives WHERE id=?",
                                          (primitive.id,)).fetchone() is not None
            self._write.execute(
                "INSERT OR REPLACE INTO primitives (id, kind, tbl, job_id, quality, created_at, "
                "body) VALUES (?,?,?,?,?,?,?)",
                (primitive.id, primitive.kind, primitive.table, primitive.provenance.job_id,
                 primitive.quality, primitive.provenance.created_at, primitive.model_dump_json()))
        return not existed

    def get(self, primitive_id: str) -> Primitive | None:
        row = self._reader().execute("SELECT body FROM primitives WHERE id=?",
                                     (primitive_id,)).fetchone()
        return Primitive.model_validate_json(row[0]) if row else None

    def list(self, kind: str | None = None, table: str | None = None,
             job_id: str | None = None, limit: int = 100_000) -> list[Primitive]:
        where, args = [], []
        for col, val in (("kind", kind), ("tbl", table), ("job_id", job_id)):
            if val is not None:
                where.append(f"{col}=?")
                args.append(val)
        sql = "SELECT body FROM primitives"
        if where:
            sql += " WHERE " + " AND ".join(where)
        sql += " ORDER BY created_at, id LIMIT ?"
        rows = self._reader().execute(sql, (*args, limit)).fetchall()
        return [Primitive.model_validate_json(r[0]) for r in rows]

    def delete(self, primitive_id: str) -> bool:
        with self._wlock:
            cur = self._write.execute("DELETE FROM primitives WHERE id=?", (primitive_id,))
        return cur.rowcount > 0

    def count(self) -> int:
        return self._reader().execute("SELECT COUNT(*) FROM primitives").fetchone()[0]
