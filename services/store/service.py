"""The primitive store service: put/get/list/delete/lookup queryables over `PrimitiveDB`."""

from __future__ import annotations

import logging
import uuid
from pathlib import Path
from typing import Any

import zenoh

from bus import DexlabError, payload_of, serve
from schemas.codec import decode
from schemas.errors import Error, ErrorCode
from schemas.keys import Keys
from schemas.store import (
    LOOKUP_QUERY,
    DeleteQuery,
    DeleteReply,
    GetQuery,
    ListQuery,
    Primitive,
    PrimitiveList,
    PutReply,
)
from services.store.db import PrimitiveDB
from services.store.lookups import LOOKUPS, LookupFailed

log = logging.getLogger(__name__)


class StoreService:
    """Serves one SQLite primitive store on the bus."""

    def __init__(self, session: zenoh.Session, data_dir: Path, keys: Keys | None = None) -> None:
        self.session = session
        self.keys = keys or Keys()
        self.db = PrimitiveDB(data_dir / "primitives.sqlite")
        self._decls: list[Any] = []

    def start(self) -> StoreService:
        handlers = {"put": self._put, "get": self._get, "list": self._list,
                    "delete": self._delete, "lookup": self._lookup}
        self._decls = [serve(self.session, self.keys.store(op), fn)
                       for op, fn in handlers.items()]
        self._decls.append(self.session.liveliness().declare_token(
            self.keys.service("store", uuid.uuid4().hex[:8])))
        log.info("store serving %d primitives from %s", self.db.count(), self.db.path)
        return self

    def stop(self) -> None:
        for d in self._decls:
            d.undeclare()
        self.db.close()

    def _put(self, query: zenoh.Query) -> PutReply:
        primitive = decode(Primitive, payload_of(query))
        return PutReply(id=primitive.id, created=self.db.put(primitive))

    def _get(self, query: zenoh.Query) -> Primitive:
        q = decode(GetQuery, payload_of(query))
        found = self.db.get(q.id)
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

    def _lookup(self, query: zenoh.Query) -> Any:
        q = decode(LOOKUP_QUERY, payload_of(query))
        handler = LOOKUPS.get(q.method)
        if handler is None:
            raise DexlabError(Error(code=ErrorCode.INVALID, field="method",
                                    message=f"the store has no lookup {q.method!r}"))
        try:
            return handler(q, self.db)
        except LookupFailed as exc:
            raise DexlabError(exc.error) from None


def main(connect: list[str], data_dir: Path, prefix: str, config_file: Path | None = None) -> None:
    """Run the store until SIGINT/SIGTERM."""
    from bus import open_service_session, wait_for_signal

    session = open_service_session(connect, config_file)
    store = StoreService(session, data_dir, Keys(prefix)).start()
    try:
        wait_for_signal()
    finally:
        store.stop()
        session.close()
