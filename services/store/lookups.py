"""The store's one lookup interface: a handler per lookup method, over a read-only table view
(services.store.reader).

Each method's algorithm lives in a module named for it (ES table interpolation, DMP rollout,
shape match); this module only registers them by the query's `method`.
"""

from __future__ import annotations

from collections.abc import Callable

from schemas.registry import LazyRegistry
from schemas.store import LookupAnswer, LookupQuery
from services.store.reader import PrimitiveReader

LookupHandler = Callable[[LookupQuery, PrimitiveReader], LookupAnswer]

LOOKUPS: LazyRegistry[LookupHandler] = LazyRegistry({
    "es_table": "services.store.es_table:lookup_es_table",
    "es_combine": "services.store.es_table:lookup_es_combine",
    "dmp_rollout": "services.store.dmp_rollout:lookup_dmp_rollout",
    "shape_match": "services.store.shape_match:lookup_shape_match",
    "push_primitives": "services.store.shape_match:lookup_push_primitives",
})
"""Handlers by `query.method`; one line per method registers it (its module is imported at the
method's first lookup)."""
