"""Finite numbers everywhere on the wire, and one bad stored row costs only itself.

A float field sent as NaN, infinity, 1e400 or a 400-digit integer is refused at decode naming
the field (the store keeps nothing, the orchestrator counts nothing); a row that no longer
validates, written straight into the store's SQLite file, is passed over by listings, lookups
and indexes, refused by id, and listed by `dexlab store verify`.
"""

from __future__ import annotations

import json
import sqlite3
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from bus import request
from client import Client, DexlabError
from dexlab.stack import Stack
from schemas.codec import WireError, decode
from schemas.errors import ErrorCode
from schemas.es import EsTrialResult
from schemas.es_lookup import EsLookupQuery
from schemas.null import NullJob
from schemas.store import Primitive, PutManyQuery
from schemas.trials import LeaseReply, LeaseRequest, TrialOutcome, TrialOutcomes
from schemas.versions import PRIMITIVE_VERSION
from services.store.db import PrimitiveDB
from services.store.verify import verify_store
from tests.conftest import free_port
from tests.test_store import es_primitive

HUGE = "1" + "0" * 400
"""A JSON integer no float holds: it parses to infinity as a float."""


def spelled(doc: dict[str, Any], path: tuple, number: str) -> bytes:
    """`doc` as JSON with the value at `path` spelled `number` (json.dumps cannot write
    1e400 or a 400-digit integer into a float's place)."""
    doc = json.loads(json.dumps(doc))
    node = doc
    for p in path[:-1]:
        node = node[p]
    node[path[-1]] = "@NUMBER@"
    return json.dumps(doc).replace('"@NUMBER@"', number).encode()


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory):
    """Router, orchestrator, store and recorder; no workers (the test plays one)."""
    st = Stack(data_dir=tmp_path_factory.mktemp("data"), endpoint=f"tcp/127.0.0.1:{free_port()}",
               services_in_process=True, workers=0, prefix="dexlab/finite").start()
    yield st
    st.stop()


@pytest.fixture
def dx(stack: Stack):
    with Client(connect=stack.endpoint, prefix=stack.prefix, timeout=5) as c:
        yield c


@pytest.mark.parametrize("number", [HUGE, f"-{HUGE}", "1e400", "-1E+400", "NaN", "Infinity"])
@pytest.mark.parametrize(("path", "field"), [
    (("data", "f"), "data.f"),
    (("data", "hand_config", 3), "data.hand_config.3"),
    (("data", "object", "size_mm", 1), "data.object.size_mm.1"),
    (("quality",), "quality"),
])
def test_a_non_finite_float_of_a_primitive_is_refused_naming_it(path, field, number):
    payload = spelled(es_primitive(0).model_dump(mode="json"), path, number)
    with pytest.raises(WireError) as err:
        decode(Primitive, payload)
    assert err.value.error.code == ErrorCode.INVALID
    assert err.value.error.field == field
    assert err.value.error.message.startswith(f"{field}: must be a finite number")


def test_a_non_finite_float_in_a_result_batch_is_refused_naming_it():
    result = EsTrialResult(perception=[0.0] * 10, true_perception=[0.0] * 10,
                           hand_config=[0.0] * 16, grasp_forces=[1.0] * 4)
    batch = TrialOutcomes(job_id="j-1", outcomes=[TrialOutcome(
        job_id="j-1", trial_id="t-1", worker_id="w", result=result)]).model_dump(mode="json")
    for number in (HUGE, "1e400"):
        with pytest.raises(WireError) as err:
            decode(TrialOutcomes, spelled(batch, ("outcomes", 0, "result", "perception", 4),
                                          number))
        assert err.value.error.field == "outcomes.0.result.perception.4"
    # a dict of floats and a float written as an integer are floats too
    settings = spelled({"primitives": [es_primitive(0).model_dump(mode="json")]},
                       ("primitives", 0, "data", "goal", 0), HUGE)
    with pytest.raises(WireError) as err:
        decode(PutManyQuery, settings)
    assert err.value.error.field == "primitives.0.data.goal.0"
    with pytest.raises(ValueError, match="finite number"):
        EsTrialResult(perception=[float("inf")], true_perception=[], hand_config=[],
                      grasp_forces=[])


