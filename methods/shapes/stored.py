"""Where a stored shape's push primitives live: each at the shape's id with its key's tail.

A novelty job stores a shape under `{job}.{key}` and its push primitives under
`{job}.{key}.p{i}` (the i-th primitive learned) and `.m{i}` (that one mirrored onto the twin
face); a later job that extends the shape rewrites it at the same id, its primitives at the same
tails. So the ids follow from the shape alone, whichever job wrote it last, and a primitive an
older version had but the current one does not list (a mirror whose twin face has since been
pushed) is never served.
"""

from __future__ import annotations

from schemas.novelty import ShapeData


def push_primitive_ids(shape_id: str, shape: ShapeData) -> list[str]:
    """The store ids of the shape's push primitives, in the order its learner made them."""
    return [shape_id + key[len(shape.key):] for key in shape.primitive_keys
            if key.startswith(shape.key)]
