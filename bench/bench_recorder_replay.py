"""The recorder's CPU per real ES trial, free of the bus: capture one job's messages, replay them.

    .venv/bin/python bench/bench_recorder_replay.py [--generations 200] [--repeats 5] [--profile]
        [--save CAPTURE | --load CAPTURE] [--writers]

Runs one `es_primitive` job on a stack (one worker, default recording) while this process
subscribes to the three keys the recorder reads, then feeds the captured samples, in their
order, to an in-process `Recorder` (the job marked as confirmed, its status given) `--repeats`
times, each into a fresh data directory. Prints the process CPU per trial of each replay and
their median; `--profile` prints the cumulative profile of one more replay. The same capture
replays the same way, so a change to the recorder or the Foxglove conversion can be compared
on one machine in one run. It also prints how long one captured result batch takes to decode
whole (the recorder's copy) and without its recordings (the orchestrator's).

`--save` keeps the capture in a file and `--load` replays one instead of running a job, so
two checkouts of the recorder replay the same capture (alternate their runs to compare them).
`--writers` times the MCAP writers alone on the replay's messages: the pure-Python `mcap`
`Writer` (as it was used, and its leanest settings) against foxglove-sdk's native one.
"""

from __future__ import annotations

import argparse
import cProfile
import logging
import pickle
import pstats
import statistics
import tempfile
import time
import timeit
from collections.abc import Callable
from pathlib import Path
from typing import Any

import foxglove
import zenoh
from foxglove.mcap import MCAPCompression, MCAPWriteOptions
from mcap.writer import CompressionType, IndexType, Writer

from bus.throttle import Throttle
from client import Client
from dexlab.stack import Stack
from schemas.codec import decode, encode
from schemas.es import EsGoal, EsPrimitiveJob, OptimizerSpec
from schemas.jobs import JobStatus
from schemas.keys import Keys
from schemas.trials import TrialOutcomes
from services.foxglove_channels import Attachment, Output
from services.recorder import Recorder
from services.recorder_encoding import TOPICS, JobViews, encode_batch
from services.recorder_ingest import split
from workers.runtime import without_recording

Sample = tuple[str, str, bytes, int]


def capture(generations: int, port: int) -> tuple[str, JobStatus, int, list[Sample]]:
    """(job id, final status, trials, samples as the recorder's callbacks queue them)."""
    samples: list[Sample] = []
    with tempfile.TemporaryDirectory() as d, Stack(Path(d), f"tcp/127.0.0.1:{port}",
                                                   workers=1) as st, \
            Client(connect=st.endpoint, prefix=st.prefix) as dx:
        k = st.keys

        def keep(channel: str) -> Any:
            return lambda s: samples.append((channel, str(s.key_expr), s.payload.to_bytes(),
                                             time.time_ns()))

        subs = [dx.session.declare_subscriber(key, keep(channel)) for channel, key in (
            ("request", k.all_trial_requests), ("result", k.all_trial_recordings),
            ("event", k.all_job_events))]
        time.sleep(0.5)
        job = dx.submit(EsPrimitiveJob(goal=EsGoal(pose=(25, 0, 0, 0, 0, 0)),
                                       optimizer=OptimizerSpec(max_generations=generations,
                                                               threshold=-1e-9)))
        status = job.wait(timeout=600)
        time.sleep(0.5)
        for s in subs:
            s.undeclare()
        return job.id, job.status(), status.trials_done, samples


def replay(session: zenoh.Session, job_id: str, status: JobStatus, samples: list[Sample],
           profile: cProfile.Profile | None = None) -> float:
    """Process CPU seconds one in-process recorder spends writing `samples`."""
    with tempfile.TemporaryDirectory() as d:
        rec = Recorder(session, Path(d), Keys())  # never started: this thread writes
        rec.confirm(job_id, status)
        t0 = time.process_time()
        if profile is not None:
            profile.enable()
        for sample in samples:
            rec.ingest(*sample)
        if profile is not None:
            profile.disable()
        cpu = time.process_time() - t0
        rec.finish()
        return cpu


def messages(job_id: str, status: JobStatus, samples: list[Sample]) -> list[Output]:
    """What a recorder writes of `samples`, in order (the issued-trial checks left out: a
    captured job issued every trial it ran)."""
    views = JobViews(1)
    view = views.get(job_id)
    view.status = status
    out: list[Output] = []
    for channel, _key, payload, received in samples:
        batch = split(channel, job_id, payload, received, set())
        out += encode_batch(view, batch, Throttle(logging.getLogger(__name__)))
        if channel == "request":
            view.requests(batch.items)
    return out


def write_python(path: Path, written: list[Output], **options: Any) -> None:
    """`written` through the pure-Python `mcap` Writer (256 KiB zstd chunks)."""
    with path.open("wb") as f:
        w = Writer(f, chunk_size=256 * 1024, compression=CompressionType.ZSTD, **options)
        w.start(profile="", library="dexlab")
        ids: dict[str, int] = {}
        for m in written:
            if isinstance(m, Attachment):
                w.add_attachment(create_time=0, log_time=m.log_time, name=m.name,
                                 media_type=m.media_type, data=m.data)
                continue
            topic, log_time, data = m
            cid = ids.get(topic)
            if cid is None:
                t = TOPICS[topic]
                sid = w.register_schema(name=t.schema_name, encoding=t.schema_encoding,
                                        data=t.schema)
                cid = ids[topic] = w.register_channel(topic=topic, message_encoding=t.encoding,
                                                      schema_id=sid, metadata={"job_id": "j"})
            w.add_message(cid, log_time=log_time, data=data, publish_time=log_time)
        w.finish()