def test_the_store_refuses_a_huge_float_over_the_bus_and_stores_nothing(dx: Client):
    doc = es_primitive(0).model_copy(update={"id": "finite.huge"}).model_dump(mode="json")
    for number in (HUGE, "1e400"):
        with pytest.raises(DexlabError) as err:
            dx.send_raw(dx.keys.store("put"), spelled(doc, ("data", "f"), number))
        assert err.value.error.code == ErrorCode.INVALID and err.value.error.field == "data.f"
        with pytest.raises(DexlabError) as err:
            dx.send_raw(dx.keys.store("put_many"),
                        spelled({"primitives": [doc]}, ("primitives", 0, "data", "f"), number))
        assert err.value.error.field == "primitives.0.data.f"
    with pytest.raises(DexlabError) as err:
        dx.store.get("finite.huge")
    assert err.value.error.code == ErrorCode.NOT_FOUND
    assert "finite.huge" not in {p.id for p in dx.store.list()}


def test_a_newer_primitive_with_fields_of_its_own_is_refused_naming_both_versions(dx: Client):
    doc = {**es_primitive(0).model_copy(update={"id": "finite.newer"}).model_dump(mode="json"),
           "schema_version": PRIMITIVE_VERSION + 1, "lineage": ["a"]}
    doc["data"] = {**doc["data"], "contact_map": [1, 2]}
    with pytest.raises(DexlabError) as err:
        dx.send_raw(dx.keys.store("put"), json.dumps(doc).encode())
    error = err.value.error
    assert error.field == "schema_version" and "unknown field" not in error.message
    assert f"data version {PRIMITIVE_VERSION + 1}" in error.message
    assert f"versions up to {PRIMITIVE_VERSION}" in error.message


def test_the_orchestrator_counts_no_batch_with_a_huge_float(dx: Client):
    job = dx.submit(NullJob(trials=2, width=2))
    ask = LeaseRequest(worker_id="finite-w", kinds=["null"], max_trials=2, wait_s=5)
    leases = request(dx.session, dx.keys.lease, ask, LeaseReply, timeout=10).leases
    assert sorted(lease.job_id for lease in leases) == [job.id, job.id]
    first, second = leases

    def batch(lease: Any, wall_s: str) -> bytes:
        outcome = TrialOutcome(job_id=job.id, trial_id=lease.trial_id, worker_id="finite-w",
                               attempt=lease.attempt, result={"kind": "null", "echo": 0})
        doc = TrialOutcomes(job_id=job.id, outcomes=[outcome]).model_dump(mode="json")
        return spelled(doc, ("outcomes", 0, "result", "wall_s"), wall_s)

    key = dx.keys.trial_results(job.id)
    dx.session.put(key, batch(first, HUGE))  # dropped: it would have been counted as a result
    dx.session.put(key, batch(first, "1e400"))
    dx.session.put(key, batch(second, "0.5"))  # the same key and session: it arrives after them
    deadline = time.monotonic() + 30
    while (status := job.status()).trials_done < 1:
        assert time.monotonic() < deadline, status
        time.sleep(0.05)
    assert (status.trials_done, status.trials_failed) == (1, 0)  # the first trial is still open
    dx.session.put(key, batch(first, "0.25"))
    assert job.wait(timeout=30).state == "done"
    assert (job.status().trials_done, job.status().trials_failed) == (2, 0)


def _damage(path: Path, primitive_id: str, table: str, body: str,
            version: int | None = PRIMITIVE_VERSION) -> None:
    """Write a row straight into a store's SQLite file, as an old bug or a bad disk would."""
    with sqlite3.connect(path, timeout=30) as c:
        c.execute("INSERT OR REPLACE INTO primitives (id, kind, tbl, job_id, quality, "
                  "created_at, body, version) VALUES (?,?,?,?,?,?,?,?)",
                  (primitive_id, "es", table, "j-test", None, 0.0, body, version))
    c.close()


