"""`dexlab secure`: write the secure profile (init) or renew its secrets and ACL (rotate)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from dexlab.commands.common import UsageError
from schemas.keys import DEFAULT_PREFIX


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



def add_parsers(sub: Any) -> None:
    """`secure`."""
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
