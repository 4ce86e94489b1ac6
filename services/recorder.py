"""The recorder: every trial request, trial result and job event, one MCAP file per job.

Channels carry JSON with our pydantic models' JSON Schemas as channel schemas, so Foxglove
shows them. Files are chunked small and flushed as they grow so a crash keeps most of the
record; a job's file is finished when the job ends (FACTS.md: unfinished files need
`NonSeekingReader`).
"""

from __future__ import annotations

import json
import logging
import resource
import threading
import time
import uuid
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import zenoh
from mcap.reader import NonSeekingReader, make_reader
from mcap.writer import CompressionType, Writer

from schemas.codec import WireError, decode
from schemas.export import json_schema
from schemas.jobs import JobEvent
from schemas.keys import Keys
from schemas.trials import TRIAL_REQUEST, TrialOutcome

log = logging.getLogger(__name__)

CHANNELS: dict[str, tuple[str, Any]] = {
    "request": ("/trials/request", TRIAL_REQUEST),
    "result": ("/trials/result", TrialOutcome),
    "event": ("/job/events", JobEvent),
}
"""Channel topic and wire model for each kind of message the recorder keeps."""

MAX_CLOSED = 100_000
"""Finished jobs remembered so that their stragglers are dropped, not started anew."""


@dataclass
class _Open:
    file: IO[bytes]
    writer: Writer
    channels: dict[str, int]
    path: Path
    messages: int = 0


class Recorder:
    """Subscribes to a prefix's trials and job events and writes `records/<job>.mcap`."""

    def __init__(self, session: zenoh.Session, data_dir: Path, keys: Keys | None = None) -> None:
        self.session = session
        self.keys = keys or Keys()
        self.dir = data_dir / "records"
        self.dir.mkdir(parents=True, exist_ok=True)
        self._open: dict[str, _Open] = {}
        self._closed: OrderedDict[str, None] = OrderedDict()
        """Jobs whose final event was recorded (the latest MAX_CLOSED): later messages drop."""
        self._lock = threading.Lock()
        self._decls: list[Any] = []

    def start(self) -> Recorder:
        k = self.keys
        self._decls = [
            self.session.liveliness().declare_token(
                self.keys.service("recorder", uuid.uuid4().hex[:8])),
            self.session.declare_subscriber(k.all_trial_requests, self._sub("request")),
            self.session.declare_subscriber(k.all_trial_results, self._sub("result")),
            self.session.declare_subscriber(k.all_job_events, self._sub("event")),
        ]
        return self

    def stop(self) -> None:
        for d in self._decls:
            d.undeclare()
        with self._lock:
            for job_id in list(self._open):
                self._finish(job_id)

    def _sub(self, channel: str):
        def on_sample(sample: zenoh.Sample) -> None:
            try:
                self.record(channel, str(sample.key_expr), sample.payload.to_bytes())
            except Exception:
                log.exception("recorder dropped a sample on %s", sample.key_expr)
        return on_sample

    def record(self, channel: str, key: str, payload: bytes) -> None:
        """Validate one message and append it to its job's file."""
        rel = key[len(self.keys.prefix) + 1:].split("/")
        job_id = rel[1]
        model = CHANNELS[channel][1]
        try:
            message = decode(model, payload)
        except WireError as exc:
            log.warning("recorder dropped a malformed %s on %s: %s", channel, key, exc)
            return
        now = time.time_ns()
        with self._lock:
            if job_id in self._closed:
                return
            rec = self._open.get(job_id) or self._create(job_id)
            rec.writer.add_message(rec.channels[channel], log_time=now, publish_time=now,
                                   data=payload)
            rec.messages += 1
            if rec.messages % 64 == 0:
                rec.file.flush()
            if channel == "event" and message.state.final:
                self._finish(job_id)
                self._closed[job_id] = None
                if len(self._closed) > MAX_CLOSED:
                    self._closed.popitem(last=False)

    def _create(self, job_id: str) -> _Open:
        path = self.dir / f"{job_id}.mcap"
        n = 1
        while path.exists():
            n += 1
            path = self.dir / f"{job_id}.part{n}.mcap"
        f = path.open("wb")
        writer = Writer(f, chunk_size=64 * 1024, compression=CompressionType.ZSTD)
        writer.start(profile="", library="dexlab")
        channels = {}
        for name, (topic, model) in CHANNELS.items():
            schema = json.dumps(json_schema(model)).encode()
            sid = writer.register_schema(name=topic.strip("/").replace("/", "."),
                                         encoding="jsonschema", data=schema)
            channels[name] = writer.register_channel(topic=topic, message_encoding="json",
                                                     schema_id=sid,
                                                     metadata={"job_id": job_id})
        rec = _Open(f, writer, channels, path)
        self._open[job_id] = rec
        return rec

    def _finish(self, job_id: str) -> None:
        rec = self._open.pop(job_id)
        rec.writer.finish()
        rec.file.close()


def summarize(path: Path) -> dict[str, Any]:
    """Channels, message counts, time span and the last job event of one recording."""
    counts: dict[str, int] = {}
    first = last = None
    last_event: dict[str, Any] | None = None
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
    for _schema, channel, message in messages:
        counts[channel.topic] = counts.get(channel.topic, 0) + 1
        first = message.log_time if first is None else min(first, message.log_time)
        last = message.log_time if last is None else max(last, message.log_time)
        if channel.topic == CHANNELS["event"][0]:
            last_event = json.loads(message.data)
    return {"file": str(path), "finished": finished, "channels": counts,
            "messages": sum(counts.values()),
            "duration_s": ((last - first) / 1e9) if first is not None else 0.0,
            "job_id": last_event["job_id"] if last_event else None,
            "final_state": last_event["state"] if last_event else None}


def raise_open_file_limit() -> int:
    """Lift this process's soft limit on open files to the hard one and return it: every
    running job holds its MCAP file open, and a desktop's default soft limit is 1024."""
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    unlimited = resource.RLIM_INFINITY
    if soft == unlimited or (hard != unlimited and soft >= hard):
        return soft
    target = hard if hard != unlimited else max(soft, 65536)
    resource.setrlimit(resource.RLIMIT_NOFILE, (target, hard))
    return target


def main(connect: list[str], data_dir: Path, prefix: str, config_file: Path | None = None) -> None:
    """Run the recorder until SIGINT/SIGTERM."""
    from bus import open_service_session, wait_for_signal

    raise_open_file_limit()
    session = open_service_session(connect, config_file)
    rec = Recorder(session, data_dir, Keys(prefix)).start()
    try:
        wait_for_signal()
    finally:
        rec.stop()
        session.close()
