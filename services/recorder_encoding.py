"""How the recorder encodes a job's batches: the channels a segment may hold (ours in JSON with
our models' JSON Schemas, then Foxglove's), each job's Foxglove view, and the MCAP messages of a
batch on the job's time base (each named by its topic: `TOPICS` gives its channel)."""

from __future__ import annotations

import json
from collections import OrderedDict
from functools import cache

from bus.throttle import Throttle
from schemas.export import json_schema
from services import foxglove_frames as fx
from services.foxglove_channels import TOPICS as FOXGLOVE_TOPICS
from services.foxglove_channels import Message, Output, Topic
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


def encode_batch(view: fx.JobView, batch: Batch, warn: Throttle) -> list[Output]:
    """Each item of a batch as its JSON message, then what it shows in Foxglove, each at its
    place on the job's time base (a trial Foxglove cannot show is warned about, its JSON kept)."""
    topic = CHANNELS[batch.channel][0]
    if batch.channel == "result":
        failures = view.failures
        placed = view.outcomes(batch.items)
        if view.failures > failures:
            warn.warn("could not show trials in Foxglove", f"; the last: {view.last_failure}")
    elif batch.channel == "request":
        placed = [(view.clock_ns, []) for _ in batch.items]
    else:
        placed = [view.event(item) for item in batch.items]
    out: list[Output] = []
    for item, (t, shown) in zip(batch.items, placed, strict=True):
        exclude = WITHOUT_RECORDING if batch.channel == "result" and getattr(
            item.result, "recording", None) is not None else None
        out.append(Message(topic, t, item.model_dump_json(exclude=exclude).encode()))
        out += shown
    return out
