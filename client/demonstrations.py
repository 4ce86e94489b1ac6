"""Demonstrations on disk: MCAP (the record, with timestamps), CSV and NumPy (a user's own).

Units are seconds, metres and radians. Rows are `t, x, y, z` and then either a rotation vector
(`rx, ry, rz`, radians) or the rotation's first two axes (`ax_x, ax_y, ax_z, ay_x, ay_y, ay_z`,
the paper's pose). A CSV names its columns on a header line (in any order), or has none and
exactly 7 or 10 columns in the order above; `#` lines are comments. A `.npy` holds a (T, 7)
or (T, 10) array in that order. An MCAP holds one JSON message per pose on the topic
`/dmp/demonstration` (write_mcap), or is the recorder's file of a dmp_demonstrate job (its
recorded frames are read). Every file is checked row by row (load_trajectory), so a mistake
(non-finite cells, times that do not increase, millimetres, degrees, axes that are not a
rotation's) is a ValueError naming the line or row and the likely cause.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer
from pydantic import ValidationError
from scipy.spatial.transform import Rotation

from schemas.dmp import OperatorMotion
from schemas.motion_checks import poses_problem, times_problem

TOPIC = "/dmp/demonstration"
RECORDED_TOPIC = "/trials/result"
"""The recorder's topic of trial outcomes; a dmp_demo outcome carries the recorded frames."""
SCHEMA = {"type": "object", "properties": {"t": {"type": "number"},
                                           "pose": {"type": "array", "items": {"type": "number"}}}}

ROTVEC_COLUMNS = ("t", "x", "y", "z", "rx", "ry", "rz")
AXES_COLUMNS = ("t", "x", "y", "z", "ax_x", "ax_y", "ax_z", "ay_x", "ay_y", "ay_z")
EXPECTED = (f"{','.join(ROTVEC_COLUMNS)} (rotation vector, rad) or {','.join(AXES_COLUMNS)} "
            f"(the rotation matrix's first two columns); t in s, x, y, z in m")

MAX_RATE_HZ = 50.0
"""Rows closer than 1/MAX_RATE_HZ are thinned out: the hand follows 20 Hz waypoints, and a
dense file would not fit in one message on the bus."""

Where = Callable[[int], str]
"""Names data row i (from 0) of a file: 'line 5' of a CSV, 'row 3' of an array."""


def write_mcap(path: Path, times: np.ndarray, frames: np.ndarray) -> Path:
    """Write poses (T, 9) with their timestamps (s) to an MCAP file."""
    with open(path, "wb") as f:
        writer = Writer(f, compression=CompressionType.ZSTD)
        writer.start()
        schema = writer.register_schema("dexlab.DmpPose", "jsonschema",
                                        json.dumps(SCHEMA).encode())
        channel = writer.register_channel(TOPIC, "json", schema)
        for t, pose in zip(times, frames, strict=True):
            ns = round(float(t) * 1e9)
            writer.add_message(channel, log_time=ns, publish_time=ns,
                               data=json.dumps({"t": float(t), "pose": list(map(float, pose))})
                               .encode())
        writer.finish()
    return path


def _columns_by_count(n: int, where: str) -> tuple[str, ...]:
    if n == len(ROTVEC_COLUMNS):
        return ROTVEC_COLUMNS
    if n == len(AXES_COLUMNS):
        return AXES_COLUMNS
    raise ValueError(f"{where}: {n} columns; expected {EXPECTED}")


def _header_columns(names: list[str], where: str) -> list[int]:
    """The order of a header's columns as ROTVEC_COLUMNS or AXES_COLUMNS index them."""
    for expected in (ROTVEC_COLUMNS, AXES_COLUMNS):
        if sorted(names) == sorted(expected):
            return [names.index(c) for c in expected]
    hints = []
    if {"qx", "qy", "qz", "qw"} & set(names):
        hints.append("quaternions are not read: convert them with scipy's "
                     "Rotation.from_quat(q).as_rotvec()")
    if any(n.endswith("_mm") or n.endswith("_deg") or n.endswith("_ms") for n in names):
        hints.append("Dexlab wants seconds, metres and radians")
    hint = f" ({'; '.join(hints)})" if hints else ""
    raise ValueError(f"{where}: columns {','.join(names)}; expected {EXPECTED}{hint}")


def _read_csv(path: Path) -> tuple[np.ndarray, tuple[str, ...], Where]:
    """The table (rows as given), its column names and where each row is in the file."""
    header: list[str] | None = None
    rows: list[list[float]] = []
    lines: list[int] = []
    order: list[int] | None = None
    names: tuple[str, ...] = ()
    for number, raw in enumerate(path.read_text(encoding="utf-8-sig").splitlines(), start=1):
        text = raw.strip()
        if not text or text.startswith("#"):
            continue
        cells = [c.strip() for c in text.split(",")]
        if header is None and not rows and not _numeric(cells[0]):
            header = [c.lower() for c in cells]
            order = _header_columns(header, f"{path} line {number}")
            names = ROTVEC_COLUMNS if len(header) == len(ROTVEC_COLUMNS) else AXES_COLUMNS
            continue
        if not names:
            names = _columns_by_count(len(cells), f"{path} line {number} (no header)")
        if len(cells) != len(names):
            raise ValueError(f"{path} line {number}: {len(cells)} values; the "
                             f"{'header names' if header else 'first row has'} {len(names)}")
        given = header or list(names)
        values = []
        for name, cell in zip(given, cells, strict=True):
            if not _numeric(cell):
                raise ValueError(f"{path} line {number}, column {name}: {cell!r} is not a "
                                 f"number")
            values.append(float(cell))
        rows.append([values[i] for i in order] if order else values)
        lines.append(number)
    table = np.array(rows, dtype=float).reshape(len(rows), len(names) or 1)
    return table, names, lambda i: f"{path} line {lines[i]}"


