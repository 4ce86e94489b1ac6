"""A stored primitive's row read back as a `Primitive`: migrated when older, refused when newer,
and reported, never raised into a listing, when it no longer validates (an old bug, a damaged
file), so that one bad row costs only its own id."""

from __future__ import annotations

import json

from pydantic import ValidationError

from schemas.errors import Error
from schemas.store import Primitive
from schemas.versions import PRIMITIVE_VERSION, NewerDataError
from services.store.migrations import migrate_primitive


class DamagedRow(ValueError):
    """A stored row that does not read as a primitive of this data version."""

    def __init__(self, primitive_id: str, reason: str) -> None:
        super().__init__(f"primitive {primitive_id!r} is stored damaged and is not served: "
                         f"{reason} (`dexlab store verify` lists such rows; delete it, or put "
                         "it again)")
        self.primitive_id = primitive_id
        self.reason = reason


def read_row(primitive_id: str, body: str, version: int | None) -> Primitive:
    """The row's primitive (`version` None: data version 1, migrated in memory); raises
    NewerDataError for a newer version and DamagedRow, with the first reason, for one that
    does not validate."""
    if version is not None and version > PRIMITIVE_VERSION:
        raise NewerDataError(f"primitive {primitive_id!r}", version, PRIMITIVE_VERSION)
    try:
        if version == PRIMITIVE_VERSION:
            return Primitive.model_validate_json(body)
        return Primitive.model_validate(migrate_primitive(json.loads(body), version))
    except ValidationError as exc:
        raise DamagedRow(primitive_id, Error.from_validation(exc).message) from None
    except (ValueError, KeyError, TypeError, AttributeError) as exc:  # not JSON, or no layout
        raise DamagedRow(primitive_id, f"{type(exc).__name__}: {exc}") from None
