"""`dexlab`: run the services, submit and watch jobs, query the store, reproduce the papers."""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import textwrap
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


class UsageError(Exception):
    """A mistake on the command line: reported as one line on stderr, exit code 2."""


def _set_path(doc: dict[str, Any], item: str) -> None:
    """`a.b=3` into doc['a']['b'] = 3 (values parsed as JSON when they are JSON)."""
    dotted, eq, raw = item.partition("=")
    if not eq or not dotted:
        raise UsageError(f"--param {item!r}: give NAME=VALUE, e.g. goal.pose='[25,0,0,0,0,0]'")
    try:
        value = json.loads(raw)
    except json.JSONDecodeError:
        value = raw
    parts = dotted.split(".")
    for i, part in enumerate(parts[:-1]):
        doc = doc.setdefault(part, {})
        if not isinstance(doc, dict):
            raise UsageError(f"{'.'.join(parts[:i + 1])}: set to a value, so it has no "
                             f"{parts[i + 1]!r}")
    doc[parts[-1]] = value


def _short(text: str, limit: int = 80) -> str:
    """`text` cut to `limit` characters for an error message."""
    return text if len(text) <= limit else f"{text[:limit - 3]}..."


def _is_file(text: str) -> bool:
    """Whether `text` names a file (False for what cannot be a path, such as a long string)."""
    try:
        return Path(text).is_file()
    except (OSError, ValueError):
        return False


