"""The `Error` reply: every failed query on the bus answers with one of these."""

from __future__ import annotations

from enum import StrEnum
from typing import Any

from pydantic import ValidationError

from schemas.base import Wire
from schemas.params import suggest


class ErrorCode(StrEnum):
    """Machine-readable error classes; the message says what to do about it."""

    BAD_JSON = "bad_json"
    INVALID = "invalid"
    TOO_LARGE = "too_large"
    NOT_FOUND = "not_found"
    UNAVAILABLE = "unavailable"
    LIMIT = "limit"
    TIMEOUT = "timeout"
    INTERNAL = "internal"


NEWER_DATA = "newer_data"
"""The pydantic error type of a field that says its data is of a newer version than this
Dexlab reads (schemas.versions)."""

_RANK = {NEWER_DATA: 0, "extra_forbidden": 1}
"""Which of a validation error's problems is named first."""


class Error(Wire):
    """A structured failure: a code, a sentence a person can act on, and the offending field."""

    code: ErrorCode
    message: str
    field: str | None = None

    @classmethod
    def from_validation(cls, exc: ValidationError, target: Any = None) -> Error:
        """Name the first failing field of a pydantic validation error: data of a newer
        version first (what else fails is that version's layout, so that is all it says), then
        an unknown field (a misspelt name also leaves the real one missing); with the validated
        `target` (a model or TypeAdapter) an unknown field gets the nearest valid name as a
        suggestion."""
        errors = sorted(exc.errors(), key=lambda e: _RANK.get(e["type"], len(_RANK)))
        first = errors[0]
        if first["type"] == NEWER_DATA:
            errors = [first]
        loc = ".".join(str(p) for p in first.get("loc", ()))
        problem = first["msg"]
        if first["type"] == "extra_forbidden":
            near = suggest(target, tuple(first["loc"])) if target is not None else None
            problem = f"unknown field; did you mean {near}?" if near else "unknown field"
            # the name it was meant to be is then missing: one mistake, not two
            errors = [e for e in errors if not (e["type"] == "missing" and near is not None
                                                and ".".join(map(str, e["loc"])) == near)]
        short = _short_list(errors)
        if short is not None:
            loc, problem, errors = short
        more = len(errors) - 1
        suffix = f" (and {more} more problem{'s' if more > 1 else ''})" if more else ""
        return cls(code=ErrorCode.INVALID, message=f"{loc or 'payload'}: {problem}{suffix}",
                   field=loc or None)


def _short_list(errors: list[Any]) -> tuple[str, str, list[Any]] | None:
    """A fixed-length list given too few items (pydantic reports each missing index) as one
    problem: (the list's field, "3 values given, 6 wanted", the errors left)."""
    first = errors[0]
    loc = tuple(first.get("loc", ()))
    if first["type"] != "missing" or not loc or not isinstance(loc[-1], int):
        return None
    parent = loc[:-1]
    mine = [e for e in errors if e["type"] == "missing" and tuple(e["loc"])[:-1] == parent
            and isinstance(e["loc"][-1], int)]
    wanted = max(e["loc"][-1] for e in mine) + 1
    given = min(e["loc"][-1] for e in mine)
    rest = [e for e in errors if e not in mine]
    return (".".join(map(str, parent)), f"{given} values given, {wanted} wanted",
            [first, *rest])
