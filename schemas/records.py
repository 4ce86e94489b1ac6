"""Recordings on the bus: which MCAP segment files each recorder shard holds, and their bytes.

Every recorder answers `records/list` with the segments it holds of the jobs asked about, and
`records/{recorder}/read` with one bounded chunk of one of its files, so that a dashboard on
any machine lists and serves the recordings of shards that write to other data directories.
"""

from __future__ import annotations

import re
from typing import Annotated

from pydantic import AfterValidator, ConfigDict, Field, field_validator

from schemas.base import Wire

CHUNK_BYTES = 512 << 10
"""The most bytes one read answers: in base64 about 700 kB, under one
`schemas.codec.MAX_PAYLOAD_BYTES` (far from the 64 of them `bus.request` accepts)."""

MAX_LISTED_JOBS = 256
"""Job ids one `records/list` query may ask about."""

JobId = Annotated[str, Field(min_length=1, max_length=128,
                             pattern=r"^[A-Za-z0-9_:-][A-Za-z0-9_.:-]*$")]
"""A job id as the recorder writes its files: no path separators, no leading dot."""

_SEGMENT_NAME = re.compile(r"[A-Za-z0-9_:-][A-Za-z0-9_.:-]{0,150}\.mcap")


def _segment_name(name: str) -> str:
    if not _SEGMENT_NAME.fullmatch(name):
        raise ValueError(f"{name[:80]!r} is no segment file name (<job>.mcap or "
                         "<job>.partN.mcap in the recorder's directory, never a path)")
    return name


SegmentName = Annotated[str, Field(max_length=160), AfterValidator(_segment_name)]
"""A segment file's name (`<job>.mcap`, `<job>.partN.mcap`): a name, never a path."""

RecorderId = Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_-]+$")]
"""A recorder's instance (`IofN-<hex>`, as its liveliness token names it): one key chunk."""


def _not_a_file_name(job_id: str) -> str:
    """Refuse a job id that reads as a segment file's name (the recorder would look it up as
    a file instead of a job)."""
    if job_id.endswith(".mcap"):
        raise ValueError("a job id does not end in .mcap")
    return job_id


class RecordsQuery(Wire):
    """`records/list`: the segment files of these jobs, from every recorder that holds some."""

    job_ids: list[JobId] = Field(min_length=1, max_length=MAX_LISTED_JOBS)

    @field_validator("job_ids")
    @classmethod
    def _ids(cls, job_ids: list[str]) -> list[str]:
        return [_not_a_file_name(j) for j in job_ids]


class RecordFile(Wire):
    """One segment file a recorder holds, with its size when listed (an open one grows)."""

    job_id: JobId
    name: SegmentName
    bytes: int = Field(ge=0)


class RecordsList(Wire):
    """A recorder's answer to `records/list`: who it is (where to read) and its files."""

    recorder: RecorderId
    files: list[RecordFile] = Field(default_factory=list)


class RecordRead(Wire):
    """`records/{recorder}/read`: up to `length` bytes of one segment file from `offset`."""

    job_id: JobId
    file: SegmentName
    offset: int = Field(0, ge=0)
    length: int = Field(CHUNK_BYTES, ge=1, le=CHUNK_BYTES)

    @field_validator("job_id")
    @classmethod
    def _id(cls, job_id: str) -> str:
        return _not_a_file_name(job_id)


class RecordChunk(Wire):
    """Bytes of a segment file (base64 in JSON): `data` starts at `offset`; `size` is the
    file's length when read, so the reader knows where it ends."""

    model_config = ConfigDict(extra="forbid", ser_json_bytes="base64", val_json_bytes="base64")

    job_id: JobId
    file: SegmentName
    offset: int = Field(ge=0)
    size: int = Field(ge=0)
    data: bytes = Field(max_length=CHUNK_BYTES)