def _json_arg(text: str, what: str) -> Any:
    """Inline JSON (its first non-space character is `{` or `[`) or the path of a JSON file."""
    inline = text.lstrip()[:1] in ("{", "[")
    if not inline and not _is_file(text):
        raise UsageError(f"{what}: no file {_short(text)!r} (give inline JSON or a JSON file)")
    try:
        return json.loads(text if inline else Path(text).read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise UsageError(f"{what}: not valid JSON ({exc})") from None
    except OSError as exc:
        raise UsageError(f"{what}: cannot read {text!r}: {exc.strerror}") from None


def _plain(obj: Any) -> Any:
    """JSON-able data of a model, a list of models, or plain data."""
    if isinstance(obj, list):
        return [_plain(o) for o in obj]
    return obj.model_dump(mode="json") if hasattr(obj, "model_dump") else obj


def _print(obj: Any, args: argparse.Namespace | None = None) -> None:
    """One JSON document on stdout: one line with --json, indented for people otherwise."""
    compact = args is not None and getattr(args, "json", False)
    print(json.dumps(_plain(obj), indent=None if compact else 2), flush=True)


def _note(text: str) -> None:
    """A line for people on stderr (so that stdout stays one JSON document with --json)."""
    print(text, file=sys.stderr, flush=True)


def _dashboard_listen(option: str | None) -> str | None:
    """`--dashboard` of `up` and `demo`: off, HOST:PORT, or (not given) 127.0.0.1:8080 unless
    that port is taken, then a free one."""
    from services.dashboard.service import default_listen

    return None if option == "off" else option or default_listen()


def cmd_up(args: argparse.Namespace) -> None:
    from bus import wait_for_signal
    from services.stack import Stack

    n = args.workers or os.cpu_count() or 1
    dashboard = _dashboard_listen(args.dashboard)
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
    elif name == "orchestrator":
        from bus.shards import Shard
        from orchestrator.service import main as orch_main

        orch_main(_endpoints(args), args.data, args.prefix, args.config, Shard.parse(args.shard))
    elif name == "store":
        from services.store.service import main as store_main

        store_main(_endpoints(args), args.data, args.prefix, args.config)
    elif name == "recorder":
        from bus.shards import Shard
        from services.recorder import main as rec_main

        rec_main(_endpoints(args), args.data, args.prefix, args.config, args.max_open,
                 args.linger_ms / 1000.0, Shard.parse(args.shard))
    elif name == "worker":
        from workers.runtime import main as worker_main

        kinds = args.kinds.split(",") if args.kinds else None
        worker_main(_endpoints(args), args.prefix, kinds, args.config)
    elif name == "dashboard":
        from services.dashboard.service import main as dashboard_main

        try:
            dashboard_main(_endpoints(args), args.data, args.prefix, args.config, args.listen,
                           args.auth)
        except (OSError, ValueError) as exc:  # a bad --listen or --auth
            raise UsageError(f"dashboard: {exc}") from None


def _client(args: argparse.Namespace):
    from client import Client

    return Client(connect=_endpoints(args), prefix=args.prefix, timeout=args.timeout,
                  config_file=args.config)


def _job_kinds() -> dict[str, Any]:
    """Every job kind of `schemas.jobs.JobSpec`, so a new kind appears here by itself."""
    from schemas.jobs import JobSpec
    from schemas.params import kinds

    return kinds(JobSpec)


def _kinds_help() -> str:
    from schemas.params import summary

    kinds = _job_kinds()
    width = max(map(len, kinds))
    lines = [textwrap.fill(summary(m), 96, initial_indent=f"  {k:<{width}}  ",
                           subsequent_indent=" " * (width + 4)) for k, m in kinds.items()]
    return ("job kinds:\n" + "\n".join(lines) + "\n\n`dexlab submit KIND --help` lists a "
            "kind's parameters; --param NAME=VALUE sets one\n(VALUE is read as JSON when it "
            "parses, else as a string).")


def _kind_help(kind: str) -> str:
    """A kind's parameters: dotted name, type, units, default and description (the schema's)."""
    from schemas.params import params, summary

    model = _job_kinds()[kind]
    rows = params(model)
    width = max(len(p.name) for p in rows)
    lines = [f"usage: dexlab submit {kind} [--param NAME=VALUE ...] [--wait] [--json]", "",
             f"{kind}: {summary(model)}", "",
             "parameters (--param NAME=VALUE; VALUE is JSON where it parses, else a string):"]
    for p in rows:
        shown = json.dumps(p.default)
        default = ("required" if p.required else f"default {shown}" if len(shown) <= 56
                   else "default:")
        units = f" [{p.units}]" if p.units else ""
        lines.append(f"  {p.name:<{width}}  {p.type}{units}  {default}")
        if default == "default:":  # a long default in full, wrapped, never cut
            lines += textwrap.wrap(shown, 96, initial_indent=" " * 8, subsequent_indent=" " * 8)
        if p.description:
            lines += textwrap.wrap(p.description, 96, initial_indent=" " * 6,
                                   subsequent_indent=" " * 6)
        if p.items is not None:
            lines += _item_help(p.items)
    return "\n".join(lines)


def _item_help(model: type) -> list[str]:
    """The fields of a list's items (type, units, default, meaning), under the list."""
    from schemas.params import params, summary

    lines = textwrap.wrap(f"each item, a {model.__name__}: {summary(model)}", 96,
                          initial_indent=" " * 6, subsequent_indent=" " * 8)
    for q in params(model):
        default = "required" if q.required else f"default {json.dumps(q.default)}"
        units = f" [{q.units}]" if q.units else ""
        lines += textwrap.wrap(f"{q.name}: {q.type}{units}, {default}. {q.description}"
                               .rstrip(), 96,
                               initial_indent=" " * 8 + "- ", subsequent_indent=" " * 10)
    return lines


def _unknown(doc: dict[str, Any], valid: set[str], prefix: str = "") -> list[str]:
    """The dotted names in a spec document that its kind does not have."""
    out: list[str] = []
    for key, value in doc.items():
        dotted = f"{prefix}{key}"
        if not prefix and key == "kind":
            continue
        if dotted not in valid:
            out.append(dotted)
        elif isinstance(value, dict) and any(v.startswith(f"{dotted}.") for v in valid):
            out += _unknown(value, valid, f"{dotted}.")
    return out


def _spec_doc(args: argparse.Namespace) -> dict[str, Any]:
    """The job spec of `submit`: a kind name, inline JSON or a JSON file, then --param; an
    unknown kind or parameter is an error naming it and the nearest valid name."""
    from schemas.params import closest, names

    kinds = _job_kinds()
    spec = args.spec
    if spec in kinds:
        doc: Any = {"kind": spec}
    elif spec.lstrip()[:1] in ("{", "[") or spec.endswith(".json") or _is_file(spec):
        doc = _json_arg(spec, "spec")
        if not isinstance(doc, dict):
            raise UsageError("spec: a job spec is a JSON object with a \"kind\"")
    else:
        near = closest(spec, kinds)
        hint = f"did you mean {near}? " if near else ""
        raise UsageError(f"{_short(spec)}: unknown job kind; {hint}(`dexlab submit --help` lists "
                         "them)")
    for item in args.param or []:
        _set_path(doc, item)
    kind = doc.get("kind")
    if kind not in kinds:
        return doc  # the client's validation names the bad kind
    valid = names(kinds[kind])
    problems = []
    for name in _unknown(doc, valid):
        near = closest(name, valid)
        problems.append(f"{name}: unknown parameter; " + (
            f"did you mean {near}?" if near else f"`dexlab submit {kind} --help` lists them"))
    if problems:
        raise UsageError("\n".join(problems))
    return doc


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
        if args.spec in _job_kinds():
            print(_kind_help(args.spec))
        else:
            args.print_help()
            print(f"\n{_kinds_help()}")
        return
    if args.spec is None:
        raise UsageError("submit: give a job kind, FILE.json or inline JSON (`dexlab submit "
                         "--help` lists the kinds)")
    doc = _spec_doc(args)
    _demo_options(doc, args)
    with _client(args) as dx:
        job = dx.submit(doc)
        if args.json and not args.wait:
            _print({"job_id": job.id}, args)
            return
        print(job.id, file=sys.stderr if args.json else sys.stdout, flush=True)
        if not args.wait:
            return
        status = job.wait(progress=True)
        applied = _applied(status)
        if applied is not None:
            _warn_extrapolated(applied.lookup)
        if args.json:
            _print(applied if applied is not None else status, args)
        else:
            _show_status(status)
        if status.state != "done":
            sys.exit(1)


def _applied(status: Any) -> Any:
    """A finished `es_apply` job's `EsApplyResult` (its one document), else None."""
    from schemas.es import EsApplyResult

    if status.kind != "es_apply" or status.state != "done" or not status.result:
        return None
    return EsApplyResult.model_validate(status.result)


def cmd_jobs(args: argparse.Namespace) -> None:
    with _client(args) as dx:
        if args.id:
            status = dx.job(args.id).status()
            if args.json:
                _print(status, args)
            else:
                _show_status(status)
            return
        jobs = dx.jobs(limit=args.limit)
        if args.json:
            _print(jobs, args)
        else:
            print("\n".join(_row(s) for s in jobs))


def cmd_cancel(args: argparse.Namespace) -> None:
    with _client(args) as dx:
        reply = dx.job(args.id).cancel()
        if args.json:
            _print(reply, args)
        else:
            print(f"{reply.job_id}  {reply.state}")


def _warn_extrapolated(answer: Any) -> None:
    """Say on stderr when a lookup answered from outside its table (`extrapolated: true`), with
    how far out where the answer says (the distances are read only if present)."""
    if not getattr(answer, "extrapolated", False):
        return
    far = [f"{label} {value:.3g} {unit} from its nearest entry, {spacing:.3g} between the "
           "entries used"
           for label, value, spacing, unit in (
               ("configuration", getattr(answer, "nearest_config_distance", None),
                getattr(answer, "config_spacing", None), "rad"),
               ("goal", getattr(answer, "nearest_goal_distance", None),
                getattr(answer, "goal_spacing", None), "mm/deg"))
           if isinstance(value, int | float) and isinstance(spacing, int | float)
           and value > spacing]
    why = f" ({'; '.join(far)})" if far else ""
    _note(f"dexlab: warning: the query lies outside the table{why}: the command is "
          "extrapolated, not interpolated")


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
    doc = _json_arg(args.target, "lookup") if args.op == "lookup" else None
    if args.op == "lookup" and not isinstance(doc, dict):
        raise UsageError('lookup: a query is a JSON object with a "method"')
    with _client(args) as dx:
        if args.op == "list":
            prims = dx.store.list(kind=args.kind, table=args.table, limit=args.limit)
            if args.json:
                _print(prims, args)
            else:
                print("\n".join(f"{p.id}  {p.kind:14s} table={p.table} quality={p.quality}"
                                for p in prims))
        elif args.op == "get":
            _print(dx.store.get(args.target), args)
        elif args.op == "delete":
            deleted = dx.store.delete(args.target)
            if args.json:
                _print({"id": args.target, "deleted": deleted}, args)
            else:
                print(f"deleted {args.target}" if deleted else f"no primitive {args.target}")
        elif args.op == "lookup":
            answer = dx.store.lookup(doc)
            _warn_extrapolated(answer)
            _print(answer, args)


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
        _print(report, args)
    else:
        print("\n".join([f"{d['id']}  {d['reason']}" for d in report["damaged"]]
                        + [f"{n['id']}  written by a newer Dexlab (data version {n['version']}): "
                           "kept, not served" for n in report["newer"]]
                        + [f"{report['rows']} rows, {len(report['damaged'])} damaged, "
                           f"{len(report['newer'])} of a newer data version"]))
    if report["damaged"]:
        sys.exit(1)


def cmd_record(args: argparse.Namespace) -> None:
    from schemas.versions import NewerDataError
    from services.recorder import segments, summarize_job

    paths = segments(args.target, args.data / "records")
    if not paths:
        sys.exit(f"dexlab: no recording of {args.target}")
    try:
        _print(summarize_job(paths))
    except NewerDataError as exc:
        sys.exit(f"dexlab: {exc}")


def cmd_watch(args: argparse.Namespace) -> None:
    from services.watch import main as watch_main

    try:
        watch_main(args.job, _endpoints(args), args.prefix, args.config, args.host, args.port)
    except RuntimeError as exc:  # foxglove-sdk could not listen there
        raise UsageError(f"watch: cannot serve on {args.host}:{args.port}: {exc}") from None


def cmd_schemas(args: argparse.Namespace) -> None:
    from schemas.export import write_all

    paths = write_all(args.dir)
    print(f"wrote {len(paths)} JSON Schemas to {args.dir}")


def cmd_secure(args: argparse.Namespace) -> None:
    from services.security import SecureProfile, init_profile, rotate

    if args.op == "rotate":
        profile = SecureProfile(args.dir.resolve())
        if not profile.settings_file.exists():
            raise UsageError(f"secure rotate: {args.dir} holds no profile written by "
                             "`dexlab secure init` (no profile.json)")
        try:
            roles = args.role or (None if not args.certificates else [])
            changed = rotate(profile, roles, args.certificates, args.host or None)
        except ValueError as exc:
            raise UsageError(f"secure rotate: {exc}") from None
        print("\n".join(changed))
        print("copy these to their machines, then restart the router and the roles rotated")
        return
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
    report = run(out, workers=args.workers or os.cpu_count() or 1, port=args.port,
                 dashboard=_dashboard_listen(args.dashboard))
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
        _connect_args(p, data=True)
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
    _connect_args(p, data=True)
    p.add_argument("--listen", default="127.0.0.1:8080", metavar="HOST:PORT",
                   help="where the page is served (default 127.0.0.1:8080)")
    p.add_argument("--auth", type=Path, default=None, metavar="FILE",
                   help="require HTTP basic auth with the user:password in FILE (also: "
                        "$DEXLAB_DASHBOARD_AUTH, or the secure profile's dashboard-auth.txt "
                        "beside --config)")
    p.set_defaults(fn=cmd_service)
    p = sub.add_parser("worker", help="run one worker")
    _connect_args(p)
    p.add_argument("--kinds", default=None, help="comma-separated trial kinds (default: all)")
    p.set_defaults(fn=cmd_service)

    def client_parser(name: str, help_: str, **kw: Any) -> argparse.ArgumentParser:
        p = sub.add_parser(name, help=help_, **kw)
        _connect_args(p)
        p.add_argument("--timeout", type=float, default=10.0)
        p.add_argument("--json", action="store_true",
                       help="print exactly one JSON document on stdout (ids, progress: stderr)")
        return p

    p = client_parser("submit", "submit a job: a job kind with --param NAME=VALUE, FILE.json or "
                      "inline JSON", add_help=False)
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
    p = client_parser("jobs", "list jobs, or show one")
    p.add_argument("id", nargs="?")
    p.add_argument("--limit", type=int, default=50)
    p.set_defaults(fn=cmd_jobs)
    p = client_parser("cancel", "cancel a job")
    p.add_argument("id")
    p.set_defaults(fn=cmd_cancel)
    p = client_parser("store", "run the primitive store (no OP), or query it (OP)")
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

    p = sub.add_parser("record", help="inspect MCAP recordings")
    p.add_argument("op", choices=["show"])
    p.add_argument("target", help="a job id or one of its MCAP files: shows all its segments")
    p.add_argument("--data", type=Path, default=Path("dexlab-data"),
                   help="state directory (where a job id's records are)")
    p.set_defaults(fn=cmd_record)
    p = sub.add_parser("watch", help="serve a running job live to Foxglove (WebSocket)")
    _connect_args(p)
    p.add_argument("job", help="the job's id")
    p.add_argument("--host", default="127.0.0.1", help="address to serve on (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=8765, help="port to serve on (default 8765)")
    p.set_defaults(fn=cmd_watch)
    p = sub.add_parser("schemas", help="write the JSON Schema of every wire model")
    p.add_argument("dir", type=Path)
    p.set_defaults(fn=cmd_schemas)
    p = sub.add_parser("secure", help="generate the secure profile: TLS, passwords, ACL "
                       "(init), or renew its secrets and ACL (rotate); docs/secure.md")
    p.add_argument("op", choices=["init", "rotate"])
    p.add_argument("dir", type=Path)
    p.add_argument("--host", action="append", metavar="NAME_OR_IP",
                   help="a name or address the router is reached by (repeatable; default "
                        "localhost, 127.0.0.1, router; rotate: the hosts given to init)")
    p.add_argument("--role", action="append", metavar="ROLE",
                   help="rotate: give this role a new password (repeatable; default every "
                        "role unless --certificates)")
    p.add_argument("--certificates", action="store_true",
                   help="rotate: a new CA and router certificate")
    p.add_argument("--prefix", default=DEFAULT_PREFIX)
    p.add_argument("--config-dir", type=Path, default=None,
                   help="where the files will be read from on the target machines (default DIR)")
    p.set_defaults(fn=cmd_secure)
    p = sub.add_parser("demo", help="learn a small ES table on the embedded stack, end to end")
    p.add_argument("--workers", type=int, default=None)
    p.add_argument("--out", type=Path, default=Path("runs"))
    p.add_argument("--port", type=int, default=7447)
    p.add_argument("--dashboard", default=None, metavar="HOST:PORT|off",
                   help="where the web dashboard serves its page while the demo runs (default "
                        "127.0.0.1:8080, or a free port if that one is taken)")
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
    except UsageError as exc:
        for line in str(exc).splitlines():
            _note(f"dexlab: {line}")
        sys.exit(2)
    except DexlabError as exc:  # a server's Error, or no router (client.DexlabUnreachable)
        field = f" [{exc.error.field}]" if exc.error.field and exc.error.field not in (
            exc.error.message) else ""
        _note(f"dexlab: {exc.error.message}{field}")
        sys.exit(2)
    except KeyboardInterrupt:
        sys.exit(130)
