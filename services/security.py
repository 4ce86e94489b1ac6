"""The secure profile: per-role zenoh configs with user/password auth, ACL rules and TLS.

`dexlab secure init DIR` writes a test CA and router certificate (openssl CLI), a password
dictionary for the router, and one JSON5 config per role. The router refuses sessions without
valid credentials; its ACL lets only the orchestrator write to the store, only workers take
leases and post results, only each service declare the queryables it owns, and the dashboard
only read and cancel (an explicit deny wins over the default allow, FACTS.md). The dashboard's
web page gets a user and password of its own (`dashboard-auth.txt`, HTTP basic auth).
"""

from __future__ import annotations

import ipaddress
import json
import os
import secrets
import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from schemas.keys import DEFAULT_PREFIX, Keys

ROLES = ("orchestrator", "store", "recorder", "worker", "client", "dashboard")
"""Every role that opens a session; each has its own username (its ACL subject)."""

SERVICES = {"router", *ROLES}


def _deny_rules(keys: Keys) -> list[tuple[str, str, list[str], list[str]]]:
    """(rule id, the one role it does not apply to, messages, key expressions)."""
    p = keys.prefix
    return [
        ("store-write", "orchestrator", ["query"],
         [keys.store("put"), keys.store("put_many"), keys.store("delete")]),
        ("take-lease", "worker", ["query"], [keys.lease]),
        ("post-result", "worker", ["put"], [keys.all_trial_results, keys.all_trial_recordings]),
        ("worker-token", "worker", ["liveliness_token"], [f"{p}/workers/**"]),
        ("serve-store", "store", ["declare_queryable"], [f"{p}/store/**"]),
        ("serve-jobs", "orchestrator", ["declare_queryable"],
         [f"{p}/jobs/**", f"{p}/trials/lease"]),
        ("announce", "orchestrator", ["put"], [keys.all_trial_requests, keys.all_job_events]),
    ]


def _dashboard_denies(keys: Keys) -> list[tuple[str, list[str], list[str]]]:
    """(rule id, messages, key expressions) the dashboard may not send besides every role's
    denies: it reads jobs, the store's get and list, events, results and liveliness, and
    cancels jobs; it submits nothing, writes nothing, serves nothing, holds no token."""
    p = keys.prefix
    return [
        ("dashboard-query", ["query"], [keys.submit, keys.store("lookup"),
                                        keys.store("lookup_many"), f"{p}/trials/**"]),
        ("dashboard-write", ["put", "delete", "declare_queryable", "reply", "liveliness_token"],
         ["**"]),
        ("dashboard-subscribe", ["declare_subscriber"], [keys.all_trial_requests]),
    ]


def access_control(prefix: str = DEFAULT_PREFIX) -> dict[str, Any]:
    """The router's `access_control` section: default allow, explicit denies per role."""
    rules, policies = [], []
    for rule_id, owner, messages, key_exprs in _deny_rules(Keys(prefix)):
        rules.append({"id": rule_id, "permission": "deny", "flows": ["ingress"],
                      "messages": messages, "key_exprs": key_exprs})
        policies.append({"rules": [rule_id], "subjects": [r for r in ROLES if r != owner]})
    for rule_id, messages, key_exprs in _dashboard_denies(Keys(prefix)):
        rules.append({"id": rule_id, "permission": "deny", "flows": ["ingress"],
                      "messages": messages, "key_exprs": key_exprs})
        policies.append({"rules": [rule_id], "subjects": ["dashboard"]})
    return {"enabled": True, "default_permission": "allow", "rules": rules,
            "subjects": [{"id": r, "usernames": [r]} for r in ROLES], "policies": policies}


@dataclass(frozen=True)
class SecureProfile:
    """Paths of a generated profile: the CA, and one zenoh config per service."""

    directory: Path

    @property
    def ca(self) -> Path:
        return self.directory / "ca.pem"

    def config(self, service: str) -> Path:
        """The zenoh config of `service` (router, orchestrator, store, recorder, worker, client)."""
        if service not in SERVICES:
            raise ValueError(f"no role {service!r}; roles: {sorted(SERVICES)}")
        return self.directory / f"{service}.json5"

    def configs(self) -> dict[str, Path]:
        """Every service's config, as `Stack(configs=...)` takes them."""
        return {s: self.config(s) for s in sorted(SERVICES)}

    @property
    def dashboard_auth(self) -> Path:
        """The dashboard page's `user:password` (beside `dashboard.json5`, where
        `dexlab dashboard --config` finds it)."""
        return self.directory / "dashboard-auth.txt"


