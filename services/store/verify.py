"""`dexlab store verify`: every row of a store's SQLite file read as the store reads it, offline
and read-only, so the rows it passes over (damaged) and those it keeps for a newer Dexlab are
named with their reasons."""

from __future__ import annotations

import sqlite3
from pathlib import Path
from typing import Any

from schemas.versions import NewerDataError
from services.store.rows import DamagedRow, read_row


def verify_store(path: Path) -> dict[str, Any]:
    """What `path` (a `primitives.sqlite`) holds: its row count, the damaged rows (id and
    reason) and the rows of a newer data version (id and version); nothing is written."""
    if not path.is_file():
        raise FileNotFoundError(f"no primitive store at {path}")
    conn = sqlite3.connect(f"{path.resolve().as_uri()}?mode=ro", uri=True)
    try:
        columns = {r[1] for r in conn.execute("PRAGMA table_info(primitives)")}
        if not columns:
            raise ValueError(f"{path} holds no primitives table: not a Dexlab store")
        version = "version" if "version" in columns else "NULL"  # data version 1: no column
        rows = conn.execute(f"SELECT id, body, {version} FROM primitives ORDER BY id")
        damaged: list[dict[str, Any]] = []
        newer: list[dict[str, Any]] = []
        count = 0
        for primitive_id, body, v in rows:
            count += 1
            try:
                read_row(primitive_id, body, v)
            except DamagedRow as exc:
                damaged.append({"id": primitive_id, "reason": exc.reason})
            except NewerDataError:
                newer.append({"id": primitive_id, "version": v})
    finally:
        conn.close()
    return {"file": str(path), "rows": count, "damaged": damaged, "newer": newer}
