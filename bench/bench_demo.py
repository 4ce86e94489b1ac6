"""Wall time to learn the demo table with 1 and 2 workers (issue 3, item 11).

    .venv/bin/python bench/bench_demo.py [--generations 40]

Runs `dexlab demo` end to end twice, in this one run, and prints both times and their ratio.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from dexlab.demo import run


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--generations", type=int, default=300)
    ap.add_argument("--port", type=int, default=7480)
    args = ap.parse_args()
    times = {}
    for n in (1, 2):
        with tempfile.TemporaryDirectory() as d:
            t0 = time.perf_counter()
            run(Path(d), workers=n, port=args.port + n, generations=args.generations)
            times[n] = time.perf_counter() - t0
    print(f"demo table, 1 worker:  {times[1]:6.1f} s")
    print(f"demo table, 2 workers: {times[2]:6.1f} s")
    print(f"speed-up 2/1:          {times[1] / times[2]:6.2f}x")


if __name__ == "__main__":
    main()