def _openssl(*args: str, cwd: Path) -> None:
    out = subprocess.run(["openssl", *args], cwd=cwd, capture_output=True, text=True)
    if out.returncode != 0:
        raise RuntimeError(f"openssl {args[0]} failed: {out.stderr.strip()}")


def _is_ip(host: str) -> bool:
    try:
        ipaddress.ip_address(host)
    except ValueError:
        return False
    return True


def make_certificates(directory: Path, hosts: list[str], days: int = 825) -> None:
    """A self-signed test CA and a router certificate for `hosts` (names and IP addresses)."""
    sans = ",".join(f"IP:{h}" if _is_ip(h) else f"DNS:{h}" for h in hosts)
    (directory / "router.ext").write_text(
        f"subjectAltName={sans}\nbasicConstraints=CA:FALSE\n"
        "keyUsage=digitalSignature,keyEncipherment\nextendedKeyUsage=serverAuth\n")
    ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]
    _openssl("req", "-x509", *ec, "-keyout", "ca.key", "-out", "ca.pem", "-days", str(days),
             "-subj", "/CN=dexlab test CA", "-addext", "basicConstraints=critical,CA:TRUE",
             "-addext", "keyUsage=critical,keyCertSign,cRLSign", cwd=directory)
    _openssl("req", *ec, "-keyout", "router.key", "-out", "router.csr", "-subj", "/CN=router",
             cwd=directory)
    _openssl("x509", "-req", "-in", "router.csr", "-CA", "ca.pem", "-CAkey", "ca.key",
             "-CAcreateserial", "-out", "router.pem", "-days", str(days), "-extfile",
             "router.ext", cwd=directory)
    for tmp in ("router.csr", "router.ext", "ca.srl"):
        (directory / tmp).unlink(missing_ok=True)
    for key in ("ca.key", "router.key"):
        (directory / key).chmod(0o600)


def role_config(role: str, password: str, directory: Path, prefix: str = DEFAULT_PREFIX
                ) -> dict[str, Any]:
    """The zenoh config of one role; `directory` is where its files live on its machine.

    Services wait for the router (`connect.timeout_ms: -1`) so start order does not matter;
    the client role fails at once so a person learns the router is unreachable.
    """
    tls: dict[str, Any] = {"root_ca_certificate": str(directory / "ca.pem")}
    conf: dict[str, Any] = {
        "mode": "router" if role == "router" else "client",
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"auth": {"usrpwd": {"user": role, "password": password}},
                      "link": {"tls": tls}},
    }
    if role == "router":
        conf["transport"]["auth"]["usrpwd"]["dictionary_file"] = str(directory / "users.txt")
        tls["listen_private_key"] = str(directory / "router.key")
        tls["listen_certificate"] = str(directory / "router.pem")
        conf["access_control"] = access_control(prefix)
    elif role != "client":
        conf["connect"] = {"timeout_ms": -1}
    return conf


def init_profile(directory: Path, hosts: list[str] | None = None,
                 prefix: str = DEFAULT_PREFIX, config_dir: Path | None = None) -> SecureProfile:
    """Write certificates, the router's password dictionary and every role's config.

    `config_dir` is where the files will be read from (a container mount, the path on the
    machines they are copied to); by default, where they are written.
    """
    directory = directory.resolve()
    directory.mkdir(parents=True, exist_ok=True)
    make_certificates(directory, hosts or ["localhost", "127.0.0.1", "router"])
    passwords = {role: secrets.token_urlsafe(18) for role in ("router", *ROLES)}
    users = directory / "users.txt"
    users.write_text("".join(f"{r}:{pw}\n" for r, pw in passwords.items()))
    users.chmod(0o600)
    profile = SecureProfile(directory)
    profile.dashboard_auth.write_text(f"dexlab:{secrets.token_urlsafe(18)}\n")
    profile.dashboard_auth.chmod(0o600)
    for role, password in passwords.items():
        path = profile.config(role)
        conf = role_config(role, password, config_dir or directory, prefix)
        path.write_text(json.dumps(conf, indent=2))
        os.chmod(path, 0o600)
    return profile
