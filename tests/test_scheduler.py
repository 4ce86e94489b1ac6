"""Lease bookkeeping: fair shares across jobs, kinds, expiry and dead workers."""

from __future__ import annotations

from orchestrator.scheduler import Scheduler


def test_leases_alternate_between_jobs_whatever_their_sizes():
    s = Scheduler()
    for i in range(10):
        s.add("big", f"b{i}", "es_trial")
    for i in range(3):
        s.add("small", f"s{i}", "es_trial")
    order = [s.lease("w", {"es_trial"}, 0.0)[0] for _ in range(6)]
    assert order.count("big") == order.count("small") == 3


def test_kinds_filter_and_attempts_count_up():
    s = Scheduler()
    s.add("j", "a", "dmp_exec")
    s.add("j", "b", "es_trial")
    assert s.lease("w", {"es_trial"}, 0.0) == ("j", "b")
    assert s.lease("w", {"es_trial"}, 0.0) is None
    key = s.lease("w", {"dmp_exec"}, 0.0, attempts=lambda key: 2)
    assert key == ("j", "a") and s.holder(key).attempt == 3


def test_expired_and_dead_workers_leases_go_back_to_the_front():
    s = Scheduler()
    for t in ("t1", "t2", "t3"):
        s.add("j", t, "k")
    s.lease("w1", {"k"}, 0.0, lambda job: 5.0)
    s.lease("w2", {"k"}, 0.0, lambda job: 50.0)
    assert s.expire(now=10.0) == [("j", "t1")]
    assert s.release_worker("w2") == [("j", "t2")]
    assert s.pending("j") == 3 and s.leased("j") == 0
    assert s.lease("w3", {"k"}, 11.0)[1] == "t2"  # re-issues come before new work
    s.complete(("j", "t2"))
    s.remove_job("j")
    assert s.lease("w3", {"k"}, 11.0) is None and s.queued_total() == 0
