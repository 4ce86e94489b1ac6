"""The one exception a method's lookup raises (the ES table's, and each store lookup's): the
store replies with its `Error`."""

from __future__ import annotations

from schemas.errors import Error, ErrorCode


class LookupFailed(Exception):
    """A lookup that cannot be answered; the store replies with its `Error`."""

    def __init__(self, message: str, field: str | None = None,
                 code: ErrorCode = ErrorCode.INVALID) -> None:
        super().__init__(message)
        self.error = Error(code=code, message=message, field=field)
