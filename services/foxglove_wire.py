"""A recorded trial's per-sample Foxglove messages (`foxglove.FrameTransforms` of every body,
`foxglove.SceneUpdate` of the fingertip force arrows) encoded as protobuf straight from its
numpy arrays. Built from foxglove.messages' classes, one Python object per number, they cost
the recorder more than everything else it does for a trial (BENCHMARKS.md, "Recording").

Every double is written (also a zero), so the numeric part of each transform and each arrow
has one layout (`Template`, built once as protobuf's wire format of the channel's schema): a
batch's numbers are written into all its records in a few numpy operations, and each sample's
message is joined from those records, its timestamp and the frames' ready bytes (a layout of
whole messages filled by numpy cost more at the 2 to 40 samples a trial records).
tests/test_foxglove_wire.py decodes the bytes with the schemas and compares them with
foxglove.messages' own encoding.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np


def varint(n: int) -> bytes:
    """A non-negative integer as a protobuf varint."""
    if n < 0x80:
        return _SMALL[n]
    out = bytearray()
    while n > 0x7F:
        out.append(n & 0x7F | 0x80)
        n >>= 7
    out.append(n)
    return bytes(out)


_SMALL = [bytes((n,)) for n in range(0x80)]


def field(number: int, payload: bytes) -> bytes:
    """A length-delimited field (a string or a message) numbered below 16."""
    return bytes((number << 3 | 2,)) + varint(len(payload)) + payload


def stamp(t_ns: int) -> bytes:
    """Field 1 (a message's timestamp in every Foxglove schema here) holding a
    `google.protobuf.Timestamp` at `t_ns` >= 0, its zero parts left out (as protobuf does)."""
    sec, nsec = divmod(t_ns, 1_000_000_000)
    return field(1, (b"\x08" + varint(sec) if sec else b"")
                 + (b"\x10" + varint(nsec) if nsec else b""))


def _mark(j: int) -> bytes:
    """A NaN whose payload marks column j's place in a template being built."""
    return struct.pack("<Q", 0x7FF8_D0E5_1AB0_0000 + j)


@dataclass(frozen=True)
class Col:
    """A double written per record: column `index` of the rows packed."""

    index: int


def doubles(*fields: tuple[int, float | Col]) -> bytes:
    """Double fields (number below 16, value or column), in that order."""
    return b"".join(bytes((n << 3 | 1,)) + (_mark(v.index) if isinstance(v, Col)
                                            else struct.pack("<d", v)) for n, v in fields)


class Template:
    """A record's bytes, built with `doubles` of `Col`s 0 .. `columns` - 1, and where each
    column goes."""

    def __init__(self, built: bytes, columns: int) -> None:
        offsets = [built.index(_mark(j)) for j in range(columns)]
        data = bytearray(built)
        for o in offsets:
            data[o:o + 8] = bytes(8)
        self.data = np.frombuffer(bytes(data), np.uint8)
        self.runs: list[tuple[int, int, int]] = []
        """(offset, first column, count) of each run of consecutive columns 9 bytes apart (a
        one-byte tag between)."""
        for j, o in sorted(enumerate(offsets), key=lambda c: c[1]):
            last = self.runs[-1] if self.runs else None
            if last and o == last[0] + 9 * last[2] and j == last[1] + last[2]:
                self.runs[-1] = (last[0], last[1], last[2] + 1)
            else:
                self.runs.append((o, j, 1))

    def pack(self, rows: np.ndarray) -> bytes:
        """One record per row, the row's numbers written as little-endian doubles."""
        size, n = len(self.data), len(rows)
        buf = np.empty((n, size), np.uint8)
        buf[:] = self.data
        for offset, first, count in self.runs:
            np.ndarray((n, count), "<f8", buf, offset, (size, 9))[...] = \
                rows[:, first:first + count]
        return buf.tobytes()


def _vec3(number: int, first: int) -> bytes:
    """A `foxglove.Vector3` field of columns first, first + 1, first + 2."""
    return field(number, doubles(*((k + 1, Col(first + k)) for k in range(3))))


TRANSFORM = Template(_vec3(4, 0) + field(5, doubles((1, Col(4)), (2, Col(5)), (3, Col(6)),
                                                    (4, Col(3)))), 7)
"""A `foxglove.FrameTransform`'s translation and rotation from a pose's columns: x y z, then
the quaternion w x y z."""


@lru_cache(maxsize=256)
def _frames(parent: str, children: tuple[str, ...]) -> tuple[bytes, ...]:
    """Fields 2 and 3 (a transform's parent and child frames, an entity's frame and id) of
    each child."""
    return tuple(field(2, parent.encode()) + field(3, c.encode()) for c in children)


@lru_cache(maxsize=1024)
def _leads(tag: int, fields: tuple[bytes, ...], size: int, stamp_len: int) -> list[bytes]:
    """Each record's header (`tag`, and its length: its `fields`, `size` bytes more and a
    timestamp field of `stamp_len` bytes last) and its fields."""
    return [bytes((tag,)) + varint(len(f) + size + stamp_len) + f for f in fields]


def frame_transforms(parent: str, bodies: Sequence[str], stamps: Sequence[bytes],
                     records: bytes, first: int) -> list[bytes]:
    """A `foxglove.FrameTransforms` message (parent -> each body) at each of `stamps`
    (`stamp`), of the `TRANSFORM` records (`Template.pack`) from record `first` on, one per
    stamp and body (a stamp's bodies together). Each transform's timestamp comes last (field
    order is free in protobuf), so one `join` puts it in all of them."""
    frames = _frames(parent, tuple(bodies))
    size = len(TRANSFORM.data)
    out, at = [], first * size
    for ts in stamps:
        pieces = []
        for lead in _leads(0x0A, frames, size, len(ts)):
            pieces.append(lead + records[at:at + size])
            at += size
        pieces.append(b"")
        out.append(ts.join(pieces))
    return out


@lru_cache(maxsize=16)
def arrow(thickness: tuple[float, float], rgba: tuple[float, float, float, float]) -> Template:
    """A `foxglove.SceneEntity`'s arrows field of one `foxglove.ArrowPrimitive`, shaft and
    head diameters `thickness`, coloured `rgba`: per record its pose (position x y z,
    orientation x y z w), shaft length and head length."""
    r, g, b, a = rgba
    return Template(field(7, field(1, _vec3(1, 0) + field(2, doubles(*(
        (k + 1, Col(3 + k)) for k in range(4))))) + doubles(  # the lengths side by side
        (2, Col(7)), (4, Col(8)), (3, thickness[0]), (5, thickness[1]))
        + field(6, doubles((1, r), (2, g), (3, b), (4, a)))), 9)


def arrow_updates(frame: str, ids: Sequence[str], stamps: Sequence[bytes], records: bytes,
                  shape: Template, shown: Sequence[bool], first: int) -> list[bytes]:
    """A `foxglove.SceneUpdate` at each of `stamps` of one entity per id (in `frame`), each
    holding its arrow, one of the records of `shape` (`arrow`, `Template.pack`) from record
    `first` on, where `shown` (indexed like the records) says so, else none; one record per
    stamp and id (a stamp's ids together). Each entity's timestamp comes last."""
    fields = _frames(frame, tuple(ids))
    size = len(shape.data)
    out, k = [], first
    for ts in stamps:
        pieces = []
        for with_arrow, without in zip(_leads(0x12, fields, size, len(ts)),
                                       _leads(0x12, fields, 0, len(ts)), strict=True):
            pieces.append(with_arrow + records[k * size:(k + 1) * size] if shown[k] else without)
            k += 1
        pieces.append(b"")
        out.append(ts.join(pieces))
    return out
