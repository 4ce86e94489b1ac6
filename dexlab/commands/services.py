"""`dexlab up` and the services run alone: router, orchestrator, recorder, dashboard, worker."""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import Any

from dexlab.commands.common import UsageError, connect_args, dashboard_listen, endpoints
from dexlab.serve import ROLES, ServiceArgs, run_until_signal
from schemas.keys import DEFAULT_ENDPOINT, DEFAULT_PREFIX


def cmd_up(args: argparse.Namespace) -> None:
    from bus import wait_for_signal
    from dexlab.stack import Stack

    n = args.workers or os.cpu_count() or 1
    dashboard = dashboard_listen(args.dashboard)
    stack = Stack(data_dir=args.data, endpoint=args.listen, workers=n, prefix=args.prefix,
                  router_in_process=False, config_file=args.config,
                  orchestrators=args.orchestrators, recorders=args.recorders,
                  dashboard=dashboard)
    print(f"starting router on {args.listen}, {args.orchestrators} orchestrator shard(s), "
          f"store, {args.recorders} recorder shard(s), {n} workers"
          f"{', dashboard' if dashboard else ''} "
          f"(data in {args.data})", flush=True)
    try:
        stack.start()
        if stack.dashboard_url:
            print(f"dashboard: {stack.dashboard_url}", flush=True)
        print("dexlab is up; Ctrl-C stops everything", flush=True)
        wait_for_signal()
    finally:
        print("stopping...", flush=True)
        stack.stop()


def cmd_service(args: argparse.Namespace) -> None:
    name = args.command
    if name == "router":
        from services.router import main as router_main

        router_main(args.listen, args.config)
    elif name in ROLES:
        from bus.shards import Shard

        recorder = ({"max_open": args.max_open, "linger_s": args.linger_ms / 1000.0}
                    if name == "recorder" else {})
        run_until_signal(name, ServiceArgs(
            connect=endpoints(args), data_dir=args.data, prefix=args.prefix,
            config_file=args.config, shard=Shard() if name == "store" else Shard.parse(args.shard),
            **recorder))
    elif name == "worker":
        from workers.runtime import main as worker_main

        kinds = args.kinds.split(",") if args.kinds else None
        worker_main(endpoints(args), args.prefix, kinds, args.config)
    elif name == "dashboard":
        from services.dashboard.service import main as dashboard_main

        try:
            dashboard_main(endpoints(args), args.data, args.prefix, args.config, args.listen,
                           args.auth)
        except (OSError, ValueError) as exc:  # a bad --listen or --auth
            raise UsageError(f"dashboard: {exc}") from None



def add_parsers(sub: Any) -> None:
    """`up`, `router`, `orchestrator`, `recorder`, `dashboard` and `worker`."""
    p = sub.add_parser("up", help="start router, orchestrator, store, recorder and N workers")
    p.add_argument("--workers", type=int, default=None, help="default: the CPU count")
    p.add_argument("--listen", default=DEFAULT_ENDPOINT)
    p.add_argument("--data", type=Path, default=Path("dexlab-data"))
    p.add_argument("--prefix", default=DEFAULT_PREFIX)
    p.add_argument("--config", type=Path, default=None)
    p.add_argument("--orchestrators", type=int, default=1, metavar="N",
                   help="orchestrator shards, each owning the jobs whose ids hash to it")
    p.add_argument("--recorders", type=int, default=1, metavar="N",
                   help="recorder shards, each writing the jobs whose ids hash to it")
    p.add_argument("--dashboard", default=None, metavar="HOST:PORT|off",
                   help="where the web dashboard serves its page (default 127.0.0.1:8080, or a "
                        "free port if that one is taken; the URL is printed)")
    p.set_defaults(fn=cmd_up)

    p = sub.add_parser("router", help="run the zenoh router alone")
    p.add_argument("--listen", action="append", default=None)
    p.add_argument("--config", type=Path, default=None)
    p.set_defaults(fn=cmd_service)
    for name in ("orchestrator", "recorder"):
        p = sub.add_parser(name, help=f"run the {name} alone")
        connect_args(p, data=True)
        p.set_defaults(fn=cmd_service)
        if name == "orchestrator":
            p.add_argument("--shard", default="0/1", metavar="I/N",
                           help="this process is shard I of N (each has its own SQLite file)")
        if name == "recorder":
            p.add_argument("--shard", default="0/1", metavar="I/N",
                           help="this process is recorder shard I of N: it writes the jobs "
                                "whose ids hash to it")
            p.add_argument("--max-open", type=int, default=256, help="MCAP files open at once; "
                           "the least recently written is finished first")
            p.add_argument("--linger-ms", type=float, default=200.0, help="start writing a "
                           "burst of messages this long after its first (0: at once)")
    p = sub.add_parser("dashboard", help="serve the live web dashboard of a deployment")
    connect_args(p, data=True)
    p.add_argument("--listen", default="127.0.0.1:8080", metavar="HOST:PORT",
                   help="where the page is served (default 127.0.0.1:8080)")
    p.add_argument("--auth", type=Path, default=None, metavar="FILE",
                   help="require HTTP basic auth with the user:password in FILE (also: "
                        "$DEXLAB_DASHBOARD_AUTH, or the secure profile's dashboard-auth.txt "
                        "beside --config)")
    p.set_defaults(fn=cmd_service)
    p = sub.add_parser("worker", help="run one worker")
    connect_args(p)
    p.add_argument("--kinds", default=None, help="comma-separated trial kinds (default: all)")
    p.set_defaults(fn=cmd_service)
