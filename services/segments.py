"""How the recorder names a job's segment files, in a module of its own so the recorder, its
records API and the dashboard's feed all read them with one rule and none imports another."""

from __future__ import annotations

import glob
import re
from pathlib import Path

_SEGMENT = re.compile(r"(?P<job>.+?)(?:\.part(?P<n>\d+))?\.mcap")
"""A segment file's name: `<job>.mcap`, then `<job>.part2.mcap`, ..."""


def segments(target: str | Path, records: Path) -> list[Path]:
    """Every segment file of one job, in order: `target` is one of them or the job's id (then
    looked up in `records`)."""
    path = Path(target)
    if path.suffix == ".mcap":
        m = _SEGMENT.fullmatch(path.name)
        job_id, directory = (m["job"] if m else path.stem), path.parent
    else:
        job_id, directory = str(target), records
    found = []
    for p in directory.glob(f"{glob.escape(job_id)}*.mcap"):
        m = _SEGMENT.fullmatch(p.name)
        if m and m["job"] == job_id:
            found.append((int(m["n"] or 1), p))
    return [p for _, p in sorted(found)]
