"""`dexlab submit`, `jobs` and `cancel`: jobs of a running deployment."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from dexlab.commands.common import (
    UsageError,
    client_parser,
    open_client,
    print_json,
    warn_extrapolated,
)
from dexlab.commands.specs import job_kinds, kind_help, kinds_help, spec_doc


def _row(s: Any) -> str:
    """One line of a job's status, as `dexlab jobs` lists it, then its learner's message (a
    DMP job's task error, a stop's reason) when it has one."""
    p = s.progress
    return (f"{s.job_id}  {s.kind:16s} {s.state:9s} {p.done}/{p.total} {p.unit:12s} "
            f"trials={s.trials_done} failed={s.trials_failed}  {s.name}"
            + (f"  [{p.message}]" if p.message else ""))


def _show_status(s: Any) -> None:
    """A job's status for people: its row, its error, its result."""
    print(_row(s))
    if s.error:
        print(f"error: {s.error}")
    if s.result is not None:
        print("result: " + json.dumps(s.result, indent=2))


def _demo_options(doc: dict[str, Any], args: argparse.Namespace) -> None:
    """--demo FILE and --keep-failed: a dmp_demonstrate job's operator motion from a
    demonstration file, checked here (a bad file is one line naming its row) before sending."""
    if not (args.demo or args.keep_failed):
        return
    if doc.get("kind") != "dmp_demonstrate":
        raise UsageError("--demo and --keep-failed: options of dmp_demonstrate jobs")
    if args.demo:
        from client.demonstrations import motion_from_file

        try:
            motion = motion_from_file(args.demo)
        except (OSError, ValueError) as exc:
            raise UsageError(f"--demo: {exc}") from None
        doc["motion"] = motion.model_dump(mode="json", exclude_unset=True)
    if args.keep_failed:
        doc["keep_failed"] = True


def cmd_submit(args: argparse.Namespace) -> None:
    if args.help:
        if args.spec in job_kinds():
            print(kind_help(args.spec))
        else:
            args.print_help()
            print(f"\n{kinds_help()}")
        return
    if args.spec is None:
        raise UsageError("submit: give a job kind, FILE.json or inline JSON (`dexlab submit "
                         "--help` lists the kinds)")
    doc = spec_doc(args)
    _demo_options(doc, args)
    with open_client(args) as dx:
        job = dx.submit(doc)
        if args.json and not args.wait:
            print_json({"job_id": job.id}, args)
            return
        print(job.id, file=sys.stderr if args.json else sys.stdout, flush=True)
        if not args.wait:
            return
        status = job.wait(progress=True)
        applied = _applied(status)
        if applied is not None:
            warn_extrapolated(applied.lookup)
        if args.json:
            print_json(applied if applied is not None else status, args)
        else:
            _show_status(status)
        if status.state != "done":
            sys.exit(1)


def _applied(status: Any) -> Any:
    """A finished `es_apply` job's `EsApplyResult` (its one document), else None."""
    from schemas.es_lookup import EsApplyResult

    if status.kind != "es_apply" or status.state != "done" or not status.result:
        return None
    return EsApplyResult.model_validate(status.result)


def cmd_jobs(args: argparse.Namespace) -> None:
    with open_client(args) as dx:
        if args.id:
            status = dx.job(args.id).status()
            if args.json:
                print_json(status, args)
            else:
                _show_status(status)
            return
        jobs = dx.jobs(limit=args.limit)
        if args.json:
            print_json(jobs, args)
        else:
            print("\n".join(_row(s) for s in jobs))


def cmd_cancel(args: argparse.Namespace) -> None:
    with open_client(args) as dx:
        reply = dx.job(args.id).cancel()
        if args.json:
            print_json(reply, args)
        else:
            print(f"{reply.job_id}  {reply.state}")



def add_parsers(sub: Any) -> None:
    """`submit`, `jobs` and `cancel`."""
    p = client_parser(sub, "submit", "submit a job: a job kind with --param NAME=VALUE, "
                      "FILE.json or inline JSON", add_help=False)
    p.add_argument("-h", "--help", action="store_true",
                   help="show this help (with KIND: that kind's parameters) and exit")
    p.add_argument("spec", nargs="?", metavar="KIND|FILE.json|JSON",
                   help="a job kind (below), a JSON spec file, or the spec as inline JSON")
    p.add_argument("--param", action="append", metavar="NAME=VALUE")
    p.add_argument("--wait", action="store_true", help="wait with a progress bar (on stderr)")
    p.add_argument("--demo", type=Path, metavar="FILE", help=(
        "dmp_demonstrate: the operator motion from a demonstration file: CSV with a header "
        "t,x,y,z,rx,ry,rz (rotation vector) or t,x,y,z,ax_x,ax_y,ax_z,ay_x,ay_y,ay_z (the "
        "rotation's first two axes), .npy in that order, or a Dexlab MCAP; units: seconds, "
        "metres, radians"))
    p.add_argument("--keep-failed", action="store_true", help=(
        "dmp_demonstrate: store the DMP of a demonstration that lost its grasp too, marked "
        "failed (the job still ends failed)"))
    p.set_defaults(fn=cmd_submit, print_help=p.print_help)
    p = client_parser(sub, "jobs", "list jobs, or show one")
    p.add_argument("id", nargs="?")
    p.add_argument("--limit", type=int, default=50)
    p.set_defaults(fn=cmd_jobs)
    p = client_parser(sub, "cancel", "cancel a job")
    p.add_argument("id")
    p.set_defaults(fn=cmd_cancel)
