"""Stored-primitive migrations: a primitive's JSON from an older layout into the current one.

One function per version step, applied in order when the store opens a file with older rows
(after copying the file aside). Rows of version 1 (release bcf9a82) carry no version: the
`version` column is NULL for them.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from schemas.versions import PRIMITIVE_VERSION, NewerDataError

Body = dict[str, Any]

V1_ES_THRESHOLD = -25.0
"""The ES stopping level of release bcf9a82, for entries whose settings do not name one."""


def _v1_to_v2(body: Body) -> Body:
    """An ES entry's `reached` said the optimiser stopped on its target, whose last
    re-measurement could fall short; it now means the stored f met the threshold."""
    data = body["data"]
    if data.get("kind") == "es":
        settings = body.get("provenance", {}).get("settings", {})
        threshold = settings.get("optimizer", {}).get("threshold", V1_ES_THRESHOLD)
        data = {**data, "reached": bool(data["f"] >= threshold)}
    return {**body, "data": data}


def _v2_to_v3(body: Body) -> Body:
    """A shape gained `pushed_faces` and `unpushed_faces`; one stored before never recorded
    them, so both stay absent (None: not known) rather than guessed."""
    return body


STEPS: dict[int, Callable[[Body], Body]] = {1: _v1_to_v2, 2: _v2_to_v3}
"""STEPS[v] turns version v into version v + 1."""


def migrate_primitive(body: Body, version: int | None) -> Body:
    """`body` (a stored primitive's JSON, written with `version`; None: version 1) in the
    current layout, with its `schema_version` set."""
    v = 1 if version is None else version
    if v > PRIMITIVE_VERSION:
        raise NewerDataError(f"primitive {body.get('id')!r}", v, PRIMITIVE_VERSION)
    while v < PRIMITIVE_VERSION:
        body = STEPS[v](body)
        v += 1
    return {**body, "schema_version": PRIMITIVE_VERSION}
