"""A data directory written by release bcf9a82 (data version 1, tests/data/v1, made by
tests/data/make_v1_fixture.py with that release's code) opens with this one: its running jobs
resume from their checkpoints, its primitives answer lookups, its recordings read, and a
job from a newer Dexlab is refused with the reason, its rows left byte for byte as they were
(still running, so that Dexlab resumes it)."""

from __future__ import annotations

import json
import shutil
import sqlite3
import time
from pathlib import Path

import pytest

from client import Client, DexlabError
from orchestrator.jobdb import JobDB
from schemas.dmp import DmpRolloutQuery
from schemas.errors import ErrorCode
from schemas.es_lookup import EsLookupQuery
from schemas.null import NullJob
from schemas.versions import CHECKPOINT_VERSION, PRIMITIVE_VERSION
from services.recorder_files import summarize_job
from services.segments import segments
from tests.test_faults import until
from tests.test_store import es_primitive

FIXTURE = Path(__file__).parent / "data" / "v1"
TABLE_JOB, NOVELTY_JOB = "j-33056c97bad6", "j-4d9983c48d46"
NEWER_JOB = "j-fromthefuture"


def _data_dir(tmp_path: Path) -> Path:
    data = tmp_path / "data"
    shutil.copytree(FIXTURE, data)
    with sqlite3.connect(data / "orchestrator.sqlite") as c:  # as if a newer Dexlab wrote one
        c.execute("ALTER TABLE jobs ADD COLUMN checkpoint_version INTEGER")
        cols = [r[1] for r in c.execute("PRAGMA table_info(jobs)") if r[1] != "id"]
        c.execute(f"INSERT INTO jobs (id, {', '.join(cols)}) SELECT ?, {', '.join(cols)} FROM "
                  "jobs WHERE id=?", (NEWER_JOB, NOVELTY_JOB))
        c.execute("UPDATE jobs SET checkpoint_version=? WHERE id=?",
                  (CHECKPOINT_VERSION + 1, NEWER_JOB))
    return data


JOB_TABLES = {"jobs": "id", "trials": "job_id", "checkpoint_parts": "job_id",
              "checkpoint_logs": "job_id", "outbox": "job_id"}


def job_rows(path: Path, job_id: str) -> dict[str, list[tuple]]:
    """Every row of a job in an orchestrator's file, as stored, table by table (none in a
    table an older file does not have yet)."""
    with sqlite3.connect(path) as c:
        have = {t for (t,) in c.execute("SELECT name FROM sqlite_master WHERE type='table'")}
        rows = {t: c.execute(f"SELECT * FROM {t} WHERE {col}=? ORDER BY 1, 2, 3", (job_id,))
                .fetchall() if t in have else [] for t, col in JOB_TABLES.items()}
    c.close()
    return rows


def test_a_release_1_data_directory_resumes_answers_and_reads(stack_factory, tmp_path):
    data = _data_dir(tmp_path)
    newer_rows = job_rows(data / "orchestrator.sqlite", NEWER_JOB)
    st = stack_factory(workers=0, start=False)  # no worker yet: the counts read are the file's
    assert st.data_dir == data
    st.start()
    with Client(connect=st.endpoint, prefix=st.prefix, timeout=10) as dx:
        table, novelty = dx.job(TABLE_JOB), dx.job(NOVELTY_JOB)
        before = {TABLE_JOB: table.status().trials_done, NOVELTY_JOB: novelty.status().trials_done}
        assert before == {TABLE_JOB: 238, NOVELTY_JOB: 6}
        for _ in range(2):
            st.start_worker()
        until(lambda: table.status().trials_done >= before[TABLE_JOB] + 30
              and novelty.status().trials_done > before[NOVELTY_JOB], 90,
              "both interrupted jobs resumed")
        for job in (table, novelty):
            status = job.status()
            assert status.state == "running" and status.error is None, status
        newer = dx.job(NEWER_JOB).status()
        assert newer.state == "refused_newer" and "upgrade Dexlab" in newer.error
        assert f"data version {CHECKPOINT_VERSION + 1}" in newer.error
        assert f"versions up to {CHECKPOINT_VERSION}" in newer.error

        ids = {p.id: p for p in dx.store.list()}
        assert {p.kind for p in ids.values()} == {"som", "dmp", "es"}
        assert all(p.schema_version == PRIMITIVE_VERSION for p in ids.values())
        entry = next(p for p in ids.values() if p.kind == "es")
        answer = dx.store.lookup(EsLookupQuery(table="v1", hand_config=entry.data.hand_config,
                                               goal=entry.data.goal))
        assert answer.neighbours and answer.neighbours[0].primitive_id == entry.id
        assert answer.command == entry.data.command
        dmp = next(p for p in ids.values() if p.kind == "dmp")
        rollout = dx.store.lookup(DmpRolloutQuery(primitive_id=dmp.id, n_samples=20))
        assert len(rollout.times_s) == 20
        table.cancel()
        novelty.cancel()

    with sqlite3.connect(data / "orchestrator.sqlite") as c:
        versions = dict(c.execute("SELECT id, checkpoint_version FROM jobs").fetchall())
        parts = [json.loads(s) for (s,) in c.execute(
            "SELECT state FROM checkpoint_parts WHERE job_id=?", (TABLE_JOB,))]
        logs = c.execute("SELECT COUNT(*) FROM checkpoint_logs WHERE job_id=?",
                         (TABLE_JOB,)).fetchone()[0]
        newer_state = c.execute("SELECT checkpoint FROM jobs WHERE id=?",
                                (NEWER_JOB,)).fetchone()[0]
        novelty_spec = json.loads(c.execute("SELECT spec FROM jobs WHERE id=?",
                                            (NOVELTY_JOB,)).fetchone()[0])
    assert versions[TABLE_JOB] == versions[NOVELTY_JOB] == CHECKPOINT_VERSION
    assert versions[NEWER_JOB] == CHECKPOINT_VERSION + 1 and newer_state  # nothing deleted
    assert job_rows(data / "orchestrator.sqlite", NEWER_JOB) == newer_rows  # nothing changed
    assert parts and all("history" not in p for p in parts) and logs > 0  # rewritten as v2
    # the novelty run goes on with the shape rule it started with (I1 at 0.05, no signature)
    assert (novelty_spec["match_measure"], novelty_spec["match_signature"],
            novelty_spec["match_threshold"]) == ("i1", False, 0.05)
    assert (data / "primitives.sqlite.v1.bak").exists()
    som_job = next(p.provenance.job_id for p in ids.values() if p.kind == "som")
    summary = summarize_job(segments(som_job, data / "records"))
    assert summary["final_state"] == "done" and summary["messages"] > 0
    assert {f["data_version"] for f in summary["files"]} == {1}