def write_native(path: Path, written: list[Output], **options: Any) -> None:
    """`written` through foxglove-sdk's native writer (256 KiB zstd chunks, one thread)."""
    ctx = foxglove.Context()
    w = foxglove.open_mcap(path, context=ctx, writer_options=MCAPWriteOptions(
        compression=MCAPCompression.Zstd, chunk_size=256 * 1024, compression_threads=0,
        profile="", **options))
    channels: dict[str, Any] = {}
    for m in written:
        if isinstance(m, Attachment):
            w.attach(log_time=m.log_time, create_time=0, name=m.name, media_type=m.media_type,
                     data=m.data)
            continue
        topic, log_time, data = m
        ch = channels.get(topic)
        if ch is None:
            t = TOPICS[topic]
            ch = channels[topic] = ctx._create_channel(
                topic, message_encoding=t.encoding, metadata={"job_id": "j"},
                schema=foxglove.Schema(name=t.schema_name, encoding=t.schema_encoding,
                                       data=t.schema))
        ch.log(data, log_time, None)
    w.close()
    for ch in channels.values():
        ch.close()


WRITERS: dict[str, Callable[[Path, list[Output]], None]] = {
    "mcap Writer, as used": write_python,
    "mcap Writer, no CRCs or indexes": lambda p, w: write_python(
        p, w, enable_crcs=False, index_types=IndexType.NONE, use_statistics=False),
    "foxglove-sdk native": write_native,
    "foxglove-sdk native, no CRCs": lambda p, w: write_native(
        p, w, calculate_chunk_crcs=False, calculate_data_section_crc=False,
        calculate_summary_section_crc=False, calculate_attachment_crcs=False),
}
"""Each MCAP writer timed by `--writers`."""


def compare_writers(written: list[Output], trials: int, repeats: int) -> None:
    """Print each writer's process CPU per trial (median of `repeats`, the writers
    alternating) and its file's size."""
    cpu: dict[str, list[float]] = {name: [] for name in WRITERS}
    size: dict[str, int] = {}
    with tempfile.TemporaryDirectory() as d:
        for r in range(repeats):
            for name, write in WRITERS.items():
                path = Path(d) / f"{len(size)}-{r}.mcap"
                t0 = time.process_time()
                write(path, written)
                cpu[name].append(time.process_time() - t0)
                size[name] = path.stat().st_size
                path.unlink()
    n = sum(not isinstance(m, Attachment) for m in written)
    print(f"{n} messages, {n / trials:.1f} a trial")
    base = statistics.median(cpu[next(iter(WRITERS))])
    for name, times in cpu.items():
        med = statistics.median(times)
        print(f"{name}: {med / trials * 1e3:.4f} ms a trial ({base / med:.1f}x), "
              f"{size[name]} bytes")


def decode_times(samples: list[Sample]) -> tuple[float, float, int, int]:
    """Median decode time (s) and size of the captured result batches, whole (what the
    recorder reads) and without their recordings (what the orchestrator reads)."""
    whole, counted, sizes, counted_sizes = [], [], [], []
    for _channel, _key, payload, _t in (s for s in samples if s[0] == "result"):
        batch = decode(TrialOutcomes, payload)
        small = encode(TrialOutcomes(job_id=batch.job_id,
                                     outcomes=[without_recording(o) for o in batch.outcomes]))
        for body, times, size in ((payload, whole, sizes), (small, counted, counted_sizes)):
            size.append(len(body))
            times.append(min(timeit.repeat(lambda b=body: decode(TrialOutcomes, b),
                                           number=20, repeat=3)) / 20)
    return (statistics.median(whole), statistics.median(counted),
            int(statistics.median(sizes)), int(statistics.median(counted_sizes)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--generations", type=int, default=200)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--profile", action="store_true")
    ap.add_argument("--port", type=int, default=7880)
    ap.add_argument("--save", type=Path, help="keep the capture in this file")
    ap.add_argument("--load", type=Path, help="replay this capture instead of running a job")
    ap.add_argument("--writers", action="store_true", help="time the MCAP writers alone")
    args = ap.parse_args()
    if args.load:
        job_id, status_json, trials, samples = pickle.loads(args.load.read_bytes())
        status = JobStatus.model_validate_json(status_json)
    else:
        job_id, status, trials, samples = capture(args.generations, args.port)
    if args.save:
        args.save.write_bytes(pickle.dumps((job_id, status.model_dump_json(), trials, samples)))
    counts = {c: sum(s[0] == c for s in samples) for c in ("request", "result", "event")}
    print(f"captured {len(samples)} samples of {trials} trials: {counts}")
    whole, counted, size, counted_size = decode_times(samples)
    print(f"a result batch decodes in {whole * 1e6:.0f} us whole ({size} bytes, the "
          f"recorder's) and {counted * 1e6:.0f} us without its recordings ({counted_size} "
          "bytes, the orchestrator's)")
    if args.writers:
        compare_writers(messages(job_id, status, samples), trials, args.repeats)
    conf = zenoh.Config()
    conf.insert_json5("scouting/multicast/enabled", "false")
    with zenoh.open(conf) as session:  # the replayed recorder's verifier is never asked
        per_trial = [replay(session, job_id, status, samples) / trials * 1e3
                     for _ in range(args.repeats)]
        print("recorder CPU per trial, each replay: "
              + " ".join(f"{v:.3f}" for v in per_trial) + " ms")
        print(f"median {statistics.median(per_trial):.3f} ms per trial")
        if args.profile:
            prof = cProfile.Profile()
            replay(session, job_id, status, samples, prof)
            pstats.Stats(prof).sort_stats("cumulative").print_stats(30)


if __name__ == "__main__":
    main()
