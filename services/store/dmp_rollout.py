"""The store's DMP rollout lookup: a stored DMP's trajectory for a start, goal and duration."""

from __future__ import annotations

import numpy as np

from methods.dmp import dmp_of, pose_rollout
from methods.errors import LookupFailed
from schemas.dmp import DmpPrimitiveData, DmpRolloutAnswer, DmpRolloutQuery
from schemas.errors import ErrorCode
from services.store.reader import PrimitiveReader


def lookup_dmp_rollout(query: DmpRolloutQuery, reader: PrimitiveReader) -> DmpRolloutAnswer:
    """Integrate the stored DMP (eqs. 4-8) from `start` to `goal` over `duration_s`.

    Raises `LookupFailed` for an unknown id or a primitive that is not a DMP.
    """
    prim = reader.get(query.primitive_id)
    if prim is None:
        raise LookupFailed(f"no primitive {query.primitive_id!r} in the store",
                           field="primitive_id", code=ErrorCode.NOT_FOUND)
    if not isinstance(prim.data, DmpPrimitiveData):
        raise LookupFailed(f"primitive {query.primitive_id!r} is a {prim.kind!r}, not a 'dmp'",
                           field="primitive_id")
    data = prim.data
    dims = len(data.y0)
    for name in ("start", "goal"):
        value = getattr(query, name)
        if value is not None and len(value) != dims:
            raise LookupFailed(f"{name}: the DMP has {dims} dimensions, got {len(value)}",
                               field=name)
    start = np.asarray(query.start if query.start is not None else data.y0)
    goal = np.asarray(query.goal if query.goal is not None else data.goal)
    times, frames, response = pose_rollout(dmp_of(data), start, goal,
                                           query.duration_s or data.tau_s, query.n_samples)
    return DmpRolloutAnswer(times_s=times.tolist(), frames=frames.tolist(),
                            start_response=response.tolist())
