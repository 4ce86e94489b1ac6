"""A data directory written by release bcf9a82 (data version 1, tests/data/v1, made by
tests/data/make_v1_fixture.py with that release's code) opens with this one: its running jobs
resume from their checkpoints, its primitives answer lookups, its recordings read, and a
checkpoint from a newer Dexlab is refused with the reason, nothing deleted."""

from __future__ import annotations

import json
import shutil
import sqlite3
from pathlib import Path

from client import Client
from schemas.dmp import DmpRolloutQuery
from schemas.es import EsLookupQuery
from schemas.versions import CHECKPOINT_VERSION, PRIMITIVE_VERSION
from services.recorder import segments, summarize_job
from tests.test_faults import until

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


def test_a_release_1_data_directory_resumes_answers_and_reads(stack_factory, tmp_path):
    data = _data_dir(tmp_path)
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
        assert newer.state == "failed" and "data version 3" in newer.error
        assert "upgrade Dexlab" in newer.error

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
    assert parts and all("history" not in p for p in parts) and logs > 0  # rewritten as v2
    # the novelty run goes on with the shape rule it started with (I1 at 0.05, no signature)
    assert (novelty_spec["match_measure"], novelty_spec["match_signature"],
            novelty_spec["match_threshold"]) == ("i1", False, 0.05)
    assert (data / "primitives.sqlite.v1.bak").exists()
    som_job = next(p.provenance.job_id for p in ids.values() if p.kind == "som")
    summary = summarize_job(segments(som_job, data / "records"))
    assert summary["final_state"] == "done" and summary["messages"] > 0
    assert {f["data_version"] for f in summary["files"]} == {1}
