"""The primitive store service: put/get/list/delete/lookup queryables over `PrimitiveDB`."""

from __future__ import annotations

import logging
import uuid
from pathlib import Path
from typing import Any

import zenoh
from pydantic import Field, ValidationError

from bus import DexlabError, payload_of, serve, undeclare_all
from bus.throttle import Throttle
from methods.errors import LookupFailed
from schemas.base import Wire
from schemas.codec import decode
from schemas.errors import Error, ErrorCode
from schemas.keys import Keys
from schemas.store import (
    LOOKUP_QUERY,
    MAX_BATCH,
    MAX_BATCH_BYTES,
    DeleteQuery,
    DeleteReply,
    GetQuery,
    ListQuery,
    LookupAnswer,
    LookupManyReply,
    LookupQuery,
    Primitive,
    PrimitiveList,
    PutManyQuery,
    PutManyReply,
    PutReply,
)
from schemas.versions import NewerDataError
from services.store.db import PrimitiveDB
from services.store.lookups import LOOKUPS
from services.store.rows import DamagedRow

log = logging.getLogger(__name__)


class _RawLookups(Wire):
    """`LookupManyQuery` with its queries left unvalidated, so that each fails on its own."""

    queries: list[Any] = Field(min_length=1, max_length=MAX_BATCH)


class StoreService:
    """Serves one SQLite primitive store on the bus."""

    def __init__(self, session: zenoh.Session, data_dir: Path, keys: Keys | None = None) -> None:
        self.session = session
        self.keys = keys or Keys()
        self.db = PrimitiveDB(data_dir / "primitives.sqlite")
        self.warn = Throttle(log)
        """What it logs per query, once per key and interval with a count."""
        self._decls: list[Any] = []

    def start(self) -> StoreService:
        handlers = {"put": self._put, "put_many": self._put_many, "get": self._get,
                    "list": self._list, "delete": self._delete, "lookup": self._lookup,
                    "lookup_many": self._lookup_many}
        self._decls = [serve(self.session, self.keys.store(op), fn)
                       for op, fn in handlers.items()]
        self._decls.append(self.session.liveliness().declare_token(
            self.keys.service("store", uuid.uuid4().hex[:8])))
        log.info("store serving %d primitives from %s", self.db.count(), self.db.path)
        return self

    def stop(self) -> None:
        undeclare_all(self._decls)
        self.db.close()
        self.warn.flush()

    def _put(self, query: zenoh.Query) -> PutReply:
        primitive = decode(Primitive, payload_of(query))
        return PutReply(id=primitive.id, created=self.db.put(primitive))

    def _put_many(self, query: zenoh.Query) -> PutManyReply:
        q = decode(PutManyQuery, payload_of(query), max_bytes=MAX_BATCH_BYTES)
        return PutManyReply(ids=[p.id for p in q.primitives],
                            created=self.db.put_many(q.primitives))

    def _get(self, query: zenoh.Query) -> Primitive:
        q = decode(GetQuery, payload_of(query))
        try:
            found = self.db.get(q.id)
        except (NewerDataError, DamagedRow) as exc:  # kept as it is, but not served
            raise DexlabError(Error(code=ErrorCode.INVALID, field="id", message=str(exc))) from None
        if found is None:
            raise DexlabError(Error(code=ErrorCode.NOT_FOUND, field="id",
                                    message=f"no primitive {q.id!r} in the store"))
        return found

    def _list(self, query: zenoh.Query) -> PrimitiveList:
        q = decode(ListQuery, payload_of(query) or b"{}")
        return PrimitiveList(primitives=self.db.list(q.kind, q.table, q.job_id, q.limit))

    def _delete(self, query: zenoh.Query) -> DeleteReply:
        q = decode(DeleteQuery, payload_of(query))
        return DeleteReply(id=q.id, deleted=self.db.delete(q.id))

    def _lookup(self, query: zenoh.Query) -> LookupAnswer:
        q = decode(LOOKUP_QUERY, payload_of(query))
        try:
            return self._answer(q)
        except LookupFailed as exc:
            raise DexlabError(exc.error) from None

    def _lookup_many(self, query: zenoh.Query) -> LookupManyReply:
        batch = decode(_RawLookups, payload_of(query), max_bytes=MAX_BATCH_BYTES)
        return LookupManyReply(answers=[self._answer_or_error(q) for q in batch.queries])

    def _answer(self, q: LookupQuery) -> LookupAnswer:
        """Run one lookup; raises `LookupFailed` when it cannot be answered."""
        handler = LOOKUPS.get(q.method)
        if handler is None:
            raise LookupFailed(f"the store has no lookup {q.method!r}", field="method")
        try:
            return handler(q, self.db)
        except (NewerDataError, DamagedRow) as exc:  # a primitive it needs cannot be read
            raise LookupFailed(str(exc)) from None
        except ValidationError as exc:
            if any(e["type"] != "finite_number" for e in exc.errors()):
                raise  # a lookup's bug, not the query's
            raise LookupFailed(
                f"the answer overflows ({Error.from_validation(exc).message}): the query's "
                "numbers are too large to compute with") from None

    def _answer_or_error(self, raw: Any) -> LookupAnswer | Error:
        """One query of a batch: its answer, or the `Error` it alone gets (fields are named
        within the query)."""
        try:
            return self._answer(LOOKUP_QUERY.validate_python(raw))
        except ValidationError as exc:
            return Error.from_validation(exc)
        except LookupFailed as exc:
            return exc.error
        except Exception as exc:  # one query's bug must not cost the batch its other answers
            self.warn.error("lookups of a batch failed", f"; the last: {type(exc).__name__}",
                            exc_info=True)
            return Error(code=ErrorCode.INTERNAL, message=f"{type(exc).__name__}: {exc}")
