"""The orchestrator's SQLite state: parted checkpoints and commit hooks, on a real file."""

from __future__ import annotations

from pathlib import Path

import pytest

from orchestrator.jobdb import JobDB


@pytest.fixture
def db(tmp_path: Path) -> JobDB:
    db = JobDB(tmp_path / "orchestrator.sqlite")
    with db.transaction() as c:
        db.insert_job(c, "j1", "es_table", "t", {"kind": "es_table"}, "running")
    yield db
    db.close()


def test_parts_replace_by_index_and_reassemble_in_order(db: JobDB) -> None:
    with db.transaction() as c:
        db.put_parts(c, "j1", {1: {"n": 1}, 0: {"n": 0}, 2: {"n": 2}})
        db.update_job(c, "j1", checkpoint={"head": True})
    with db.transaction() as c:
        db.put_parts(c, "j1", {1: {"n": 11}})
    assert db.checkpoint(db.job("j1")) == {"head": True,
                                           "parts": [{"n": 0}, {"n": 11}, {"n": 2}]}


def test_logs_append_per_part_and_a_full_write_replaces_them(db: JobDB) -> None:
    with db.transaction() as c:
        db.put_parts(c, "j1", {0: {"n": 0}, 1: {"n": 1}})
        db.append_logs(c, "j1", {0: [1.0, 2.0]}, full=True)
    with db.transaction() as c:
        db.append_logs(c, "j1", {0: [3.0], 1: [-1.0]}, full=False)
    assert db.checkpoint(db.job("j1"))["parts"] == [{"n": 0, "log": [1.0, 2.0, 3.0]},
                                                    {"n": 1, "log": [-1.0]}]
    with db.transaction() as c:
        db.append_logs(c, "j1", {1: [5.0]}, full=True)
    assert db.checkpoint(db.job("j1"))["parts"] == [{"n": 0}, {"n": 1, "log": [5.0]}]


def test_a_part_log_appends_after_its_own_last_value_not_another_jobs(db: JobDB) -> None:
    with db.transaction() as c:
        db.insert_job(c, "j2", "es_table", "t", {"kind": "es_table"}, "running")
        db.put_parts(c, "j1", {0: {"n": 0}})
        db.put_parts(c, "j2", {0: {"n": 0}})
        db.append_logs(c, "j1", {0: [1.0, 2.0, 3.0]}, full=True)
    for value in (7.0, 8.0):  # j2's part 0 grows from its own end while j1's holds three
        with db.transaction() as c:
            db.append_logs(c, "j2", {0: [value], 5: []}, full=False)
    with db.transaction() as c:
        db.append_logs(c, "j1", {0: [4.0]}, full=False)
    assert db.checkpoint(db.job("j1"))["parts"] == [{"n": 0, "log": [1.0, 2.0, 3.0, 4.0]}]
    assert db.checkpoint(db.job("j2"))["parts"] == [{"n": 0, "log": [7.0, 8.0]}]


def test_a_learner_without_parts_keeps_its_row_state(db: JobDB) -> None:
    with db.transaction() as c:
        db.update_job(c, "j1", checkpoint={"whole": [1, 2]})
    assert db.checkpoint(db.job("j1")) == {"whole": [1, 2]}


def test_after_commit_runs_on_commit_only_and_a_rollback_keeps_the_old_parts(db: JobDB) -> None:
    ran: list[str] = []
    with db.transaction() as c:
        db.put_parts(c, "j1", {0: {"v": "old"}})
        db.after_commit(lambda: ran.append("first"))
    assert ran == ["first"]
    with pytest.raises(RuntimeError), db.transaction() as c:
        db.put_parts(c, "j1", {0: {"v": "new"}})
        db.after_commit(lambda: ran.append("rolled back"))
        raise RuntimeError("the write failed")
    with db.transaction():
        pass
    assert ran == ["first"]
    assert db.checkpoint(db.job("j1"))["parts"] == [{"v": "old"}]
