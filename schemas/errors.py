"""The `Error` reply: every failed query on the bus answers with one of these."""

from __future__ import annotations

from enum import StrEnum

from pydantic import BaseModel, ValidationError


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


class Error(BaseModel):
    """A structured failure: a code, a sentence a person can act on, and the offending field."""

    code: ErrorCode
    message: str
    field: str | None = None

    @classmethod
    def from_validation(cls, exc: ValidationError) -> Error:
        """Name the first failing field of a pydantic validation error."""
        first = exc.errors()[0]
        loc = ".".join(str(p) for p in first.get("loc", ()))
        more = len(exc.errors()) - 1
        suffix = f" (and {more} more problem{'s' if more > 1 else ''})" if more else ""
        return cls(
            code=ErrorCode.INVALID,
            message=f"{loc or 'payload'}: {first['msg']}{suffix}",
            field=loc or None,
        )
