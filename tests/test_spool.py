"""A worker's spool of recording batches: bounded in batches and bytes (the oldest dropped and
counted), emptied by acknowledgements, and put again per recorder shard."""

from __future__ import annotations

from bus.shards import Shard
from workers.spool import Spool, recorder_shard


def names(due: list[tuple[str, str, bytes]]) -> list[str]:
    return [name for name, _job, _body in due]


def test_beyond_its_bounds_the_spool_drops_the_oldest_batches_and_counts_them():
    spool = Spool(max_batches=3, max_bytes=100)
    for i in range(5):
        spool.add(f"b{i}", "j-1", b"x" * 10, now=0.0)
    assert len(spool) == 3 and spool.bytes == 30 and spool.dropped == 2
    assert names(spool.due([Shard()], now=1.0)) == ["b2", "b3", "b4"]
    spool.add("big", "j-1", b"y" * 81, now=2.0)  # 111 bytes: the two oldest make room
    assert names(spool.due([Shard()], now=3.0)) == ["b4", "big"]
    assert spool.bytes == 91 and spool.dropped == 4
    spool.add("huge", "j-1", b"z" * 101, now=4.0)  # over the byte bound alone: not kept
    assert len(spool) == 2 and spool.bytes == 91 and spool.dropped == 5
    assert spool.ack(["b4", "b0", "never-sent"]) == 1  # b0 was dropped long ago
    assert names(spool.due([Shard()], now=5.0)) == ["big"] and spool.acked == 1
    assert spool.ack(["big"]) == 1 and len(spool) == 0 and spool.bytes == 0


def test_batches_are_due_again_per_recorder_shard_and_after_their_resend_interval():
    spool = Spool()
    jobs = [f"j-{i}" for i in range(8)]
    for job in jobs:
        spool.add(f"b-{job}", job, b"{}", now=0.0)
    zero, one = Shard(0, 2), Shard(1, 2)
    assert names(spool.due([], now=1.0)) == []  # no recorder is up: nothing is put again
    owned = names(spool.due([one], now=1.0))
    assert owned == [f"b-{j}" for j in jobs if one.owns(j)] and owned
    assert names(spool.due([zero, one], older_than_s=10.0, now=10.5)) == [
        f"b-{j}" for j in jobs if zero.owns(j)]  # shard 1's were put again at 1.0
    assert names(spool.due([zero, one], older_than_s=10.0, now=11.0)) == owned
    assert len(spool) == len(jobs)  # put again, still kept until acknowledged


def test_a_recorder_token_names_the_shard_it_writes():
    assert recorder_shard("dexlab/v1/services/recorder/1of2-0a1b2c3d") == Shard(1, 2)
    assert recorder_shard("dexlab/v1/services/recorder/0of1-0a1b2c3d") == Shard()
    assert recorder_shard("dexlab/v1/services/recorder/legacy") == Shard()  # owns every job
    assert recorder_shard("dexlab/v1/services/recorder/3of2-0a1b2c3d") == Shard()


def test_a_batch_put_again_max_resends_times_unacknowledged_is_dropped_and_counted():
    spool = Spool(max_resends=2)
    spool.add("b", "j-1", b"{}", now=0.0)
    assert names(spool.due([Shard()], now=1.0)) == ["b"]
    assert names(spool.due([Shard()], now=2.0)) == ["b"]
    assert names(spool.due([Shard()], now=3.0)) == [] and spool.dropped == 1
    assert len(spool) == 0 and spool.bytes == 0


def test_only_a_recorders_word_on_this_workers_own_key_empties_its_spool(bus):
    """An acknowledgement put on a wildcard (`recorder/acks/*`) names no worker: ignored."""
    import time

    from schemas.codec import encode
    from schemas.keys import Keys
    from schemas.trials import RecordingAcks
    from workers.spool import Redelivery

    keys = Keys("dexlab/spool")
    worker, other = bus
    spool = Spool()
    redelivery = Redelivery(worker, keys, "w-1", spool).start()
    try:
        for name in ("ready", "b0", "b1"):
            spool.add(name, "j-1", b"{}")
        deadline = time.monotonic() + 30
        while spool.acked < 1 and time.monotonic() < deadline:  # until the router routes to
            other.put(keys.recording_acks("w-1"), encode(RecordingAcks(batches=["ready"])))
            time.sleep(0.05)  # the worker's subscriber (declared asynchronously)
        assert spool.acked == 1
        acks = encode(RecordingAcks(batches=["b0", "b1"]))
        other.put(keys.recording_acks("*"), acks)
        other.put(keys.recording_acks("w-2"), acks)  # another worker's
        other.put(keys.recording_acks("w-1"), encode(RecordingAcks(batches=["b1"])))
        while spool.acked < 2 and time.monotonic() < deadline:  # in order on one link
            time.sleep(0.02)
        assert spool.acked == 2 and names(spool.due([Shard()])) == ["b0"]
    finally:
        redelivery.close()
