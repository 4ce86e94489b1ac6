"""The outbox: learned primitives written in the job's transaction, then put to the store."""

from __future__ import annotations

import sqlite3
import threading
import time
from collections.abc import Callable
from typing import Any

import zenoh

from bus import DexlabError, request
from bus.throttle import Throttle
from orchestrator.jobdb import JobDB
from orchestrator.learners import NewPrimitive
from schemas.jobs import JobSpec
from schemas.keys import Keys
from schemas.store import Primitive, Provenance, PutManyQuery, PutManyReply


class Outbox:
    """Primitives on their way to the store: each is written in the transaction that learned
    it, put by a thread of its own once committed, and kept until the store acknowledges it."""

    def __init__(self, session: zenoh.Session, keys: Keys, db: JobDB, warn: Throttle,
                 stop: threading.Event, timeout_s: float, retry_s: float,
                 skip: Callable[[], tuple[str, ...]], stored: Callable[[], None]) -> None:
        self.session = session
        self.keys = keys
        self.db = db
        self.warn = warn
        self.timeout_s = timeout_s
        self.retry_s = retry_s
        self.skip = skip
        """The jobs whose primitives are not sent (refused: of a newer data version)."""
        self.stored = stored
        """Called after primitives were stored: the jobs they completed may be finished."""
        self._stop = stop
        self._stored = threading.Event()  # new primitives are committed to the outbox
        self.thread = threading.Thread(target=self._loop, name="job-outbox", daemon=True)

    def add(self, c: Any, job_id: str, spec: JobSpec, prim: NewPrimitive) -> str:
        """Write a primitive job `job_id` learned to the outbox in transaction `c` (put to the
        store once that commits); its id."""
        record = Primitive(
            id=prim.id or f"{job_id}.{prim.key}", table=prim.table, quality=prim.quality,
            provenance=Provenance(job_id=job_id, job_kind=spec.kind,
                                  settings=spec.model_dump(mode="json"),
                                  created_at=time.time()),
            data=prim.data)
        self.db.add_outbox(c, record.id, job_id, record.model_dump_json())
        self.db.after_commit(self._stored.set)
        return record.id

    def wake(self) -> None:
        """Have the thread look at the outbox now (at a stop: see the stop)."""
        self._stored.set()

    def _loop(self) -> None:
        """Write learned primitives to the store as soon as they are committed, up to 50 a
        request (`store/put_many`, one transaction there); keep them in the outbox until
        acknowledged, then have the driver finish the jobs they completed."""
        while not self._stop.is_set():
            self._stored.wait(timeout=1.0)
            self._stored.clear()
            rows = self.db.outbox(limit=50, skip=self.skip())
            if not rows:
                continue
            batch = PutManyQuery(primitives=[Primitive.model_validate_json(p) for _, _, p in rows])
            try:
                request(self.session, self.keys.store("put_many"), batch, PutManyReply,
                        timeout=self.timeout_s)
            except DexlabError as exc:
                self.warn.warn("store put of primitives failed; will retry",
                               f"; the last of {len(rows)}: {exc}")
                self._stop.wait(1.0)
                self._stored.set()
                continue
            try:
                for primitive_id, _job_id, _payload in rows:
                    self.db.remove_outbox(primitive_id)
            except sqlite3.Error as exc:  # stored twice later is harmless: puts are by id
                self.warn.error("could not clear the outbox; will retry", f": {exc}")
                self._stop.wait(self.retry_s)
            self._stored.set()  # there may be more
            self.stored()