def test_a_damaged_row_costs_only_its_own_id(stack: Stack, dx: Client):
    for i in range(4):
        dx.store.put_many([es_primitive(i, "dmg").model_copy(update={"id": f"dmg.{i}"})])
    bad = es_primitive(9, "dmg").model_copy(update={"id": "dmg.bad"}).model_dump(mode="json")
    bad["data"]["f"] = None  # what the store wrote for an infinite f before the guard
    path = stack.data_dir / "primitives.sqlite"
    _damage(path, "dmg.bad", "dmg", json.dumps(bad))
    _damage(path, "dmg.junk", "dmg", "{not json")

    assert sorted(p.id for p in dx.store.list(table="dmg")) == [f"dmg.{i}" for i in range(4)]
    assert {f"dmg.{i}" for i in range(4)} <= {p.id for p in dx.store.list()}
    assert len(dx.store.list(table="dmg", limit=4)) == 4  # damaged rows take no place
    answer = dx.store.lookup(EsLookupQuery(table="dmg", hand_config=[0.1] * 16,
                                           goal=[1, 0, 0, 0, 0, 0]))
    assert {n.primitive_id for n in answer.neighbours} <= {f"dmg.{i}" for i in range(4)}
    for primitive_id, reason in (("dmg.bad", "data.es.f"), ("dmg.junk", "JSON")):
        with pytest.raises(DexlabError) as err:
            dx.store.get(primitive_id)
        assert err.value.error.code == ErrorCode.INVALID and err.value.error.field == "id"
        assert repr(primitive_id) in err.value.error.message
        assert reason in err.value.error.message
    with pytest.raises(DexlabError) as err:
        dx.store.lookup({"method": "es_combine", "primitive_ids": ["dmg.0", "dmg.bad"],
                         "scales": [0.5, 0.5]})
    assert "'dmg.bad'" in err.value.error.message
    assert dx.store.get("dmg.2").id == "dmg.2"

    report = verify_store(path)
    assert {d["id"]: d["reason"].split(":")[0] for d in report["damaged"]} == {
        "dmg.bad": "data.es.f", "dmg.junk": "payload"}
    out = subprocess.run([sys.executable, "-m", "dexlab", "store", "verify", "--data",
                          str(stack.data_dir), "--json"], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 1, out.stderr
    assert json.loads(out.stdout) == report  # one JSON document
    assert dx.store.delete("dmg.bad") and dx.store.delete("dmg.junk")
    out = subprocess.run([sys.executable, "-m", "dexlab", "store", "verify", "--data",
                          str(stack.data_dir)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.splitlines()[-1].endswith("0 damaged, 0 of a newer data version")


def test_a_damaged_old_row_is_left_as_it_is_and_the_rest_migrate(tmp_path: Path):
    path = tmp_path / "primitives.sqlite"
    PrimitiveDB(path).close()
    good = es_primitive(1).model_copy(update={"id": "old.good"}).model_dump(mode="json")
    del good["schema_version"]  # as data version 1 wrote it
    _damage(path, "old.good", "t", json.dumps(good), version=None)
    _damage(path, "old.bad", "t", json.dumps({"id": "old.bad", "data": {"kind": "es"}}),
            version=None)
    db = PrimitiveDB(path)
    assert [p.id for p in db.list()] == ["old.good"] and len(db.es_index("t")) == 1
    with pytest.raises(ValueError, match=r"'old\.bad' is stored damaged"):
        db.get("old.bad")
    db.close()
    backup = tmp_path / "primitives.sqlite.v1.bak"
    before = backup.read_bytes()
    PrimitiveDB(path).close()  # nothing left to migrate: the copy of the old file stays
    assert backup.read_bytes() == before
    assert [d["id"] for d in verify_store(path)["damaged"]] == ["old.bad"]
