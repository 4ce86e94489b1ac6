"""What the command groups share: connection options, the client, JSON arguments and output,
the usage error."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from schemas.keys import DEFAULT_ENDPOINT, DEFAULT_PREFIX


class UsageError(Exception):
    """A mistake on the command line: reported as one line on stderr, exit code 2."""


def connect_args(p: argparse.ArgumentParser, data: bool = False) -> None:
    """--connect, --prefix and --config (and --data with `data`) of a command that joins one."""
    p.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                   help=f"router endpoint (default {DEFAULT_ENDPOINT}); repeatable")
    p.add_argument("--prefix", default=DEFAULT_PREFIX, help="key-expression prefix")
    p.add_argument("--config", type=Path, default=None, help="a zenoh JSON5 config file")
    if data:
        p.add_argument("--data", type=Path, default=Path("dexlab-data"), help="state directory")


def endpoints(args: argparse.Namespace) -> list[str]:
    """The router endpoints given with --connect, else the default one."""
    return args.connect or [DEFAULT_ENDPOINT]


def client_parser(sub: Any, name: str, help_: str, **kw: Any) -> argparse.ArgumentParser:
    """A subcommand that talks to a running deployment through the client library."""
    p = sub.add_parser(name, help=help_, **kw)
    connect_args(p)
    p.add_argument("--timeout", type=float, default=10.0)
    p.add_argument("--json", action="store_true",
                   help="print exactly one JSON document on stdout (ids, progress: stderr)")
    return p


def open_client(args: argparse.Namespace):
    """A client of the deployment the command's options name."""
    from client import Client

    return Client(connect=endpoints(args), prefix=args.prefix, timeout=args.timeout,
                  config_file=args.config)


def short(text: str, limit: int = 80) -> str:
    """`text` cut to `limit` characters for an error message."""
    return text if len(text) <= limit else f"{text[:limit - 3]}..."


def is_file(text: str) -> bool:
    """Whether `text` names a file (False for what cannot be a path, such as a long string)."""
    try:
        return Path(text).is_file()
    except (OSError, ValueError):
        return False


def json_arg(text: str, what: str) -> Any:
    """Inline JSON (its first non-space character is `{` or `[`) or the path of a JSON file."""
    inline = text.lstrip()[:1] in ("{", "[")
    if not inline and not is_file(text):
        raise UsageError(f"{what}: no file {short(text)!r} (give inline JSON or a JSON file)")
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


def print_json(obj: Any, args: argparse.Namespace | None = None) -> None:
    """One JSON document on stdout: one line with --json, indented for people otherwise."""
    compact = args is not None and getattr(args, "json", False)
    print(json.dumps(_plain(obj), indent=None if compact else 2), flush=True)


def note(text: str) -> None:
    """A line for people on stderr (so that stdout stays one JSON document with --json)."""
    print(text, file=sys.stderr, flush=True)



def warn_extrapolated(answer: Any) -> None:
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
    note(f"dexlab: warning: the query lies outside the table{why}: the command is "
          "extrapolated, not interpolated")



def dashboard_listen(option: str | None) -> str | None:
    """`--dashboard` of `up` and `demo`: off, HOST:PORT, or (not given) 127.0.0.1:8080 unless
    that port is taken, then a free one."""
    from services.dashboard.service import default_listen

    return None if option == "off" else option or default_listen()

