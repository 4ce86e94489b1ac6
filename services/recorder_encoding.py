"""How the recorder encodes a job's batches: the channels a segment may hold (ours in JSON with
our models' JSON Schemas, then Foxglove's), each job's Foxglove view, and the MCAP messages of a
batch on the job's time base."""

from __future__ import annotations

import json
from collections import OrderedDict
from collections.abc import Iterator
from functools import cache

from bus.throttle import Throttle
from schemas.export import json_schema
from services import foxglove_frames as fx
from services.foxglove_channels import TOPICS as FOXGLOVE_TOPICS
from services.foxglove_channels import Attachment, Topic
from services.recorder_ingest import CHANNELS, Batch


@cache
def _schema(channel: str) -> bytes:
    """A channel's JSON Schema, built once: every segment file repeats it."""
    return json.dumps(json_schema(CHANNELS[channel][1])).encode()


TOPICS: dict[str, Topic] = {
    **{topic: Topic(topic, topic.strip("/").replace("/", "."), "jsonschema", _schema(name),
                    "json") for name, (topic, _model) in CHANNELS.items()},
    **FOXGLOVE_TOPICS}
"""Every channel a segment may hold: ours in JSON, then the Foxglove ones."""

WITHOUT_RECORDING = {"result": {"recording"}}
"""A result's JSON copy leaves its recording out: the Foxglove channels hold it."""

Encoded = tuple[Topic, int, bytes] | Attachment
"""One MCAP message (its channel, log time and data) or one attachment."""


class JobViews:
    """Each job's time base and scenes (`foxglove_frames.JobView`), the latest `size` written
    kept: a job forgotten and seen again starts its clock anew."""

    def __init__(self, size: int) -> None:
        self.size = size
        self._views: OrderedDict[str, fx.JobView] = OrderedDict()
        """Least recently written first."""
        self._scenes = fx.SceneLibrary()

    def get(self, job_id: str) -> fx.JobView:
        """The job's time base and scenes (a new one if forgotten), as the most recent."""
        view = self._views.get(job_id)
        if view is None:
            view = self._views[job_id] = fx.JobView(job_id, self._scenes)
            while len(self._views) > self.size:
                self._views.popitem(last=False)
        self._views.move_to_end(job_id)
        return view

    def forget(self, job_id: str) -> None:
        """Drop a finished job's view."""
        self._views.pop(job_id, None)


def encode_batch(view: fx.JobView, batch: Batch, warn: Throttle) -> Iterator[Encoded]:
    """Each item of a batch as its JSON message, then what it shows in Foxglove, each at its
    place on the job's time base (a trial Foxglove cannot show is warned about, its JSON kept)."""
    channel = TOPICS[CHANNELS[batch.channel][0]]
    for item in batch.items:
        exclude = None
        if batch.channel == "request":
            t, shown = view.clock_ns, []
        elif batch.channel == "result":
            failures = view.failures
            t, shown = view.outcome(item)
            if view.failures > failures:
                warn.warn("could not show trials in Foxglove", f"; the last: {view.last_failure}")
            if getattr(item.result, "recording", None) is not None:
                exclude = WITHOUT_RECORDING
        else:
            t, shown = view.event(item)
        yield channel, t, item.model_dump_json(exclude=exclude).encode()
        for out in shown:
            if isinstance(out, Attachment):
                yield out
            else:
                yield TOPICS[out.topic], out.log_time, out.data
