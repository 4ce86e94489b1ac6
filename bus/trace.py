"""Timestamps at the steps of a generation's round trip (`bench/bench_round_trip.py --anatomy`).

Off unless `DEXLAB_TRACE_DIR` names a directory when the process starts (or `enable` is called):
then each `mark` appends "<unix ns> <point>" to `<dir>/<pid>.trace`, so the processes of one run
share one clock and their steps can be laid side by side. A disabled mark is one global test.
"""

from __future__ import annotations

import os
import threading
import time
from pathlib import Path
from typing import TextIO

_dir: str | None = os.environ.get("DEXLAB_TRACE_DIR") or None
_file: TextIO | None = None
_lock = threading.Lock()


def enable(directory: str | Path | None) -> None:
    """Mark into `directory` from now on (a process whose environment did not say so); None
    turns tracing off."""
    global _dir, _file
    with _lock:
        if _file is not None:
            _file.close()
        _dir, _file = (None if directory is None else str(directory)), None


def mark(point: str) -> None:
    """Note that this process reached `point` now (when tracing is on)."""
    if _dir is not None:
        _write(f"{time.time_ns()} {point}\n")


def _write(line: str) -> None:
    global _file
    with _lock:
        if _dir is None:  # turned off since `mark` looked
            return
        if _file is None:
            _file = open(os.path.join(_dir, f"{os.getpid()}.trace"), "a",  # noqa: SIM115
                         buffering=1)
        _file.write(line)


def read(directory: str | Path) -> list[tuple[int, str]]:
    """Every mark of every process that traced into `directory`, in time order."""
    marks = []
    for path in Path(directory).glob("*.trace"):
        for line in path.read_text().splitlines():
            t, point = line.split(" ", 1)
            marks.append((int(t), point))
    return sorted(marks)
