"""`dexlab`: run the services, submit and watch jobs, query the store, reproduce the papers."""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import time
from datetime import datetime
from pathlib import Path
from typing import Any

from schemas.keys import DEFAULT_ENDPOINT, DEFAULT_PREFIX


def _connect_args(p: argparse.ArgumentParser, data: bool = False) -> None:
    p.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                   help=f"router endpoint (default {DEFAULT_ENDPOINT}); repeatable")
    p.add_argument("--prefix", default=DEFAULT_PREFIX, help="key-expression prefix")
    p.add_argument("--config", type=Path, default=None, help="a zenoh JSON5 config file")
    if data:
        p.add_argument("--data", type=Path, default=Path("dexlab-data"), help="state directory")


def _endpoints(args: argparse.Namespace) -> list[str]:
    return args.connect or [DEFAULT_ENDPOINT]


def _set_path(doc: dict[str, Any], dotted: str, raw: str) -> None:
    """`a.b=3` into doc['a']['b'] = 3 (values parsed as JSON when they are JSON)."""
    try:
        value = json.loads(raw)
    except json.JSONDecodeError:
        value = raw
    parts = dotted.split(".")
    for part in parts[:-1]:
        doc = doc.setdefault(part, {})
    doc[parts[-1]] = value


def _print(obj: Any) -> None:
    if hasattr(obj, "model_dump"):
        obj = obj.model_dump(mode="json")
    print(json.dumps(obj, indent=2))


def cmd_up(args: argparse.Namespace) -> None:
    from bus import wait_for_signal
    from services.stack import Stack

    n = args.workers or os.cpu_count() or 1
    stack = Stack(data_dir=args.data, endpoint=args.listen, workers=n, prefix=args.prefix,
                  router_in_process=False, config_file=args.config,
                  orchestrators=args.orchestrators)
    print(f"starting router on {args.listen}, {args.orchestrators} orchestrator shard(s), "
          f"store, recorder, {n} workers (data in {args.data})", flush=True)
    try:
        stack.start()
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
    elif name == "orchestrator":
        from orchestrator.service import main as orch_main
        from orchestrator.shards import Shard

        orch_main(_endpoints(args), args.data, args.prefix, args.config, Shard.parse(args.shard))
    elif name == "store":
        from services.store.service import main as store_main

        store_main(_endpoints(args), args.data, args.prefix, args.config)
    elif name == "recorder":
        from services.recorder import main as rec_main

        rec_main(_endpoints(args), args.data, args.prefix, args.config, args.max_open)
    elif name == "worker":
        from workers.runtime import main as worker_main

        kinds = args.kinds.split(",") if args.kinds else None
        worker_main(_endpoints(args), args.prefix, kinds, args.config)


def _client(args: argparse.Namespace):
    from client import Client

    return Client(connect=_endpoints(args), prefix=args.prefix, timeout=args.timeout,
                  config_file=args.config)


def cmd_submit(args: argparse.Namespace) -> None:
    source = Path(args.spec)
    doc: dict[str, Any] = (json.loads(source.read_text()) if source.suffix == ".json"
                           else {"kind": args.spec})
    for item in args.param or []:
        key, _, value = item.partition("=")
        _set_path(doc, key, value)
    with _client(args) as dx:
        job = dx.submit(doc)
        print(job.id, flush=True)
        if args.wait:
            status = job.wait(progress=True)
            _print(status)
            if status.state != "done":
                sys.exit(1)


def cmd_jobs(args: argparse.Namespace) -> None:
    with _client(args) as dx:
        if args.id:
            _print(dx.job(args.id).status())
            return
        for s in dx.jobs(limit=args.limit):
            p = s.progress
            print(f"{s.job_id}  {s.kind:16s} {s.state:9s} {p.done}/{p.total} {p.unit:12s} "
                  f"trials={s.trials_done} failed={s.trials_failed}  {s.name}")


def cmd_cancel(args: argparse.Namespace) -> None:
    with _client(args) as dx:
        _print(dx.job(args.id).cancel())


