"""Bytes <-> models at the edge of every service, with size limits and `Error`s naming fields."""

from __future__ import annotations

import functools
import json
import math
import re
from typing import Any, TypeVar

from pydantic import BaseModel, TypeAdapter, ValidationError

from schemas.errors import Error, ErrorCode

T = TypeVar("T")

MAX_PAYLOAD_BYTES = 1 << 20
"""Refuse any single message over 1 MiB: nothing Dexlab sends legitimately is that large."""


class WireError(Exception):
    """Raised when a payload cannot become a model; carries the `Error` to reply with."""

    def __init__(self, error: Error) -> None:
        super().__init__(error.message)
        self.error = error


def _non_finite(data: Any) -> str | None:
    """The dotted path of the first NaN or infinity in parsed JSON (json reads `NaN`, `1e999`)."""
    todo: list[tuple[Any, str]] = [(data, "")]
    while todo:
        value, path = todo.pop()
        if isinstance(value, float) and not math.isfinite(value):
            return path or "payload"
        if isinstance(value, dict | list):
            items = value.items() if isinstance(value, dict) else enumerate(value)
            todo.extend(reversed([(v, f"{path}.{k}" if path else str(k)) for k, v in items]))
    return None


@functools.cache
def _adapter(target: type[T]) -> TypeAdapter[T]:
    """One TypeAdapter per model class: building one costs far more than a validation."""
    return TypeAdapter(target)


_BIG_EXPONENT = re.compile(rb"[eE]\+?\d{3}")
"""An exponent of 3+ digits: the only finite-looking token that can parse to infinity."""

_NON_FINITE_TOKEN = re.compile(rb"(?:^|[:\[,])\s*(?:-?Infinity|NaN|-?[\d.]+[eE]\+?\d{3})")
"""NaN, Infinity or a huge number as a JSON value: after a colon, bracket or comma (or at the
start). The same letters inside a string, as in a recording's base64 arrays, do not match."""


def _suspect(payload: bytes) -> bool:
    """Whether the payload may hold a non-finite number (NaN, Infinity, 1e999): substring
    tests first, several times faster than a regex, then the token pattern on what they let
    through (one recorded trial in six holds "NaN" somewhere in its base64)."""
    if b"NaN" in payload or b"Infinity" in payload or _BIG_EXPONENT.search(payload):
        return _NON_FINITE_TOKEN.search(payload) is not None
    return False


def decode(target: type[T] | TypeAdapter[T], payload: bytes | None,
           max_bytes: int = MAX_PAYLOAD_BYTES) -> T:
    """Validate `payload` (JSON) as `target`, or raise `WireError` with a precise `Error`.

    A payload with no token that could be a non-finite number goes straight to pydantic's JSON
    validator (the hot path: trial batches); any other is parsed first and searched for NaN and
    infinities, so the error names the field that holds one.
    """
    if payload is None or len(payload) == 0:
        raise WireError(Error(code=ErrorCode.BAD_JSON, message="empty payload: send a JSON object"))
    if len(payload) > max_bytes:
        raise WireError(Error(code=ErrorCode.TOO_LARGE,
                              message=f"payload of {len(payload)} bytes exceeds {max_bytes} bytes"))
    adapter = target if isinstance(target, TypeAdapter) else _adapter(target)
    if not _suspect(payload):
        try:
            return adapter.validate_json(payload)
        except ValidationError as exc:
            if not any(e["type"] == "json_invalid" for e in exc.errors()):
                raise WireError(Error.from_validation(exc, adapter)) from None
        except (ValueError, TypeError, RecursionError) as exc:
            raise WireError(Error(code=ErrorCode.INVALID, message=str(exc)[:500])) from None
    try:
        data = json.loads(payload)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise WireError(Error(code=ErrorCode.BAD_JSON, message=f"not JSON: {exc}")) from None
    except RecursionError:
        raise WireError(Error(code=ErrorCode.BAD_JSON,
                              message="JSON nested too deeply: flatten the message")) from None
    bad = _non_finite(data)
    if bad is not None:
        raise WireError(Error(code=ErrorCode.INVALID, field=bad,
                              message=f"{bad}: must be a finite number (got NaN or infinity)"))
    try:
        return adapter.validate_python(data)
    except ValidationError as exc:
        raise WireError(Error.from_validation(exc, adapter)) from None
    except (ValueError, TypeError, RecursionError) as exc:
        raise WireError(Error(code=ErrorCode.INVALID, message=str(exc)[:500])) from None


def encode(obj: BaseModel | Any) -> bytes:
    """JSON bytes of a model (or of a plain JSON-able value)."""
    if isinstance(obj, BaseModel):
        return obj.model_dump_json().encode()
    return json.dumps(obj).encode()
