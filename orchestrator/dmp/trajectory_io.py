"""Demonstrations on disk: MCAP (the record, with timestamps), CSV and NumPy (a user's own).

Rows are `t, x, y, z` and then either the rotation's first two axes (6 numbers, the paper's
pose) or a rotation vector (3 numbers, radians). MCAP files hold one JSON message per pose on
the topic `/dmp/demonstration`, logged at its own timestamp.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer
from scipy.spatial.transform import Rotation

TOPIC = "/dmp/demonstration"
SCHEMA = {"type": "object", "properties": {"t": {"type": "number"},
                                           "pose": {"type": "array", "items": {"type": "number"}}}}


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


def load_trajectory(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Times (s, from 0) and poses (T, 9) from an .mcap, .csv or .npy file."""
    path = Path(path)
    if path.suffix == ".mcap":
        with open(path, "rb") as f:
            rows = [json.loads(msg.data) for _, _, msg in make_reader(f).iter_messages(
                topics=[TOPIC])]
        table = np.array([[r["t"], *r["pose"]] for r in rows])
    elif path.suffix == ".npy":
        table = np.load(path)
    else:
        table = np.loadtxt(path, delimiter=",", comments="#", ndmin=2)
    if table.ndim != 2 or table.shape[1] not in (7, 10) or len(table) < 2:
        raise ValueError(f"{path}: need rows of t, x, y, z and 3 (rotation vector) or 6 "
                         f"(two rotation axes) numbers, at least two rows")
    times, pose = table[:, 0] - table[0, 0], table[:, 1:]
    if pose.shape[1] == 6:
        rot = Rotation.from_rotvec(pose[:, 3:]).as_matrix()
        pose = np.column_stack([pose[:, :3], rot[:, :, 0], rot[:, :, 1]])
    return times, pose