def _newer_job(path: Path) -> None:
    """An orchestrator file as a newer Dexlab leaves it: a running null job whose checkpoint
    is of the next data version (with a spec field, parts, logs, a pending trial and an
    unsent primitive of that version), and a finished job of this one with one unsent."""
    db = JobDB(path)
    spec = {**NullJob(trials=5).model_dump(mode="json"), "pace": "steady"}
    primitive = {"id": "j-newer.p0", "table": "t", "quality": None, "schema_version": 9,
                 "provenance": {"job_id": "j-newer", "job_kind": "null", "created_at": 1.0},
                 "data": {"kind": "hologram"}}
    with db.transaction() as c:
        db.insert_job(c, "j-newer", "null", "from the future", spec, "running")
        db.update_job(c, "j-newer", checkpoint={"asked": 2, "told": 1, "horizon": [1]},
                      checkpoint_version=CHECKPOINT_VERSION + 1, trials_done=1,
                      progress={"done": 1, "total": 5, "unit": "trials", "eta_s": 4.0})
        db.insert_trials(c, [("j-newer", "t1", "null", '{"kind": "null", "seed": 1}', 1, None)])
        db.put_parts(c, "j-newer", {0: {"lane": 1}})
        db.append_logs(c, "j-newer", {0: [1.5, 2.5]}, full=True)
        db.add_outbox(c, "j-newer.p0", "j-newer", json.dumps(primitive))
        db.insert_job(c, "j-done", "null", "", NullJob(trials=1).model_dump(mode="json"), "done")
        sent = es_primitive(0).model_copy(update={"id": "j-done.p0"})
        db.add_outbox(c, "j-done.p0", "j-done", sent.model_dump_json())
    db.close()


def test_a_job_of_a_newer_version_is_refused_naming_both_and_left_byte_for_byte(
        stack_factory, tmp_path):
    path = tmp_path / "data" / "orchestrator.sqlite"
    _newer_job(path)
    before = job_rows(path, "j-newer")
    st = stack_factory(processes=("orchestrator",), workers=0)
    with Client(connect=st.endpoint, prefix=st.prefix, timeout=10) as dx:
        deadline = time.monotonic() + 30  # the unsent primitive of this version goes out
        while "j-done.p0" not in {p.id for p in dx.store.list()}:
            assert time.monotonic() < deadline, "the outbox of a current job was not sent"
            time.sleep(0.1)
        assert {p.id for p in dx.store.list()} == {"j-done.p0"}  # the newer one stays put
        status = dx.job("j-newer").status()
        assert status.state == "refused_newer" and status.trials_done == 1
        for part in (f"data version {CHECKPOINT_VERSION + 1}",
                     f"versions up to {CHECKPOINT_VERSION}", "j-newer", "upgrade Dexlab"):
            assert part in status.error
        listed = {s.job_id: s.state for s in dx.jobs()}
        assert listed == {"j-newer": "refused_newer", "j-done": "done"}
        assert [s.job_id for s in dx.jobs(state="refused_newer")] == ["j-newer"]
        assert dx.jobs(state="running") == []
        with pytest.raises(DexlabError) as err:
            dx.job("j-newer").cancel()
        assert err.value.code == ErrorCode.INVALID and "that Dexlab" in err.value.error.message
        job = dx.submit(NullJob(trials=1))  # this Dexlab's jobs go on beside it
        assert job.status().state == "running"
    st.stop()
    assert job_rows(path, "j-newer") == before
    log = (tmp_path / "data" / "logs" / "orchestrator.log").read_text()
    assert "not running job j-newer" in log and f"up to {CHECKPOINT_VERSION}" in log