def cmd_store(args: argparse.Namespace) -> None:
    if args.op is None:
        cmd_service(args)
        return
    with _client(args) as dx:
        if args.op == "list":
            for p in dx.store.list(kind=args.kind, table=args.table, limit=args.limit):
                print(f"{p.id}  {p.kind:14s} table={p.table} quality={p.quality}")
        elif args.op == "get":
            _print(dx.store.get(args.target))
        elif args.op == "delete":
            print(dx.store.delete(args.target))
        elif args.op == "lookup":
            target = Path(args.target)
            doc = json.loads(target.read_text() if target.exists() else args.target)
            _print(dx.store.lookup(doc))


def cmd_record(args: argparse.Namespace) -> None:
    from services.recorder import segments, summarize_job

    paths = segments(args.target, args.data / "records")
    if not paths:
        sys.exit(f"error: no recording of {args.target}")
    _print(summarize_job(paths))


def cmd_schemas(args: argparse.Namespace) -> None:
    from schemas.export import write_all

    paths = write_all(args.dir)
    print(f"wrote {len(paths)} JSON Schemas to {args.dir}")


def cmd_secure(args: argparse.Namespace) -> None:
    from services.security import init_profile

    profile = init_profile(args.dir, args.host or None, args.prefix, args.config_dir)
    for service, path in profile.configs().items():
        print(f"{service:13s} {path}")
    print(f"CA certificate: {profile.ca}  (copy each role's config and the CA to its machine)")


def run_dir(base: Path) -> Path:
    """A fresh `runs/<time>/` directory."""
    out = base / datetime.now().strftime("%Y%m%d-%H%M%S")
    n = 1
    while out.exists():
        n += 1
        out = base / f"{datetime.now().strftime('%Y%m%d-%H%M%S')}-{n}"
    out.mkdir(parents=True)
    return out


def cmd_demo(args: argparse.Namespace) -> None:
    from dexlab.demo import run

    out = run_dir(args.out)
    report = run(out, workers=args.workers or os.cpu_count() or 1, port=args.port)
    print(f"report: {report}")


def cmd_bench(args: argparse.Namespace) -> None:
    from dexlab.bench import dispatch

    dispatch([int(n) for n in args.workers.split(",")], args.trials, args.shards, args.port,
             args.json)


