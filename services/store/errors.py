"""The one exception a store lookup raises, in a module of its own so every method imports it."""

from __future__ import annotations

from schemas.errors import Error, ErrorCode


class LookupFailed(Exception):
    """A lookup that cannot be answered; the store replies with its `Error`."""

    def __init__(self, message: str, field: str | None = None,
                 code: ErrorCode = ErrorCode.INVALID) -> None:
        super().__init__(message)
        self.error = Error(code=code, message=message, field=field)
