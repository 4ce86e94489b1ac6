"""The secure profile: per-role zenoh configs with user/password auth, ACL rules and TLS.

`dexlab secure init DIR` writes a test CA and router certificate (openssl CLI), a password
dictionary for the router, and one JSON5 config per role; `dexlab secure rotate DIR` renews
passwords, certificates and the router's ACL. The router refuses sessions without valid
credentials, and its ACL denies by default: each role may send exactly the messages and key
expressions `grants` lists (zenoh applies a rule to a message only when the rule's key
expression includes the message's, so wildcards cannot reach past a grant). The dashboard's
web page gets a user and password of its own (`dashboard-auth.txt`, HTTP basic auth).
docs/secure.md is the threat model.
"""

from __future__ import annotations

import ipaddress
import json
import secrets
import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from schemas.keys import DEFAULT_PREFIX, Keys

ROLES = ("orchestrator", "store", "recorder", "worker", "client", "admin", "dashboard")
"""Every role that opens a session; each has its own username (its ACL subject). `admin` is a
client that may also write the store (delete, import); `client` reads it and runs jobs."""

SERVICES = {"router", *ROLES}

Grant = tuple[tuple[str, ...], tuple[str, ...]]
"""(zenoh ACL messages, key expressions): what one role may send to the router."""

STORE_READS = ("get", "list", "lookup", "lookup_many")
STORE_WRITES = ("put", "put_many", "delete")


def grants(keys: Keys) -> dict[str, list[Grant]]:
    """What each role may send (ingress at the router); everything else is denied.

    A rule covers a message only when the rule's key expression includes the message's, so
    `store/get` allows a query on `store/get` and not one on `store/*` or `**`: a wildcard can
    never reach further than the exact keys listed here. Wildcards in these grants are the ones
    a role needs (a subscriber on every job's results, a token per worker id).
    """
    p, store = keys.prefix, keys.store
    job, cancel = keys.job("*"), keys.job_cancel("*")
    watch_alive: Grant = (("declare_liveliness_subscriber", "liveliness_query"),
                          (keys.all_workers, keys.service("*", "*")))
    client_reads: list[Grant] = [
        (("query",), (keys.submit, keys.jobs_list, job, cancel,
                      *(store(op) for op in STORE_READS))),
        (("declare_subscriber",), (keys.job_events("*"),)),
        watch_alive,
    ]
    return {
        "orchestrator": [
            (("declare_queryable", "reply"), (f"{p}/jobs/**", keys.lease)),
            (("query",), (*(store(op) for op in ("get", "list", "put", "put_many")),)),
            (("put",), (keys.trial_requests("*"), keys.job_events("*"))),
            (("declare_subscriber",), (keys.trial_results("*"),)),
            (("liveliness_token",), (keys.service("orchestrator", "*"),)),
            (("declare_liveliness_subscriber", "liveliness_query"), (keys.all_workers,)),
        ],
        "store": [
            (("declare_queryable", "reply"), tuple(store(op) for op in
                                                   (*STORE_READS, *STORE_WRITES))),
            (("liveliness_token",), (keys.service("store", "*"),)),
        ],
        "recorder": [
            (("declare_subscriber",), (keys.trial_requests("*"), keys.trial_recordings("*"),
                                       keys.job_events("*"))),
            (("query",), (job, keys.job_trials("*"))),
            (("put",), (keys.recording_acks("*"),)),
            (("declare_queryable", "reply"), (keys.records_list, keys.records_read("*"))),
            (("liveliness_token",), (keys.service("recorder", "*"),)),
        ],
        "worker": [
            (("query",), (keys.lease,)),
            (("put",), (keys.trial_results("*"), keys.trial_recordings("*"))),
            (("declare_subscriber",), (keys.recording_acks("*"),)),
            (("liveliness_token",), (keys.worker("*"),)),
            (("declare_liveliness_subscriber", "liveliness_query"),
             (keys.service("recorder", "*"),)),
        ],
        "client": client_reads,
        "admin": [*client_reads, (("query",), tuple(store(op) for op in STORE_WRITES))],
        "dashboard": [
            (("query",), (keys.jobs_list, job, cancel, store("get"), store("list"),
                          keys.records_list, keys.records_read("*"))),
            (("declare_subscriber",), (keys.job_events("*"), keys.trial_results("*"))),
            watch_alive,
        ],
    }


def carve_outs(keys: Keys) -> dict[str, list[Grant]]:
    """Exact keys a role's wildcard grant covers but that it may not send: `jobs/*` (a job's
    status) also includes `jobs/submit`, which the recorder and the dashboard may not query."""
    return {"recorder": [(("query",), (keys.submit,))],
            "dashboard": [(("query",), (keys.submit,))]}

def grant_table(prefix: str = DEFAULT_PREFIX) -> str:
    """The grants as a Markdown table (docs/secure.md holds it; a test keeps them equal)."""
    strip = len(prefix) + 1
    rows = ["| role | may send | on (under the prefix) |", "|---|---|---|"]
    for table, word in ((grants(Keys(prefix)), ""), (carve_outs(Keys(prefix)), "never ")):
        for role, role_grants in table.items():
            for messages, key_exprs in role_grants:
                keys = ", ".join(f"`{k[strip:]}`" for k in key_exprs)
                rows.append(f"| {role} | {word}{', '.join(messages)} | {keys} |")
    return "\n".join(rows)