def cmd_reproduce(args: argparse.Namespace) -> None:
    import importlib

    module = importlib.import_module(f"dexlab.reproduce.{args.paper}")
    out = run_dir(args.out)
    started = time.monotonic()
    report = module.run(out, quick=args.quick)
    print(f"report: {report}  ({time.monotonic() - started:.0f} s)")


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="dexlab", description=__doc__)
    ap.add_argument("-v", "--verbose", action="store_true")
    sub = ap.add_subparsers(dest="command", required=True)

    p = sub.add_parser("up", help="start router, orchestrator, store, recorder and N workers")
    p.add_argument("--workers", type=int, default=None, help="default: the CPU count")
    p.add_argument("--listen", default=DEFAULT_ENDPOINT)
    p.add_argument("--data", type=Path, default=Path("dexlab-data"))
    p.add_argument("--prefix", default=DEFAULT_PREFIX)
    p.add_argument("--config", type=Path, default=None)
    p.add_argument("--orchestrators", type=int, default=1, metavar="N",
                   help="orchestrator shards, each owning the jobs whose ids hash to it")
    p.set_defaults(fn=cmd_up)

    p = sub.add_parser("router", help="run the zenoh router alone")
    p.add_argument("--listen", action="append", default=None)
    p.add_argument("--config", type=Path, default=None)
    p.set_defaults(fn=cmd_service)
    for name in ("orchestrator", "recorder"):
        p = sub.add_parser(name, help=f"run the {name} alone")
        _connect_args(p, data=True)
        p.set_defaults(fn=cmd_service)
        if name == "orchestrator":
            p.add_argument("--shard", default="0/1", metavar="I/N",
                           help="this process is shard I of N (each has its own SQLite file)")
        if name == "recorder":
            p.add_argument("--max-open", type=int, default=256, help="MCAP files open at once; "
                           "the least recently written is finished first")
    p = sub.add_parser("worker", help="run one worker")
    _connect_args(p)
    p.add_argument("--kinds", default=None, help="comma-separated trial kinds (default: all)")
    p.set_defaults(fn=cmd_service)

    def client_parser(name: str, help_: str) -> argparse.ArgumentParser:
        p = sub.add_parser(name, help=help_)
        _connect_args(p)
        p.add_argument("--timeout", type=float, default=10.0)
        return p

    p = client_parser("submit", "submit a job: FILE.json or a job kind with --param a.b=value")
    p.add_argument("spec")
    p.add_argument("--param", action="append", metavar="PATH=VALUE")
    p.add_argument("--wait", action="store_true", help="wait with a progress bar")
    p.set_defaults(fn=cmd_submit)
    p = client_parser("jobs", "list jobs, or show one")
    p.add_argument("id", nargs="?")
    p.add_argument("--limit", type=int, default=50)
    p.set_defaults(fn=cmd_jobs)
    p = client_parser("cancel", "cancel a job")
    p.add_argument("id")
    p.set_defaults(fn=cmd_cancel)
    p = client_parser("store", "run the primitive store (no OP), or query it (OP)")
    p.add_argument("--data", type=Path, default=Path("dexlab-data"), help="state directory")
    p.add_argument("op", nargs="?", choices=["list", "get", "delete", "lookup"])
    p.add_argument("target", nargs="?", help="id (get/delete) or query JSON / file (lookup)")
    p.add_argument("--kind")
    p.add_argument("--table")
    p.add_argument("--limit", type=int, default=1000)
    p.set_defaults(fn=cmd_store)

    p = sub.add_parser("record", help="inspect MCAP recordings")
    p.add_argument("op", choices=["show"])
    p.add_argument("target", help="a job id or one of its MCAP files: shows all its segments")
    p.add_argument("--data", type=Path, default=Path("dexlab-data"),
                   help="state directory (where a job id's records are)")
    p.set_defaults(fn=cmd_record)
    p = sub.add_parser("schemas", help="write the JSON Schema of every wire model")
    p.add_argument("dir", type=Path)
    p.set_defaults(fn=cmd_schemas)
    p = sub.add_parser("secure", help="generate the secure profile: TLS, passwords, ACL")
    p.add_argument("op", choices=["init"])
    p.add_argument("dir", type=Path)
    p.add_argument("--host", action="append", metavar="NAME_OR_IP",
                   help="a name or address the router is reached by (repeatable; default "
                        "localhost, 127.0.0.1, router)")
    p.add_argument("--prefix", default=DEFAULT_PREFIX)
    p.add_argument("--config-dir", type=Path, default=None,
                   help="where the files will be read from on the target machines (default DIR)")
    p.set_defaults(fn=cmd_secure)
    p = sub.add_parser("demo", help="learn a small ES table on the embedded stack, end to end")
    p.add_argument("--workers", type=int, default=None)
    p.add_argument("--out", type=Path, default=Path("runs"))
    p.add_argument("--port", type=int, default=7447)
    p.set_defaults(fn=cmd_demo)
    p = sub.add_parser("bench", help="measure the platform (dispatch: what one orchestrator feeds)")
    p.add_argument("what", choices=["dispatch"])
    p.add_argument("--workers", default="1,2,4,8", help="null worker counts, comma-separated")
    p.add_argument("--trials", type=int, default=20000, help="counted trials per run")
    p.add_argument("--shards", type=int, default=1, help="orchestrator shards")
    p.add_argument("--port", type=int, default=0,
                   help="first router port of the runs' stacks (default: free ports)")
    p.add_argument("--json", action="store_true", help="end with one JSON line of the summary")
    p.set_defaults(fn=cmd_bench)
    p = sub.add_parser("reproduce", help="reproduce a paper's experiments in simulation")
    p.add_argument("paper", choices=["fuentes", "solak", "novelty"])
    p.add_argument("--quick", action="store_true", help="fewer repetitions (minutes)")
    p.add_argument("--out", type=Path, default=Path("runs"))
    p.set_defaults(fn=cmd_reproduce)
    return ap


def main(argv: list[str] | None = None) -> None:
    args = parser().parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    from bus import DexlabError

    try:
        args.fn(args)
    except DexlabError as exc:
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(2)
    except KeyboardInterrupt:
        sys.exit(130)