def _numeric(cell: str) -> bool:
    try:
        float(cell)
    except ValueError:
        return False
    return True


def _read_mcap(path: Path) -> tuple[np.ndarray, tuple[str, ...], Where]:
    """Poses written by write_mcap, or else the frames of the recorder's dmp_demo result."""
    rows: list[list[float]] = []
    recorded: dict | None = None
    with open(path, "rb") as f:
        for _, channel, msg in make_reader(f).iter_messages(topics=[TOPIC, RECORDED_TOPIC]):
            doc = json.loads(msg.data)
            if channel.topic == TOPIC:
                rows.append([doc["t"], *doc["pose"]])
            elif (doc.get("result") or {}).get("kind") == "dmp_demo":
                recorded = doc["result"]  # the last one is the demonstration the job used
    if not rows and recorded is not None:
        rows = [[t, *pose] for t, pose in zip(recorded["times_s"], recorded["frames"],
                                              strict=True)]
    if not rows:
        raise ValueError(f"{path}: no {TOPIC} messages and no recorded dmp_demo result; is it "
                         f"a Dexlab demonstration?")
    if len({len(r) for r in rows}) != 1:
        bad = next(i for i, r in enumerate(rows) if len(r) != len(rows[0]))
        raise ValueError(f"{path} message {bad}: {len(rows[bad]) - 1} pose numbers, message 0 "
                         f"has {len(rows[0]) - 1}")
    names = _columns_by_count(len(rows[0]), f"{path} message 0")
    return np.array(rows, dtype=float), names, lambda i: f"{path} message {i}"


def _read_npy(path: Path) -> tuple[np.ndarray, tuple[str, ...], Where]:
    table = np.load(path, allow_pickle=False)
    if table.ndim != 2 or not np.issubdtype(table.dtype, np.number):
        raise ValueError(f"{path}: a {table.dtype} array of shape {table.shape}; expected a "
                         f"numeric (T, 7) or (T, 10) array of {EXPECTED}")
    names = _columns_by_count(table.shape[1], f"{path}")
    return table.astype(float), names, lambda i: f"{path} row {i}"


READERS: dict[str, Callable[[Path], tuple[np.ndarray, tuple[str, ...], Where]]] = {
    ".csv": _read_csv, ".txt": _read_csv, ".npy": _read_npy, ".mcap": _read_mcap}


def load_trajectory(path: Path | str) -> tuple[np.ndarray, np.ndarray]:
    """Times (s, from 0) and poses (T, 9: m, then two rotation axes) from an .mcap, .csv or
    .npy file, checked: a ValueError names the line or row and the likely mistake."""
    path = Path(path)
    read = READERS.get(path.suffix.lower())
    if read is None:
        raise ValueError(f"{path}: not a demonstration file; give a {', '.join(READERS)} file")
    table, names, where = read(path)
    if len(table) < 2:
        raise ValueError(f"{path}: {len(table)} data row{'s' * (len(table) != 1)}; a "
                         f"demonstration needs at least 2")
    bad = np.argwhere(~np.isfinite(table))
    if len(bad):
        i, j = bad[0]
        raise ValueError(f"{where(i)}, column {names[j]}: {table[i, j]} is not a finite number")
    times = table[:, 0].tolist()
    if problem := times_problem(times):
        raise ValueError(f"{where(problem[0])}: {problem[1]}")
    pose = table[:, 1:]
    if pose.shape[1] == 6:
        turns = np.linalg.norm(pose[:, 3:], axis=1)
        over = np.flatnonzero(turns > math.pi + 1e-9)
        if len(over):
            raise ValueError(f"{where(over[0])}: the rotation vector (rx, ry, rz) turns "
                             f"{turns[over[0]]:.3g} rad, more than pi: degrees? Dexlab wants "
                             f"radians")
        rot = Rotation.from_rotvec(pose[:, 3:]).as_matrix()
        pose = np.column_stack([pose[:, :3], rot[:, :, 0], rot[:, :, 1]])
    if problem := poses_problem(pose.tolist(), times):
        raise ValueError(f"{where(problem[0])}: {problem[1]}")
    return table[:, 0] - table[0, 0], pose


def thin(times: np.ndarray, max_hz: float = MAX_RATE_HZ) -> np.ndarray:
    """Indices of the rows to keep so that kept rows are at least 1/max_hz apart (the first
    and the last always kept)."""
    keep = [0]
    for i in range(1, len(times)):
        if times[i] - times[keep[-1]] >= 1.0 / max_hz - 1e-9:
            keep.append(i)
    if keep[-1] != len(times) - 1:
        keep.append(len(times) - 1)
    return np.asarray(keep)


def motion_from_file(path: Path | str) -> OperatorMotion:
    """The operator motion a demonstration file gives (s, m, rad; rows thinned to at most
    MAX_RATE_HZ), or a ValueError naming the line or row and the likely mistake."""
    times, poses = load_trajectory(path)
    keep = thin(times)
    try:
        return OperatorMotion(times_s=times[keep].tolist(), poses=poses[keep].tolist())
    except ValidationError as exc:
        first = exc.errors()[0]
        field = ".".join(str(p) for p in first["loc"])
        raise ValueError(f"{path}: {field}: {first['msg'].removeprefix('Value error, ')}"
                         ) from None