ALL_MESSAGES = ("put", "delete", "declare_subscriber", "query", "declare_queryable", "reply",
                "liveliness_token", "declare_liveliness_subscriber", "liveliness_query")
"""Every message kind zenoh's ACL filters."""


def access_control(prefix: str = DEFAULT_PREFIX) -> dict[str, Any]:
    """The router's `access_control` section: deny by default, each role's grants allowed on
    ingress, its carve-outs denied (a deny wins), and egress open (what a session receives is
    what it asked for, and every ask passed ingress)."""
    keys = Keys(prefix)
    rules: list[dict[str, Any]] = [{"id": "egress", "permission": "allow", "flows": ["egress"],
                                    "messages": list(ALL_MESSAGES), "key_exprs": ["**"]}]
    policies: list[dict[str, Any]] = [{"rules": ["egress"], "subjects": list(ROLES)}]
    for permission, table in (("allow", grants(keys)), ("deny", carve_outs(keys))):
        for role, role_grants in table.items():
            ids = []
            for n, (messages, key_exprs) in enumerate(role_grants):
                ids.append(f"{role}-{permission}-{n}")
                rules.append({"id": ids[-1], "permission": permission, "flows": ["ingress"],
                              "messages": list(messages), "key_exprs": list(key_exprs)})
            policies.append({"rules": ids, "subjects": [role]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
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
    def users(self) -> Path:
        """The router's password dictionary (`role:password` lines)."""
        return self.directory / "users.txt"

    @property
    def settings_file(self) -> Path:
        """What `init` was given (prefix, config directory, router hosts), for `rotate`."""
        return self.directory / "profile.json"

    @property
    def settings(self) -> dict[str, Any]:
        return json.loads(self.settings_file.read_text())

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
    elif role not in PEOPLE:
        conf["connect"] = {"timeout_ms": -1}
    return conf


PEOPLE = ("client", "admin")
"""Roles a person uses from a terminal: their sessions fail at once when the router is away."""

DEFAULT_HOSTS = ["localhost", "127.0.0.1", "router"]


def _write_private(path: Path, text: str) -> None:
    path.write_text(text)
    path.chmod(0o600)


def _write_config(profile: SecureProfile, role: str, password: str) -> None:
    meta = profile.settings
    conf = role_config(role, password, Path(meta["config_dir"]), meta["prefix"])
    _write_private(profile.config(role), json.dumps(conf, indent=2))


def init_profile(directory: Path, hosts: list[str] | None = None,
                 prefix: str = DEFAULT_PREFIX, config_dir: Path | None = None) -> SecureProfile:
    """Write certificates, the router's password dictionary and every role's config.

    `config_dir` is where the files will be read from (a container mount, the path on the
    machines they are copied to); by default, where they are written.
    """
    directory = directory.resolve()
    directory.mkdir(parents=True, exist_ok=True)
    hosts = hosts or DEFAULT_HOSTS
    make_certificates(directory, hosts)
    profile = SecureProfile(directory)
    profile.settings_file.write_text(json.dumps({
        "prefix": prefix, "config_dir": str(config_dir or directory), "hosts": hosts}, indent=2))
    passwords = {role: secrets.token_urlsafe(18) for role in ("router", *ROLES)}
    _write_private(profile.users, "".join(f"{r}:{pw}\n" for r, pw in passwords.items()))
    _write_private(profile.dashboard_auth, f"dexlab:{secrets.token_urlsafe(18)}\n")
    for role, password in passwords.items():
        _write_config(profile, role, password)
    return profile


def rotate(profile: SecureProfile, roles: list[str] | None = None,
           certificates: bool = False, hosts: list[str] | None = None) -> list[str]:
    """Give `roles` new passwords (every role when None; none with `[]`), renew the CA and
    router certificate when asked, and rewrite the router's config (this version's ACL).
    Returns the files that changed, each to be copied to its machines; the router must be
    restarted, since zenoh reads its users and ACL only at start."""
    for role in roles or []:
        profile.config(role)  # names the valid roles when one is not
    users = dict(line.split(":", 1) for line in profile.users.read_text().splitlines() if line)
    changed = set(("router", *ROLES) if roles is None else roles)
    for role in changed:
        users[role] = secrets.token_urlsafe(18)
    _write_private(profile.users, "".join(f"{r}:{pw}\n" for r, pw in users.items()))
    for role in changed | {"router"}:
        _write_config(profile, role, users[role])
    out = [str(profile.users), *(str(profile.config(r)) for r in sorted(changed | {"router"}))]
    if certificates:
        settings = profile.settings
        settings["hosts"] = hosts or settings["hosts"]
        profile.settings_file.write_text(json.dumps(settings, indent=2))
        make_certificates(profile.directory, settings["hosts"])
        out += [str(profile.ca), str(profile.directory / "router.pem"),
                str(profile.directory / "router.key")]
    return out
