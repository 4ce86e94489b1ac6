"""`dexlab store`: run the primitive store, query it, or verify its file offline."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from dexlab.commands.common import (
    UsageError,
    client_parser,
    json_arg,
    open_client,
    print_json,
    warn_extrapolated,
)
from dexlab.commands.services import cmd_service


def cmd_store(args: argparse.Namespace) -> None:
    if args.op is None:
        cmd_service(args)
        return
    if args.op == "verify":
        _store_verify(args)
        return
    if args.op != "list" and not args.target:
        raise UsageError(f"store {args.op}: give " + (
            "the query as inline JSON or a JSON file" if args.op == "lookup" else "an id"))
    doc = json_arg(args.target, "lookup") if args.op == "lookup" else None
    if args.op == "lookup" and not isinstance(doc, dict):
        raise UsageError('lookup: a query is a JSON object with a "method"')
    with open_client(args) as dx:
        if args.op == "list":
            prims = dx.store.list(kind=args.kind, table=args.table, limit=args.limit)
            if args.json:
                print_json(prims, args)
            else:
                print("\n".join(f"{p.id}  {p.kind:14s} table={p.table} quality={p.quality}"
                                for p in prims))
        elif args.op == "get":
            print_json(dx.store.get(args.target), args)
        elif args.op == "delete":
            deleted = dx.store.delete(args.target)
            if args.json:
                print_json({"id": args.target, "deleted": deleted}, args)
            else:
                print(f"deleted {args.target}" if deleted else f"no primitive {args.target}")
        elif args.op == "lookup":
            answer = dx.store.lookup(doc)
            warn_extrapolated(answer)
            print_json(answer, args)


def _store_verify(args: argparse.Namespace) -> None:
    """Read `--data`'s primitive store file offline: list the rows the store passes over (id
    and reason); exit code 1 when there are any."""
    import sqlite3

    from services.store.verify import verify_store

    try:
        report = verify_store(args.data / "primitives.sqlite")
    except (OSError, ValueError, sqlite3.Error) as exc:
        sys.exit(f"dexlab: {exc}")
    if args.json:
        print_json(report, args)
    else:
        print("\n".join([f"{d['id']}  {d['reason']}" for d in report["damaged"]]
                        + [f"{n['id']}  written by a newer Dexlab (data version {n['version']}): "
                           "kept, not served" for n in report["newer"]]
                        + [f"{report['rows']} rows, {len(report['damaged'])} damaged, "
                           f"{len(report['newer'])} of a newer data version"]))
    if report["damaged"]:
        sys.exit(1)



def add_parsers(sub: Any) -> None:
    """`store`."""
    p = client_parser(sub, "store", "run the primitive store (no OP), or query it (OP)")
    p.add_argument("--data", type=Path, default=Path("dexlab-data"), help="state directory")
    p.add_argument("op", nargs="?", choices=["list", "get", "delete", "lookup", "verify"],
                   help="verify reads --data's store file offline and lists the rows it "
                   "cannot serve (exit code 1 when there are any)")
    p.add_argument("target", nargs="?", help="id (get/delete), or the query (lookup) as "
                   "inline JSON or a JSON file")
    p.add_argument("--kind")
    p.add_argument("--table")
    p.add_argument("--limit", type=int, default=1000)
    p.set_defaults(fn=cmd_store)
