"""The store's one lookup interface: a handler per lookup method, over a read-only table view.

Each method's algorithm lives in a module named for it (ES table interpolation, DMP rollout,
shape match); this module only registers them by the query's `method`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

from schemas.store import LookupAnswer, LookupQuery, Primitive
from services.store.dmp_rollout import lookup_dmp_rollout
from services.store.es_index import EsTableIndex
from services.store.es_lookup import lookup_es_combine, lookup_es_table
from services.store.shape_match import lookup_push_primitives, lookup_shape_match


class PrimitiveReader(Protocol):
    """What a lookup may read: primitives by id or by kind/table, and an ES table's index."""

    def get(self, primitive_id: str) -> Primitive | None: ...

    def list(self, kind: str | None = None, table: str | None = None,
             job_id: str | None = None, limit: int = 100_000) -> list[Primitive]: ...

    def es_index(self, table: str) -> EsTableIndex: ...


LookupHandler = Callable[[LookupQuery, PrimitiveReader], LookupAnswer]

LOOKUPS: dict[str, LookupHandler] = {"es_table": lookup_es_table,
                                     "es_combine": lookup_es_combine,
                                     "dmp_rollout": lookup_dmp_rollout,
                                     "shape_match": lookup_shape_match,
                                     "push_primitives": lookup_push_primitives}
"""Handlers by `query.method`; one line per method registers it."""
