"""`dexlab schemas`: the JSON Schema of every wire model, written to a directory."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any


def cmd_schemas(args: argparse.Namespace) -> None:
    from schemas.export import write_all

    paths = write_all(args.dir)
    print(f"wrote {len(paths)} JSON Schemas to {args.dir}")



def add_parsers(sub: Any) -> None:
    """`schemas`."""
    p = sub.add_parser("schemas", help="write the JSON Schema of every wire model")
    p.add_argument("dir", type=Path)
    p.set_defaults(fn=cmd_schemas)
