"""The store's lookups of the novelty method (paper 002): which known shape is this contour,
and which push primitives were learned for a shape.

Shape identity is decided by `methods.shapes.identity`, the same code as the workers' shape
memory: eq. 1 in the query's measure, the vertex count and the outline signature.
"""

from __future__ import annotations

import cv2
import numpy as np

from methods.errors import LookupFailed
from methods.shapes.identity import match_hu, match_shape
from methods.shapes.stored import push_primitive_ids
from schemas.errors import ErrorCode
from schemas.novelty import (
    PushPrimitiveData,
    PushPrimitivesAnswer,
    PushPrimitivesQuery,
    ShapeData,
    ShapeMatchAnswer,
    ShapeMatchQuery,
)
from schemas.store import Primitive
from schemas.versions import NewerDataError
from services.store.reader import PrimitiveReader
from services.store.rows import DamagedRow


def lookup_shape_match(query: ShapeMatchQuery, reader: PrimitiveReader) -> ShapeMatchAnswer:
    """The stored shape the query's polygon (or Hu invariants) is, and the nearest one; a stored
    shape without an outline or seven invariants is passed over."""
    shapes = [p for p in reader.list(kind="shape", table=query.table)
              if isinstance(p.data, ShapeData) and len(p.data.vertices_px) >= 3
              and len(p.data.hu) == 7]
    if query.vertices_px is not None:
        polygon = np.asarray(query.vertices_px, dtype=float)
        if cv2.contourArea(polygon.astype(np.float32).reshape(-1, 1, 2)) <= 0:
            raise LookupFailed("vertices_px: the polygon has no area", field="vertices_px")
        decision = match_shape(polygon, [(p.id, np.asarray(p.data.vertices_px)) for p in shapes],
                               query.threshold, query.measure, query.signature)
    else:
        decision = match_hu(query.hu, [(p.id, np.asarray(p.data.hu)) for p in shapes],
                            query.threshold, query.measure)
    if decision.distance is not None and not np.isfinite(decision.distance):
        field = "hu" if query.vertices_px is None else "vertices_px"
        raise LookupFailed(f"{field}: eq. 1 ({query.measure}) to the nearest stored shape is "
                           "infinite (an invariant of +-1 has a logarithm of 0): ask with "
                           "another measure", field=field)
    return ShapeMatchAnswer(shape_id=decision.key, distance=decision.distance,
                            nearest_id=decision.nearest,
                            signature_distance=decision.signature)


def lookup_push_primitives(query: PushPrimitivesQuery,
                           reader: PrimitiveReader) -> PushPrimitivesAnswer:
    """The push primitives the shape lists (methods/shapes/stored.py), in the order they were
    learned; one not yet stored (on its way from the job's outbox) is left out."""
    shape = reader.get(query.shape_id)
    if shape is None:
        raise LookupFailed(f"no primitive {query.shape_id!r} in the store", field="shape_id",
                           code=ErrorCode.NOT_FOUND)
    if not isinstance(shape.data, ShapeData):
        raise LookupFailed(f"primitive {query.shape_id!r} is a {shape.kind!r}, not a 'shape'",
                           field="shape_id")
    found = [p for i in push_primitive_ids(shape.id, shape.data)
             if (p := _readable(reader, i)) is not None and isinstance(p.data, PushPrimitiveData)]
    return PushPrimitivesAnswer(shape_id=shape.id, primitive_ids=[p.id for p in found],
                                primitives=[p.data for p in found])


def _readable(reader: PrimitiveReader, primitive_id: str) -> Primitive | None:
    """The primitive, or None when it is missing or cannot be read (a newer or damaged row
    costs the answer only itself, as in a listing)."""
    try:
        return reader.get(primitive_id)
    except (NewerDataError, DamagedRow):
        return None
