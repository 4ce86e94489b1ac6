"""`dexlab record` and `watch`: a job's messages, recorded (MCAP) or live (Foxglove)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from dexlab.commands.common import UsageError, connect_args, endpoints, print_json


def cmd_record(args: argparse.Namespace) -> None:
    from schemas.versions import NewerDataError
    from services.recorder_files import summarize_job
    from services.segments import segments

    paths = segments(args.target, args.data / "records")
    if not paths:
        sys.exit(f"dexlab: no recording of {args.target}")
    try:
        print_json(summarize_job(paths))
    except NewerDataError as exc:
        sys.exit(f"dexlab: {exc}")


def cmd_watch(args: argparse.Namespace) -> None:
    from services.watch import main as watch_main

    try:
        watch_main(args.job, endpoints(args), args.prefix, args.config, args.host, args.port)
    except RuntimeError as exc:  # foxglove-sdk could not listen there
        raise UsageError(f"watch: cannot serve on {args.host}:{args.port}: {exc}") from None



def add_parsers(sub: Any) -> None:
    """`record` and `watch`."""
    p = sub.add_parser("record", help="inspect MCAP recordings")
    p.add_argument("op", choices=["show"])
    p.add_argument("target", help="a job id or one of its MCAP files: shows all its segments")
    p.add_argument("--data", type=Path, default=Path("dexlab-data"),
                   help="state directory (where a job id's records are)")
    p.set_defaults(fn=cmd_record)
    p = sub.add_parser("watch", help="serve a running job live to Foxglove (WebSocket)")
    connect_args(p)
    p.add_argument("job", help="the job's id")
    p.add_argument("--host", default="127.0.0.1", help="address to serve on (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=8765, help="port to serve on (default 8765)")
    p.set_defaults(fn=cmd_watch)
