"""A job's MCAP segment files: opening `<job>.mcap` (then `<job>.partN.mcap`) with the job's
metadata, writing messages on their channels, finishing the least recently written past
`max_open` or an idle one, flushing open chunks; and reading finished or unfinished files back
as summaries (an unfinished file reads with `NonSeekingReader`).

The files are written by foxglove-sdk's native MCAP writer (Rust, one `foxglove.Context` a
file so no job's channels reach another's file): the pure-Python `mcap` Writer cost 2.6 times
its CPU a message (BENCHMARKS.md, "Recording"). Its messages' publish time is their log time;
any MCAP reader (the `mcap` library's here) reads the files.
"""

from __future__ import annotations

import json
import logging
import time
from collections import OrderedDict
from collections.abc import Callable, Iterable
from contextlib import suppress
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import foxglove
from foxglove.mcap import MCAPCompression, MCAPWriteOptions, MCAPWriter
from mcap.reader import NonSeekingReader, make_reader

from schemas.jobs import JobEvent
from schemas.versions import RECORDING_VERSION, NewerDataError
from services import foxglove_frames as fx
from services.foxglove_channels import Attachment, Output
from services.recorder_encoding import TOPICS
from services.recorder_ingest import CHANNELS
from services.segments import segments

log = logging.getLogger(__name__)


WRITE_OPTIONS = MCAPWriteOptions(compression=MCAPCompression.Zstd, chunk_size=256 * 1024,
                                compression_threads=0, profile="")
"""256 KiB zstd chunks, compressed on the writing thread (the recorder's cores are the
services' and the workers')."""


@dataclass
class Segment:
    """One open MCAP file of a job."""

    file: IO[bytes]
    context: foxglove.Context
    """The file's own: its channels reach only this file."""
    writer: MCAPWriter
    channels: dict[str, Any]
    """Channels (`foxglove.BaseChannel`) by topic, made on first use."""
    path: Path
    last_write: float
    job_id: str
    number: int
    """1 for `<job>.mcap`, N for `<job>.partN.mcap`."""
    shard: str
    """The recorder shard that writes it (`IofN`), named in each channel's metadata."""
    dirty: bool = False



class SegmentFiles:
    """A recorder's open segment files by job, the least recently written first, at most
    `max_open`; `lost(what, job_id)` is told of a file that could not be written out."""

    def __init__(self, directory: Path, max_open: int, shard: str,
                 lost: Callable[[str, str], None]) -> None:
        self.dir, self.max_open, self.shard = directory, max_open, shard
        self.by_job: OrderedDict[str, Segment] = OrderedDict()
        self.peak_open = 0
        """The most files that were open at once."""
        self.outcomes: dict[str, JobEvent] = {}
        """The final event of each job with an open file (its outcome metadata)."""
        self._lost = lost

    @staticmethod
    def write(seg: Segment, outputs: Iterable[Output], received: int) -> int:
        """Write messages (each on its topic's channel, made with its schema on first use) and
        attachments (created at `received`); how many messages were written."""
        channels, n = seg.channels, 0
        for out in outputs:
            if isinstance(out, Attachment):
                seg.writer.attach(log_time=out.log_time, create_time=received, name=out.name,
                                  media_type=out.media_type, data=out.data)
                continue
            topic, log_time, data = out
            channel = channels.get(topic)
            if channel is None:  # foxglove.Channel would keep each one in a module-wide dict
                t = TOPICS[topic]
                channel = channels[topic] = seg.context._create_channel(
                    topic, message_encoding=t.encoding,
                    schema=foxglove.Schema(name=t.schema_name, encoding=t.schema_encoding,
                                           data=t.schema),
                    metadata={"job_id": seg.job_id, "segment": str(seg.number),
                              "schema_version": str(RECORDING_VERSION),
                              "recorder_shard": seg.shard})
            channel.log(data, log_time, None)
            n += 1
        return n

    def open(self, job_id: str, view: fx.JobView) -> Segment:
        """Start the job's next segment file (with the job's metadata), finishing the least
        recently written beyond `max_open`."""
        while len(self.by_job) >= self.max_open:
            self.close(next(iter(self.by_job)))
        path = self.dir / f"{job_id}.mcap"
        n = 1
        while path.exists():
            n += 1
            path = self.dir / f"{job_id}.part{n}.mcap"
        f = path.open("wb")
        try:
            context = foxglove.Context()
            writer = foxglove.open_mcap(f, context=context, writer_options=WRITE_OPTIONS)
            if view.status is not None:
                writer.write_metadata("dexlab.job", fx.job_metadata(view.status))
        except BaseException:
            f.close()
            raise
        view.restart()
        seg = self.by_job[job_id] = Segment(f, context, writer, {}, path, time.monotonic(),
                                              job_id=job_id, number=n, shard=self.shard)
        self.peak_open = max(self.peak_open, len(self.by_job))
        return seg

    def close(self, job_id: str) -> None:
        """Finish a job's open file (with its outcome, once it ended); it is closed even when
        finishing fails (a full disk). It counts as open until it is closed, so a reader that
        sees no open file finds every file finished."""
        seg = self.by_job[job_id]
        try:
            final = self.outcomes.pop(job_id, None)
            if final is not None:
                seg.writer.write_metadata("dexlab.outcome", fx.outcome_metadata(final))
            seg.writer.close()
            seg.file.close()
        except Exception:
            self._lost(f"finishing {seg.path}", job_id)
            with suppress(OSError):
                seg.file.close()
        finally:
            for channel in seg.channels.values():
                channel.close()
            del self.by_job[job_id]

    def flush(self, now: float, idle_s: float) -> None:
        """Finish the files idle for `idle_s`; write out the others' open chunks."""
        for job_id, seg in list(self.by_job.items()):
            if now - seg.last_write >= idle_s:
                self.close(job_id)
            elif seg.dirty:
                try:
                    seg.writer.flush()
                    seg.dirty = False
                except Exception:
                    self._lost(f"flushing {seg.path}", job_id)
                    self.close(job_id)


