"""Each data-version step, alone: older checkpoints and primitives migrate, newer ones are
refused with a clear error (the upgrade test runs a whole data directory of release 1)."""

from __future__ import annotations

import json
import shutil
import sqlite3
from pathlib import Path

import pytest

from orchestrator.jobdb import JobDB
from orchestrator.learners.es import EsTableLearner
from orchestrator.migrations import migrate_checkpoint, migrate_spec, unversioned_version
from schemas.codec import WireError, decode
from schemas.es import EsGoal, EsPrimitiveData, EsTableJob, ObjectSpec, OptimizerSpec, WarmStart
from schemas.store import Primitive, Provenance, PutManyQuery
from schemas.versions import CHECKPOINT_VERSION, PRIMITIVE_VERSION, NewerDataError
from services.store.db import PrimitiveDB
from services.store.migrations import migrate_primitive
from tests.test_es_learner import linear_stand_in_hand

TABLE = EsTableJob(objects=[ObjectSpec()], goals=[EsGoal(pose=(20, 0, 0, 0, 0, 0)),
                                                  EsGoal(pose=(0, 20, 0, 0, 0, 0))],
                   optimizer=OptimizerSpec(max_generations=50), warm_start=WarmStart())


def _table_learner_midway() -> EsTableLearner:
    learner = EsTableLearner.create(TABLE, {})
    for _ in range(6):
        for a in learner.ask():
            learner.tell(a.key, linear_stand_in_hand(a.request))
    return learner


def _asks(learner) -> list[str]:
    return [a.request.model_dump_json() for a in learner.ask()]


def test_an_es_checkpoint_of_every_older_layout_resumes_where_it_stopped() -> None:
    learner = _table_learner_midway()
    current = json.loads(json.dumps(learner.state()))
    assert all(p["log"] for p in current["parts"])
    v1 = {"parts": [{**{k: v for k, v in p.items() if k != "log"}, "history": p["log"]}
                    for p in current["parts"]]}  # release bcf9a82: history inside the part
    v0 = {"entries": v1["parts"]}  # before it: the learner's list was `entries`
    assert unversioned_version("es_table", v0) == 0 and unversioned_version("es_table", v1) == 1
    expected = _asks(EsTableLearner.from_state(TABLE, current))
    for old, version in ((v0, None), (v1, None), (v0, 0), (v1, 1)):
        migrated = migrate_checkpoint("es_table", old, version)
        assert migrated == current
        assert _asks(EsTableLearner.from_state(TABLE, migrated)) == expected


def test_a_v0_novelty_shape_gains_twins_and_explores_every_face() -> None:
    shape = {"key": "shape-0", "name": "block", "vertices_px": [[0, 0], [4, 0], [4, 2], [0, 2]],
             "hu": [0.1] * 7, "face_novelty": [1.0] * 4, "pushed": [0], "primitives": [],
             "trials": 1, "bored": False}
    state = {"shapes": [shape], "log": []}
    assert unversioned_version("novelty_explore", state) == 0
    migrated = migrate_checkpoint("novelty_explore", state, None)
    assert migrated["shapes"][0]["twins"] == [0, 1, 2, 3]
    later = {"twins", "stored_id", "met", "unpushed"}  # v3: none from the store, all met
    assert {k: migrated["shapes"][0][k] for k in later - {"twins"}} == {
        "stored_id": None, "met": True, "unpushed": None}
    assert {k: v for k, v in migrated["shapes"][0].items() if k not in later} == shape


def test_a_newer_checkpoint_is_refused_naming_both_versions() -> None:
    with pytest.raises(NewerDataError) as err:
        migrate_checkpoint("es_table", {"parts": []}, CHECKPOINT_VERSION + 1)
    message = str(err.value)
    assert f"version {CHECKPOINT_VERSION + 1}" in message and "upgrade Dexlab" in message
    assert "nothing was changed or deleted" in message


def _es_primitive(f: float, reached: bool, threshold: float) -> dict:
    data = EsPrimitiveData(table="t", object=ObjectSpec(), hand_config=[0.0] * 16,
                           goal=[20, 0, 0, 0, 0, 0], command=[0.0] * 6,
                           final_perception=[0.0] * 6, f=f, generations=10, trials=30,
                           reached=reached)
    prov = Provenance(job_id="j", job_kind="es_table", created_at=1.0,
                      settings={"optimizer": {"threshold": threshold}})
    body = Primitive(id="j.e0", table="t", provenance=prov, data=data).model_dump(mode="json")
    del body["schema_version"]  # release 1 wrote none
    return body


def test_a_v1_es_entry_reached_is_its_stored_f_against_the_threshold() -> None:
    over = migrate_primitive(_es_primitive(-38.8, True, -25.0), None)  # the case
    assert over["data"]["reached"] is False and over["schema_version"] == PRIMITIVE_VERSION
    met = migrate_primitive(_es_primitive(-20.0, False, -25.0), 1)
    assert met["data"]["reached"] is True
    assert Primitive.model_validate(over).data.reached is False


