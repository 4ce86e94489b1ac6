"""The orchestrator's SQLite state: parted checkpoints and commit hooks, on a real file."""

from __future__ import annotations

from pathlib import Path

import pytest

from orchestrator.jobdb import JobDB, Writes, dumps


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


def test_a_gathered_write_lands_whole_in_order_with_later_fields_winning(db: JobDB) -> None:
    """`Writes` of one commit over two jobs: trials inserted before their leases and outcomes,
    logs cleared before their new values, two updates of one row merged (the later wins), and
    values JSON cannot spell plainly (infinity) read back as written."""
    with db.transaction() as c:
        db.insert_job(c, "j2", "es_table", "t", {"kind": "es_table"}, "running")
        db.append_logs(c, "j1", {0: [1.0, 2.0]}, full=True)
    w = Writes(trials=[("j1", "t1", "null", '{"kind":"null"}', 1, None),
                       ("j2", "t2", "null", '{"kind":"null"}', 1, "g")],
               leases=[(1, "w1", "j1", "t1")], concluded=[("done", "w1", None, "j1", "t1")],
               parts=[("j1", 0, dumps({"f": float("-inf")})), ("j2", 0, dumps({"n": 2}))],
               cleared=["j1"], logs=[("j1", 0, 0, dumps(3.0)), ("j2", 0, 0, dumps(4.0))])
    w.update("j1", checkpoint={"head": 1}, trials_done=1, event_seq=3)
    w.update("j2", checkpoint={"head": 2}, trials_done=0)
    w.update("j1", state="failed", event_seq=4)
    with db.transaction() as c:
        db.write(c, w)
    j1, j2 = db.job("j1"), db.job("j2")
    assert (j1.state, j1.trials_done, j1.event_seq, j2.state) == ("failed", 1, 4, "running")
    assert db.checkpoint(j1) == {"head": 1, "parts": [{"f": float("-inf"), "log": [3.0]}]}
    assert db.checkpoint(j2) == {"head": 2, "parts": [{"n": 2, "log": [4.0]}]}
    (t1,) = db.trials("j1")
    assert (t1.state, t1.attempts, t1.worker_id) == ("done", 1, "w1")
    assert [(t.state, t.group) for t in db.trials("j2")] == [("pending", "g")]
