"""What a store lookup may read, in a module of its own so every lookup method imports it and
the registry (services.store.lookups) imports the methods, with no circle."""

from __future__ import annotations

from typing import Protocol

from methods.es.index import EsTableIndex
from schemas.store import Primitive


class PrimitiveReader(Protocol):
    """Primitives by id or by kind/table, and an ES table's index (PrimitiveDB is one)."""

    def get(self, primitive_id: str) -> Primitive | None: ...

    def list(self, kind: str | None = None, table: str | None = None,
             job_id: str | None = None, limit: int = 100_000) -> list[Primitive]: ...

    def es_index(self, table: str) -> EsTableIndex: ...
