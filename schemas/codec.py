"""Bytes <-> models at the edge of every service, with size limits and `Error`s naming fields."""

from __future__ import annotations

import functools
import json
import math
import re
import sys
from typing import Any, TypeVar

from pydantic import BaseModel, TypeAdapter, ValidationError

from schemas.errors import Error, ErrorCode

T = TypeVar("T")

MAX_PAYLOAD_BYTES = 1 << 20
"""Refuse any single message over 1 MiB: nothing Dexlab sends legitimately is that large."""

_FLOAT_MAX = sys.float_info.max
_RETRY = frozenset({"json_invalid", "finite_number"})
"""Fast-path failures that the parsed payload explains better: JSON that only Python's parser
reads (NaN), and a number no float holds (an integer of 309+ digits: the spelling scan does
not look for those), whose field is then named as the payload spells it."""


class WireError(Exception):
    """Raised when a payload cannot become a model; carries the `Error` to reply with."""

    def __init__(self, error: Error) -> None:
        super().__init__(error.message)
        self.error = error


def _non_finite(data: Any) -> str | None:
    """The dotted path of the first NaN, infinity or integer too large for a float in parsed
    JSON (json reads `NaN` and `1e999` as floats, a 400-digit integer as an int)."""
    todo: list[tuple[Any, str]] = [(data, "")]
    while todo:
        value, path = todo.pop()
        if ((isinstance(value, float) and not math.isfinite(value))
                or (type(value) is int and abs(value) > _FLOAT_MAX)):
            return path or "payload"
        if isinstance(value, dict | list):
            items = value.items() if isinstance(value, dict) else enumerate(value)
            todo.extend(reversed([(v, f"{path}.{k}" if path else str(k)) for k, v in items]))
    return None


@functools.cache
def _adapter(target: type[T]) -> TypeAdapter[T]:
    """One TypeAdapter per model class: building one costs far more than a validation."""
    return TypeAdapter(target)


_SPELLINGS = tuple(re.compile(p) for p in (rb"NaN", rb"Infinity", rb"e\+?\d{3}", rb"E\+?\d{3}"))
"""How a non-finite number is spelled: NaN, Infinity, or an exponent of 3+ digits (the only
finite-looking number that can parse to infinity). Each pattern starts with a literal, which
`re` finds at memchr speed; one pattern of alternatives tests every byte and took 20 times
as long (0.3 ms over a 14 kB batch, 80% of decoding it)."""

_DIGITS, _SPACE, _OPENERS = b"0123456789.", b" \t\r\n", b":[,"


def _token_start(payload: bytes, i: int) -> int:
    """Where the token whose spelling is at byte `i` begins (back over an exponent's mantissa
    and a minus sign); -1 for an exponent with no mantissa (text, not a number)."""
    if payload[i] in b"eE":
        j = i
        while j > 0 and payload[j - 1] in _DIGITS:
            j -= 1
        if j == i:
            return -1
        i = j
    elif payload[i] == ord("N"):  # JSON has no -NaN
        return i
    return i - 1 if i > 0 and payload[i - 1] == ord("-") else i


def _starts_value(payload: bytes, i: int) -> bool:
    """Whether byte `i` begins a JSON value: only whitespace between it and the colon, bracket
    or comma before it (or the payload's start). Base64 and other text hold none of those."""
    while i > 0 and payload[i - 1] in _SPACE:
        i -= 1
    return i == 0 or payload[i - 1] in _OPENERS


def _suspect(payload: bytes) -> bool:
    """Whether the payload may hold a non-finite number as a value (NaN, Infinity, 1e999), not
    merely those letters inside a string, as a recording's base64 arrays do in most batches."""
    for pattern in _SPELLINGS:
        for m in pattern.finditer(payload):
            start = _token_start(payload, m.start())
            if start >= 0 and _starts_value(payload, start):
                return True
    return False


def decode(target: type[T] | TypeAdapter[T], payload: bytes | None,
           max_bytes: int = MAX_PAYLOAD_BYTES) -> T:
    """Validate `payload` (JSON) as `target`, or raise `WireError` with a precise `Error`.

    A payload with no token that could be a non-finite number goes straight to pydantic's JSON
    validator (the hot path: trial batches), which refuses a non-finite float anywhere in a
    `Wire` model; any other, and one refused that way, is parsed and searched for NaN,
    infinities and integers too large for a float, so the error names the field as sent.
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
            if not any(e["type"] in _RETRY for e in exc.errors()):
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
                              message=f"{bad}: must be a finite number (got NaN, infinity "
                                      "or a number too large for a float)"))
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
