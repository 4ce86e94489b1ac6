"""The primitive store's SQLite file (WAL): one row per primitive, its JSON and its index columns.

Writes go through one connection under a lock; every reader thread gets its own connection, so
lookups run concurrently with each other and with writes (WAL readers never block). The ES
tables' lookup indexes live here too, so that every write updates them under the same lock.
A file with rows of an older data version is copied aside and migrated when it is opened; rows
of a newer version are left as they are and refused. A row that no longer validates (an old
bug, a damaged file) is passed over by listings, lookups and indexes with a logged reason, and
refused by id (services.store.rows).
"""

from __future__ import annotations

import logging
import sqlite3
import threading
from collections.abc import Iterable, Iterator, Sequence
from itertools import islice
from pathlib import Path

from methods.es.index import EsTableIndex
from schemas.es import EsPrimitiveData
from schemas.store import Primitive
from schemas.versions import PRIMITIVE_VERSION
from services.store.rows import DamagedRow, read_row

log = logging.getLogger(__name__)

_SCHEMA = """
CREATE TABLE IF NOT EXISTS primitives (
    id TEXT PRIMARY KEY, kind TEXT NOT NULL, tbl TEXT NOT NULL, job_id TEXT NOT NULL,
    quality REAL, created_at REAL NOT NULL, body TEXT NOT NULL, version INTEGER);
CREATE INDEX IF NOT EXISTS primitives_kind_tbl ON primitives(kind, tbl);
CREATE INDEX IF NOT EXISTS primitives_job ON primitives(job_id);
"""