def summarize(path: Path) -> dict[str, Any]:
    """Channels, message counts, time span, data version and the last job event of one segment
    file; raises NewerDataError for a file of a newer data version."""
    counts: dict[str, int] = {}
    first = last = None
    last_event: dict[str, Any] | None = None
    job_id: str | None = None
    shard: str | None = None
    finished = True
    with path.open("rb") as f:
        try:
            messages = list(make_reader(f).iter_messages())
        except Exception:
            finished = False
            f.seek(0)
            messages = []
            try:
                messages.extend(NonSeekingReader(f).iter_messages(log_time_order=False))
            except Exception:
                log.debug("unfinished recording ends early: %s", path)
    version = 1  # files of release 1 carry no version
    for _s, channel, message in messages:
        counts[channel.topic] = counts.get(channel.topic, 0) + 1
        job_id = job_id or channel.metadata.get("job_id")
        shard = shard or channel.metadata.get("recorder_shard")
        version = max(version, int(channel.metadata.get("schema_version", 1)))
        first = message.log_time if first is None else min(first, message.log_time)
        last = message.log_time if last is None else max(last, message.log_time)
        if channel.topic == CHANNELS["event"][0]:
            last_event = json.loads(message.data)
    if version > RECORDING_VERSION:
        raise NewerDataError(f"recording {path.name}", version, RECORDING_VERSION)
    return {"file": str(path), "finished": finished, "data_version": version,
            "channels": counts, "messages": sum(counts.values()),
            "duration_s": ((last - first) / 1e9) if first is not None else 0.0,
            "job_id": last_event["job_id"] if last_event else job_id,
            "final_state": last_event["state"] if last_event else None,
            "recorder_shard": shard}


def summarize_job(paths: list[Path]) -> dict[str, Any]:
    """One job's recording across its segment files (in order): totals, then each file's."""
    files = [summarize(p) for p in paths]
    channels: dict[str, int] = {}
    for s in files:
        for topic, n in s["channels"].items():
            channels[topic] = channels.get(topic, 0) + n
    states = [s["final_state"] for s in files if s["final_state"]]
    return {"job_id": next((s["job_id"] for s in files if s["job_id"]), None),
            "segments": len(files), "finished": all(s["finished"] for s in files),
            "channels": channels, "messages": sum(channels.values()),
            "final_state": states[-1] if states else None, "files": files}


def wait_recorded(job_ids: Iterable[str], records: Path, timeout_s: float = 10.0) -> bool:
    """Wait until every job's recording is finished (the recorder finishes a job's file
    `final_grace_s` after its final event), so a stack stopped next keeps whole records; False
    when `timeout_s` passed first."""
    deadline = time.monotonic() + timeout_s
    pending = list(job_ids)
    while True:
        pending = [j for j in pending
                   if not (files := segments(j, records)) or not summarize_job(files)["finished"]]
        if not pending:
            return True
        if time.monotonic() > deadline:
            return False
        time.sleep(0.1)

