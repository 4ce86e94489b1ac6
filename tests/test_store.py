"""The primitive store: put/get/list/delete over the bus, durability across a SIGKILL."""

from __future__ import annotations

import signal
import threading
import time

from bus import request
from client import Client
from schemas.es import EsPrimitiveData, ObjectSpec
from schemas.store import Primitive, Provenance, PutReply


def es_primitive(i: int, table: str = "t") -> Primitive:
    return Primitive(
        id=f"test.{i}", table=table, quality=-float(i),
        provenance=Provenance(job_id="j-test", job_kind="es_table", created_at=time.time()),
        data=EsPrimitiveData(table=table, object=ObjectSpec(), hand_config=[0.1 * i] * 16,
                             goal=[float(i), 0, 0, 0, 0, 0], command=[0.01 * i] * 6,
                             final_perception=[0.0] * 10, f=-1.0, generations=3, trials=9,
                             reached=True))


def test_put_get_list_delete_and_restart_loses_nothing(stack_factory):
    st = stack_factory(processes=("store",), workers=0)
    with Client(connect=st.endpoint, prefix=st.prefix) as dx:
        for i in range(20):
            reply = request(dx.session, dx.keys.store("put"), es_primitive(i), PutReply)
            assert reply.created
        again = request(dx.session, dx.keys.store("put"), es_primitive(3), PutReply)
        assert not again.created  # idempotent by id
        assert dx.store.get("test.7").data.goal[0] == 7.0
        assert len(dx.store.list(kind="es", table="t")) == 20
        assert dx.store.list(table="other") == []
        assert dx.store.delete("test.19") and not dx.store.delete("test.19")

        st.kill("store", signal.SIGKILL)
        st.start_store()
        st.wait_ready(timeout=30, workers=0)
        ids = sorted(p.id for p in dx.store.list())
        assert ids == sorted(f"test.{i}" for i in range(19))
        assert dx.store.get("test.5") == es_primitive(5).model_copy(
            update={"provenance": dx.store.get("test.5").provenance})


def test_concurrent_readers_during_writes(stack_factory):
    st = stack_factory(workers=0)
    errors: list[BaseException] = []
    seen: list[list[int]] = []

    def reader() -> None:
        counts: list[int] = []
        seen.append(counts)
        try:
            with Client(connect=st.endpoint, prefix=st.prefix) as c:
                for _ in range(30):
                    counts.append(len(c.store.list(kind="es")))
        except BaseException as exc:  # surfaced by the assertion below
            errors.append(exc)

    with Client(connect=st.endpoint, prefix=st.prefix) as dx:
        threads = [threading.Thread(target=reader) for _ in range(3)]
        for t in threads:
            t.start()
        for i in range(40):
            request(dx.session, dx.keys.store("put"), es_primitive(i), PutReply)
        for t in threads:
            t.join()
        assert not errors
        for counts in seen:  # every read succeeded and saw a consistent, growing table
            assert len(counts) == 30 and counts == sorted(counts) and counts[-1] <= 40
        assert len(dx.store.list()) == 40