class PrimitiveDB:
    """Primitives by id, kind, table and job; implements `reader.PrimitiveReader`."""

    def __init__(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self._write = self._connect()
        self._write.execute("PRAGMA journal_mode=WAL")
        self._write.executescript(_SCHEMA)
        self._wlock = threading.Lock()
        self._reported: set[str] = set()  # damaged rows already logged (once each)
        self._upgrade()
        self._local = threading.local()
        self._readers: list[sqlite3.Connection] = []
        self._es: dict[str, EsTableIndex] = {}

    def _connect(self) -> sqlite3.Connection:
        conn = sqlite3.connect(self.path, check_same_thread=False, isolation_level=None,
                               timeout=30)
        conn.execute("PRAGMA synchronous=FULL")
        return conn

    def _upgrade(self) -> None:
        """Bring rows of older data versions to PRIMITIVE_VERSION in one transaction, after
        copying the file to `<name>.v<oldest>.bak` (nothing is lost if a migration is wrong)."""
        columns = {r[1] for r in self._write.execute("PRAGMA table_info(primitives)")}
        if "version" not in columns:  # a file of data version 1
            self._write.execute("ALTER TABLE primitives ADD COLUMN version INTEGER")
        older = self._write.execute("SELECT id, body, version FROM primitives WHERE version "
                                    "IS NULL OR version < ?", (PRIMITIVE_VERSION,)).fetchall()
        newer = self._write.execute("SELECT COUNT(*) FROM primitives WHERE version > ?",
                                    (PRIMITIVE_VERSION,)).fetchone()[0]
        if newer:
            log.warning("%d primitives were written by a newer Dexlab (data version > %d): "
                        "they are kept but not served", newer, PRIMITIVE_VERSION)
        rows: list[tuple[str, int, str]] = []
        old: list[int | None] = []
        for i, b, v in older:
            try:
                rows.append((read_row(i, b, v).model_dump_json(), PRIMITIVE_VERSION, i))
                old.append(v)
            except DamagedRow as exc:  # left as it is: verify lists it, reads refuse it
                self._report(exc)
        if not rows:
            return
        oldest = min(v or 1 for v in old)
        backup = self.path.with_name(f"{self.path.name}.v{oldest}.bak")
        with sqlite3.connect(backup) as dst:
            self._write.backup(dst)
        self._write.execute("BEGIN IMMEDIATE")
        try:
            self._write.executemany("UPDATE primitives SET body=?, version=? WHERE id=?", rows)
            self._write.execute("COMMIT")
        except BaseException:
            self._write.execute("ROLLBACK")
            raise
        log.info("migrated %d primitives to data version %d (the old file is %s)", len(rows),
                 PRIMITIVE_VERSION, backup.name)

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
        return self.put_many([primitive])[0]

    def put_many(self, primitives: Sequence[Primitive]) -> list[bool]:
        """Insert or replace all in one transaction (all or none), in order; True where the id
        was new. Durable when it returns."""
        rows = [(p.id, p.kind, p.table, p.provenance.job_id, p.quality, p.provenance.created_at,
                 p.model_dump_json(), p.schema_version) for p in primitives]
        with self._wlock:
            before: list[tuple[str, str] | None] = []
            self._write.execute("BEGIN IMMEDIATE")
            try:
                for row in rows:
                    before.append(self._write.execute("SELECT kind, tbl FROM primitives WHERE "
                                                      "id=?", (row[0],)).fetchone())
                    self._write.execute(
                        "INSERT OR REPLACE INTO primitives (id, kind, tbl, job_id, quality, "
                        "created_at, body, version) VALUES (?,?,?,?,?,?,?,?)", row)
                self._write.execute("COMMIT")
            except BaseException:
                if self._write.in_transaction:
                    self._write.execute("ROLLBACK")
                raise
            for p, old in zip(primitives, before, strict=True):
                self._reindex(p.id, old, p)
        return [old is None for old in before]

    def get(self, primitive_id: str) -> Primitive | None:
        """The primitive, or None; raises NewerDataError for one of a newer data version and
        DamagedRow for one that no longer validates."""
        row = self._reader().execute("SELECT body, version FROM primitives WHERE id=?",
                                     (primitive_id,)).fetchone()
        if row is None:
            return None
        try:
            return read_row(primitive_id, row[0], row[1])
        except DamagedRow as exc:
            self._report(exc)
            raise

    def list(self, kind: str | None = None, table: str | None = None,
             job_id: str | None = None, limit: int = 100_000) -> list[Primitive]:
        where, args = ["version <= ?"], [PRIMITIVE_VERSION]  # newer ones are not served
        for col, val in (("kind", kind), ("tbl", table), ("job_id", job_id)):
            if val is not None:
                where.append(f"{col}=?")
                args.append(val)
        sql = "SELECT id, body, version FROM primitives WHERE " + " AND ".join(where)
        rows = self._reader().execute(sql + " ORDER BY created_at, id", args)
        try:
            return list(islice(self._readable(rows), limit))  # damaged rows are not counted
        finally:
            rows.close()

    def delete(self, primitive_id: str) -> bool:
        with self._wlock:
            old = self._write.execute("DELETE FROM primitives WHERE id=? RETURNING kind, tbl",
                                      (primitive_id,)).fetchall()
            self._reindex(primitive_id, old[0] if old else None, None)
        return bool(old)

    def es_index(self, table: str) -> EsTableIndex:
        """The lookup index of ES table `table`, built from the file on first use (an empty
        table's is not kept, so asking for unknown tables costs no memory)."""
        found = self._es.get(table)
        if found is not None:
            return found
        with self._wlock:
            found = self._es.get(table)
            if found is None:
                rows = self._write.execute("SELECT id, body, version FROM primitives WHERE "
                                           "kind='es' AND tbl=? AND version <= ?",
                                           (table, PRIMITIVE_VERSION))
                found = EsTableIndex(table, self._readable(rows))
                if len(found):
                    self._es[table] = found
        return found

    def _readable(self, rows: Iterable[tuple[str, str, int | None]]) -> Iterator[Primitive]:
        """The primitives of `(id, body, version)` rows, passing over (and logging) damaged
        ones, so that one bad row costs a listing or an index only itself."""
        for primitive_id, body, version in rows:
            try:
                yield read_row(primitive_id, body, version)
            except DamagedRow as exc:
                self._report(exc)

    def _report(self, exc: DamagedRow) -> None:
        """Log a damaged row the first time this store meets it."""
        if exc.primitive_id not in self._reported:
            self._reported.add(exc.primitive_id)
            log.warning("%s", exc)

    def _reindex(self, primitive_id: str, old: tuple[str, str] | None,
                 new: Primitive | None) -> None:
        """Carry one committed write (old kind and table, new primitive) into the built
        indexes; the caller holds the write lock."""
        if old is not None and old[0] == "es" and old[1] in self._es:
            self._es[old[1]].discard(primitive_id)
        if new is not None and isinstance(new.data, EsPrimitiveData) and new.table in self._es:
            self._es[new.table].put(new)

    def count(self) -> int:
        return self._reader().execute("SELECT COUNT(*) FROM primitives").fetchone()[0]
