"""The store's lookups of the novelty method (paper 002): which known shape is this contour,
and which push primitives were learned for a shape.

Shape identity is eq. 1 (OpenCV's CONTOURS_MATCH_I1 over the seven Hu invariants), as the
workers' shape memory uses it: a polygon competes only with stored shapes of its vertex count.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import cv2
import numpy as np

from schemas.errors import ErrorCode
from schemas.novelty import (
    PushPrimitiveData,
    PushPrimitivesAnswer,
    PushPrimitivesQuery,
    ShapeData,
    ShapeMatchAnswer,
    ShapeMatchQuery,
)
from services.store.errors import LookupFailed

if TYPE_CHECKING:
    from services.store.lookups import PrimitiveReader

HU_EPS = 1e-5
"""OpenCV's matchShapes ignores invariants smaller than this."""


def hu_distance(hu_a: np.ndarray, hu_b: np.ndarray) -> float:
    """Eq. 1 on given Hu invariants, exactly as cv2.matchShapes' I1 computes it."""
    total = 0.0
    for a, b in zip(hu_a, hu_b, strict=True):
        if abs(a) > HU_EPS and abs(b) > HU_EPS:
            ma = np.sign(a) * np.log10(abs(a))
            mb = np.sign(b) * np.log10(abs(b))
            total += abs(1.0 / mb - 1.0 / ma)
    return float(total)


def lookup_shape_match(query: ShapeMatchQuery, reader: PrimitiveReader) -> ShapeMatchAnswer:
    """The stored shape nearest to the query's polygon (or Hu invariants), if under threshold."""
    shapes = [p for p in reader.list(kind="shape", table=query.table)
              if isinstance(p.data, ShapeData)]
    scored: list[tuple[float, str]] = []
    if query.vertices_px is not None:
        contour = np.asarray(query.vertices_px, dtype=np.float32).reshape(-1, 1, 2)
        if cv2.contourArea(contour) <= 0:
            raise LookupFailed("vertices_px: the polygon has no area", field="vertices_px")
        for p in shapes:
            if len(p.data.vertices_px) == len(query.vertices_px):
                other = np.asarray(p.data.vertices_px, dtype=np.float32).reshape(-1, 1, 2)
                scored.append((float(cv2.matchShapes(contour, other, cv2.CONTOURS_MATCH_I1,
                                                     0.0)), p.id))
    else:
        hu = np.asarray(query.hu, dtype=float)
        scored = [(hu_distance(hu, np.asarray(p.data.hu)), p.id) for p in shapes]
    if not scored:
        return ShapeMatchAnswer(shape_id=None, distance=None, nearest_id=None)
    dist, pid = min(scored)
    return ShapeMatchAnswer(shape_id=pid if dist <= query.threshold else None, distance=dist,
                            nearest_id=pid)


def lookup_push_primitives(query: PushPrimitivesQuery,
                           reader: PrimitiveReader) -> PushPrimitivesAnswer:
    """The push primitives the job that learned a shape stored for it."""
    shape = reader.get(query.shape_id)
    if shape is None:
        raise LookupFailed(f"no primitive {query.shape_id!r} in the store", field="shape_id",
                           code=ErrorCode.NOT_FOUND)
    if not isinstance(shape.data, ShapeData):
        raise LookupFailed(f"primitive {query.shape_id!r} is a {shape.kind!r}, not a 'shape'",
                           field="shape_id")
    found = [p for p in reader.list(kind="push_primitive", job_id=shape.provenance.job_id)
             if isinstance(p.data, PushPrimitiveData) and p.data.shape_key == shape.data.key]
    found.sort(key=lambda p: p.id)
    return PushPrimitivesAnswer(shape_id=shape.id, primitive_ids=[p.id for p in found],
                                primitives=[p.data for p in found])
