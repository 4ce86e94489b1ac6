"""The store's ES lookups ("es_table", "es_combine") over its primitives: the arithmetic is the
method's own (`methods.es.lookup`, `methods.es.index`); this module reads the store for it."""

from __future__ import annotations

from methods.errors import LookupFailed
from methods.es.lookup import combine_commands
from schemas.errors import ErrorCode
from schemas.es import EsPrimitiveData
from schemas.es_lookup import EsCombineAnswer, EsCombineQuery, EsLookupAnswer, EsLookupQuery
from services.store.reader import PrimitiveReader


def lookup_es_table(query: EsLookupQuery, reader: PrimitiveReader) -> EsLookupAnswer:
    """The store's "es_table" lookup: interpolate the query's table (section 2.2) from its index."""
    return reader.es_index(query.table).lookup(query.hand_config, query.goal, query.hand)


def lookup_es_combine(query: EsCombineQuery, reader: PrimitiveReader) -> EsCombineAnswer:
    """The store's "es_combine" lookup: scale and add stored primitives (section 2)."""
    parts = []
    for k, primitive_id in enumerate(query.primitive_ids):
        found = reader.get(primitive_id)
        if found is None or not isinstance(found.data, EsPrimitiveData):
            raise LookupFailed(f"no ES primitive {primitive_id!r} in the store",
                               field=f"primitive_ids.{k}", code=ErrorCode.NOT_FOUND)
        parts.append(found.data)
    try:
        command = combine_commands([p.command for p in parts], query.scales)
        goal = combine_commands([p.goal for p in parts], query.scales)
    except ValueError as exc:
        raise LookupFailed(f"the primitives do not combine: {exc}",
                           field="primitive_ids") from None
    return EsCombineAnswer(command=command, goal=goal)