def test_the_store_upgrades_an_old_file_keeps_a_copy_and_refuses_newer_rows(
        tmp_path: Path) -> None:
    path = tmp_path / "primitives.sqlite"
    with sqlite3.connect(path) as c:  # release 1's table, without the version column
        c.executescript("CREATE TABLE primitives (id TEXT PRIMARY KEY, kind TEXT NOT NULL, "
                        "tbl TEXT NOT NULL, job_id TEXT NOT NULL, quality REAL, "
                        "created_at REAL NOT NULL, body TEXT NOT NULL);")
        body = _es_primitive(-38.8, True, -25.0)
        c.execute("INSERT INTO primitives VALUES (?,?,?,?,?,?,?)",
                  ("j.e0", "es", "t", "j", -38.8, 1.0, json.dumps(body)))
    db = PrimitiveDB(path)
    got = db.get("j.e0")
    assert got is not None and got.data.reached is False
    assert got.schema_version == PRIMITIVE_VERSION
    assert len(db.es_index("t")) == 1
    assert (tmp_path / "primitives.sqlite.v1.bak").exists()
    with sqlite3.connect(tmp_path / "primitives.sqlite.v1.bak") as c:
        (old,) = c.execute("SELECT body FROM primitives").fetchone()
    assert json.loads(old) == body  # the copy holds the file as release 1 left it
    with db._wlock:  # a row a newer Dexlab wrote (the test plays that Dexlab)
        db._write.execute("UPDATE primitives SET version=? WHERE id='j.e0'",
                          (PRIMITIVE_VERSION + 1,))
    db.close()
    db = PrimitiveDB(path)
    with pytest.raises(NewerDataError, match="upgrade Dexlab"):
        db.get("j.e0")
    assert db.list() == [] and len(db.es_index("t")) == 0
    db.close()
    with sqlite3.connect(path) as c:
        assert c.execute("SELECT COUNT(*) FROM primitives").fetchone() == (1,)  # kept


def test_a_primitive_claiming_a_newer_version_is_refused_at_the_wire() -> None:
    body = {**_es_primitive(-20.0, True, -25.0), "schema_version": PRIMITIVE_VERSION + 1}
    with pytest.raises(ValueError, match="schema_version") as err:
        Primitive.model_validate(body)
    assert "upgrade Dexlab" in str(err.value)
    # with fields of its own layout too, it is the version that is named, not a field
    body = {**body, "lineage": [], "data": {**body["data"], "contact_map": [1.0]}}
    with pytest.raises(WireError) as wire:
        decode(PutManyQuery, json.dumps({"primitives": [body]}).encode())
    assert wire.value.error.field == "primitives.0.schema_version"
    assert wire.value.error.message == (
        f"primitives.0.schema_version: this primitive was written with data version "
        f"{PRIMITIVE_VERSION + 1}; this Dexlab reads versions up to {PRIMITIVE_VERSION}: "
        "upgrade Dexlab to use it (nothing was changed or deleted)")


def test_the_job_database_of_release_1_opens_with_unrecorded_versions(tmp_path: Path) -> None:
    path = tmp_path / "orchestrator.sqlite"
    shutil.copy(Path(__file__).parent / "data" / "v1" / "orchestrator.sqlite", path)
    db = JobDB(path)
    rows = db.jobs(limit=100)
    assert len(rows) == 5 and all(r.checkpoint_version is None for r in rows)
    table = next(r for r in rows if r.kind == "es_table" and r.state == "running")
    state = db.checkpoint(table)
    assert unversioned_version("es_table", state) == 1
    assert all("history" in p and "log" not in p for p in state["parts"])
    pending = db.trials(table.id, state="pending")  # its trials gained a group column, empty
    assert pending and all(t.group is None for t in pending)
    db.close()


def test_a_v1_novelty_spec_keeps_the_shape_rule_it_started_with() -> None:
    spec = {"kind": "novelty_explore", "som_id": "s", "match_threshold": 0.05}
    migrated = migrate_spec("novelty_explore", spec, None)
    assert migrated == {**spec, "match_measure": "i1", "match_signature": False,
                        "memory": "fresh"}  # v3: it began with an empty memory
    assert migrate_spec("novelty_explore", migrated, CHECKPOINT_VERSION) == migrated
    assert migrate_spec("es_table", {"kind": "es_table"}, 1) == {"kind": "es_table"}


def test_a_recording_says_its_version_and_a_newer_one_is_refused(tmp_path: Path) -> None:
    from mcap.writer import Writer

    from schemas.versions import RECORDING_VERSION
    from services.recorder_files import summarize

    def write(path: Path, meta: dict[str, str]) -> Path:
        with path.open("wb") as f:
            w = Writer(f)
            w.start()
            sid = w.register_schema("x", "jsonschema", b"{}")
            cid = w.register_channel("/jobs/event", "json", sid, metadata=meta)
            w.add_message(cid, log_time=1, publish_time=1, data=b"{}")
            w.finish()
        return path

    old = summarize(write(tmp_path / "old.mcap", {"job_id": "j"}))
    assert old["data_version"] == 1
    now = summarize(write(tmp_path / "now.mcap", {"schema_version": str(RECORDING_VERSION)}))
    assert now["data_version"] == RECORDING_VERSION
    with pytest.raises(NewerDataError, match=r"recording newer\.mcap"):
        summarize(write(tmp_path / "newer.mcap", {"schema_version": str(RECORDING_VERSION + 1)}))
