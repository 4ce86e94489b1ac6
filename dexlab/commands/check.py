"""`dexlab check executor|learner KIND`: run a kind's contract checks, one line per check, exit
code 1 when any fails."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from dexlab.commands.common import UsageError


def cmd_check(args: argparse.Namespace) -> None:
    from dexlab.checks import executor, learner
    from schemas.params import closest

    checker = executor if args.what == "executor" else learner
    known = checker.known_kinds()
    if args.kind != "all" and args.kind not in known:
        near = closest(args.kind, known)
        what = "trial" if args.what == "executor" else "job"
        raise UsageError(f"{args.kind}: unknown {what} kind; " + (
            f"did you mean {near}?" if near else f"known: {', '.join(known)}, or all"))
    kinds = known if args.kind == "all" else [args.kind]
    stored = learner.stored_primitives(args.data) if args.what == "learner" else {}
    failed = False
    for kind in kinds:
        for outcome in (executor.check(kind) if args.what == "executor"
                        else learner.check(kind, stored)):
            print(outcome.line(), flush=True)
            failed = failed or outcome.problem is not None
    if failed:
        sys.exit(1)


def add_parsers(sub: Any) -> None:
    """`check`."""
    p = sub.add_parser("check", help="run the contract checks of a trial kind's executor or a "
                       "job kind's learner (what a new kind must pass)")
    p.add_argument("what", choices=["executor", "learner"])
    p.add_argument("kind", metavar="KIND", help="a trial kind (executor) or job kind (learner), "
                   "or all")
    p.add_argument("--data", type=Path, default=Path("dexlab-data"),
                   help="learner: the data directory whose stored primitives (a SOM, a DMP, an "
                   "ES table) the kinds that start from one are given (e.g. tests/data/v1; it "
                   "is read from a copy, never changed)")
    p.set_defaults(fn=cmd_check)
