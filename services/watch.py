"""`dexlab watch JOB`: a running job's trials as a Foxglove WebSocket live stream.

A zenoh client like the other services: it asks `jobs/{id}` for the job's status and spec, then
subscribes to the job's trial requests, results and events and turns them into the same
messages, on the same simulated time base, as the recorder's files (`services.foxglove_frames`),
served by foxglove-sdk's WebSocket server; the server's time follows the job's clock. Connect
Foxglove to ws://HOST:PORT and open foxglove/dexlab-layout.json.
"""

from __future__ import annotations

import logging
import queue
import threading
from pathlib import Path
from typing import Any

import foxglove
import zenoh
from foxglove.websocket import Capability

from bus import DexlabError, open_session, request, wait_for_signal
from bus.throttle import Throttle
from schemas.codec import WireError, decode
from schemas.errors import Error, ErrorCode
from schemas.jobs import JobStatus
from schemas.keys import Keys
from services import foxglove_frames as fx
from services.foxglove_channels import Message
from services.recorder_encoding import TOPICS, WITHOUT_RECORDING
from services.recorder_ingest import BATCHES, CHANNELS

log = logging.getLogger(__name__)

QUEUE = 4096
"""Samples waiting to be converted; a viewer that falls further behind drops the newest."""


class Watch:
    """Streams one job to Foxglove clients (`port` 0: any free port, see `port`)."""

    def __init__(self, session: zenoh.Session, keys: Keys, status: JobStatus,
                 host: str = "127.0.0.1", port: int = 8765) -> None:
        self.session, self.keys, self.job_id = session, keys, status.job_id
        self.view = fx.JobView(status.job_id, fx.SceneLibrary(), status)
        self.context = foxglove.Context()
        self.server = foxglove.start_server(
            name=f"dexlab {status.job_id}", host=host, port=port, context=self.context,
            capabilities=[Capability.Time])
        self._channels: dict[str, foxglove.Channel] = {}
        self._inbox: queue.Queue[tuple[str, bytes] | None] = queue.Queue(QUEUE)
        self._thread = threading.Thread(target=self._run, name="watch", daemon=True)
        self._stopping = threading.Event()
        self._subs: list[Any] = []
        self.warn = Throttle(log)
        """What it logs per sample, once per key and interval with a count."""
        self.published = 0
        """Foxglove messages logged so far."""

    @property
    def port(self) -> int:
        """The port the WebSocket server listens on."""
        return self.server.port

    def start(self) -> Watch:
        self._thread.start()
        k = self.keys
        for channel, key in (("request", k.trial_requests(self.job_id)),
                             ("result", k.trial_recordings(self.job_id)),
                             ("event", k.job_events(self.job_id))):
            self._subs.append(self.session.declare_subscriber(key, self._on(channel)))
        return self

    def stop(self) -> None:
        """Stop listening and serving; what is still queued is dropped."""
        for sub in self._subs:
            sub.undeclare()
        self._stopping.set()
        self._inbox.put(None)
        self._thread.join()
        self.server.stop()
        self.warn.flush()

    def _on(self, channel: str) -> Any:
        def on_sample(sample: zenoh.Sample) -> None:
            if not Keys.is_concrete(str(sample.key_expr)):
                return  # a wildcard put is no job's own
            try:
                self._inbox.put_nowait((channel, sample.payload.to_bytes()))
            except queue.Full:
                self.warn.warn(f"watch is behind: dropped {channel} samples")
        return on_sample

    def _run(self) -> None:
        while (item := self._inbox.get()) is not None and not self._stopping.is_set():
            try:
                self._show(*item)
            except WireError as exc:
                self.warn.warn(f"watch dropped malformed {item[0]} samples", f": {exc}")
            except Exception:  # a bad scene must not end the stream
                self.warn.error(f"watch could not show {item[0]} samples", exc_info=True)

    def _show(self, channel: str, payload: bytes) -> None:
        """Convert one sample and log what it shows, then move the clients' clock."""
        message: Any = decode(BATCHES[channel], payload)
        topic = CHANNELS[channel][0]
        if channel == "event":
            t, shown = self.view.event(message)
            self._log(topic, t, message.model_dump_json().encode())
        elif channel == "request":
            for trial in message.trials:
                self._log(topic, self.view.clock_ns, trial.model_dump_json().encode())
            self.view.requests(message.trials)
            shown = []
        else:
            shown = []
            for outcome in message.outcomes:
                failures = self.view.failures
                t, out = self.view.outcome(outcome)
                if self.view.failures > failures:
                    self.warn.warn("watch could not show trials",
                                   f"; the last: {self.view.last_failure}")
                self._log(topic, t, outcome.model_dump_json(exclude=WITHOUT_RECORDING).encode())
                shown += out
        for out in shown:
            if isinstance(out, Message):
                self._log(out.topic, out.log_time, out.data)
        self.server.broadcast_time(self.view.clock_ns)

    def _log(self, topic: str, log_time: int, data: bytes) -> None:
        channel = self._channels.get(topic)
        if channel is None:
            t = TOPICS[topic]
            channel = self._channels[topic] = foxglove.Channel(
                topic, schema=foxglove.Schema(name=t.schema_name, encoding=t.schema_encoding,
                                              data=t.schema),
                message_encoding=t.encoding, context=self.context)
        channel.log(data, log_time=log_time)
        self.published += 1


def main(job_id: str, connect: list[str], prefix: str, config_file: Path | None = None,
         host: str = "127.0.0.1", port: int = 8765) -> None:
    """Serve the job's live stream until SIGINT/SIGTERM."""
    keys = Keys(prefix)
    try:
        session = open_session(connect, config_file=config_file)
    except zenoh.ZError:
        raise DexlabError(Error(code=ErrorCode.UNAVAILABLE, message=(
            f"no Dexlab router at {', '.join(connect)} (start one with `dexlab up` or pass "
            "--connect)"))) from None
    try:
        status = request(session, keys.job(job_id), None, JobStatus, timeout=10.0)
        watch = Watch(session, keys, status, host, port).start()
        print(f"dexlab watch: {job_id} ({status.kind}, {status.state}) on ws://{host}:"
              f"{watch.port}: open it in Foxglove with foxglove/dexlab-layout.json", flush=True)
        try:
            wait_for_signal()
        finally:
            watch.stop()
    finally:
        session.close()
