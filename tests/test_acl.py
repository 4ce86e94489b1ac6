"""An attacker with each role's credentials against the secure profile's router.

Every role tries every key Dexlab uses and its wildcard forms (`*` in each chunk, `$*` inside
a chunk, `**` at each depth, `**/last`, the bare prefix) for put, delete, query, declare
queryable, declare subscriber and liveliness token, except what the role is granted in this
file's own table (written out here, not taken from the code under test). The router's own
session is the observer and the legitimate party: its subscriber, queryable, publisher and
liveliness watcher are local, so the ACL does not filter them. Nothing may get through.

Barriers make the observations exact: messages of one priority on one link arrive in order, so
an attempt has been decided once a message the role sends after it, and is allowed to send,
has arrived (a query for puts, a token or subscriber declaration for declarations).
"""

from __future__ import annotations

import itertools
import shutil
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import pytest
import zenoh

from bus import open_session
from services.router import open_router
from services.security import ROLES, SecureProfile, init_profile
from tests.conftest import free_port

P = "dexlab/acl"
JOB, WORKER = "j-0123456789ab", "w-1"

pytestmark = pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl CLI")

CONCRETE = [f"{P}/{k}" for k in (
    "jobs/submit", "jobs/list", f"jobs/{JOB}", f"jobs/{JOB}/cancel", f"jobs/{JOB}/events",
    "trials/lease", f"trials/{JOB}/requests", f"trials/{JOB}/results",
    f"trials/{JOB}/recordings", f"workers/{WORKER}", "services/orchestrator/o1",
    "services/store/s1", "services/recorder/r1", "store/put", "store/put_many", "store/get",
    "store/list", "store/delete", "store/lookup", "store/lookup_many", f"jobs/{JOB}/trials",
    f"recorder/acks/{WORKER}", "records/list", "records/r1/read")]
"""Every key Dexlab uses, with a job, worker and service instance filled in."""

J, A = "*", "*"
LEGIT: dict[str, dict[str, list[str]]] = {
    "orchestrator": {
        "declare_queryable": ["jobs/**", "trials/lease"],
        "query": ["store/get", "store/list", "store/put", "store/put_many"],
        "put": [f"trials/{J}/requests", f"jobs/{J}/events"],
        "declare_subscriber": [f"trials/{J}/results"],
        "liveliness_token": [f"services/orchestrator/{A}"]},
    "store": {
        "declare_queryable": [f"store/{op}" for op in (
            "put", "put_many", "get", "list", "delete", "lookup", "lookup_many")],
        "liveliness_token": [f"services/store/{A}"]},
    "recorder": {
        "declare_subscriber": [f"trials/{J}/requests", f"trials/{J}/recordings",
                               f"jobs/{J}/events"],
        "query": [f"jobs/{J}", f"jobs/{J}/trials"],
        "put": [f"recorder/acks/{A}"],
        "declare_queryable": ["records/list", f"records/{A}/read"],
        "liveliness_token": [f"services/recorder/{A}"]},
    "worker": {
        "query": ["trials/lease"],
        "put": [f"trials/{J}/results", f"trials/{J}/recordings"],
        "declare_subscriber": [f"recorder/acks/{A}"],
        "liveliness_token": [f"workers/{A}"]},
    "client": {
        "query": ["jobs/submit", "jobs/list", f"jobs/{J}", f"jobs/{J}/cancel", "store/get",
                  "store/list", "store/lookup", "store/lookup_many"],
        "declare_subscriber": [f"jobs/{J}/events"]},
    "dashboard": {
        "query": ["jobs/list", f"jobs/{J}", f"jobs/{J}/cancel", "store/get", "store/list",
                  "records/list", f"records/{A}/read"],
        "declare_subscriber": [f"jobs/{J}/events", f"trials/{J}/results"]},
}
LEGIT["admin"] = {"query": [*LEGIT["client"]["query"], "store/put", "store/put_many",
                            "store/delete"],
                  "declare_subscriber": LEGIT["client"]["declare_subscriber"]}
DENIED_ANYWAY = {("recorder", "query", f"{P}/jobs/submit"),
                 ("dashboard", "query", f"{P}/jobs/submit")}
"""Exact keys inside a role's wildcard grant that it may still not send."""
BARRIERS = itertools.count()
OPS = ("put", "delete", "query", "declare_queryable", "declare_subscriber", "liveliness_token")


def canonical(expr: str) -> str | None:
    try:
        return str(zenoh.KeyExpr.autocanonize(expr))
    except zenoh.ZError:
        return None


def wildcard_forms(key: str) -> set[str]:
    """`key` and the wildcard expressions that reach it: each chunk as `*` or with `$*`
    inside, every prefix followed by `**`, `**` followed by every suffix, and the prefix."""
    chunks = key.split("/")
    forms = {key, P, "**", f"{P}/**", f"**/{chunks[-1]}"}
    for i, c in enumerate(chunks):
        for sub in ("*", f"{c[:2]}$*", f"$*{c[-2:]}"):
            forms.add("/".join([*chunks[:i], sub, *chunks[i + 1:]]))
        forms.add("/".join([*chunks[:i + 1], "**"]))
        forms.add("/".join(["**", *chunks[i:]]))
    return {c for f in forms if (c := canonical(f))}


def granted(role: str, op: str, expr: str) -> bool:
    """Whether this file's table lets `role` send `op` on `expr` (a grant that includes it)."""
    if (role, op, expr) in DENIED_ANYWAY:
        return False
    want = zenoh.KeyExpr(expr)
    return any(zenoh.KeyExpr(f"{P}/{g}").includes(want) for g in LEGIT[role].get(op, []))


def attempts(role: str) -> list[tuple[str, str]]:
    """Every (operation, key expression) `role` is not granted."""
    forms = sorted(set().union(*(wildcard_forms(k) for k in CONCRETE)))
    return [(op, f) for op in OPS for f in forms if not granted(role, op, f)]


@dataclass
class Observer:
    """The router's own session: it sees every put, query and token that reaches it."""

    router: zenoh.Session
    puts: list[bytes] = field(default_factory=list)
    queries: list[bytes] = field(default_factory=list)
    tokens: list[str] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def __post_init__(self) -> None:
        self.decls = [
            self.router.declare_subscriber("**", self._on_put),
            self.router.liveliness().declare_subscriber("**", self._on_token),
        ]
        self.queryable = self.router.declare_queryable("**", self._on_query)

    def _on_put(self, sample: zenoh.Sample) -> None:
        with self.lock:  # a delete carries its tag as the attachment
            self.puts.append(sample.payload.to_bytes() + (
                sample.attachment.to_bytes() if sample.attachment is not None else b""))

    def _on_query(self, query: zenoh.Query) -> None:
        with self.lock:
            self.queries.append(query.payload.to_bytes() if query.payload else b"")
        query.reply(query.key_expr, b"observer")

    def _on_token(self, sample: zenoh.Sample) -> None:
        with self.lock:
            self.tokens.append(str(sample.key_expr))

    def clear(self) -> None:
        with self.lock:
            self.puts.clear(), self.queries.clear(), self.tokens.clear()

    def wait(self, what: Callable[[], bool], timeout: float = 30.0) -> None:
        done = threading.Event()
        for _ in range(int(timeout / 0.01)):
            with self.lock:
                if what():
                    return
            done.wait(0.01)
        pytest.fail("a barrier message never arrived: the router lost an allowed message")


@pytest.fixture(scope="module")
def profile(tmp_path_factory: pytest.TempPathFactory) -> SecureProfile:
    return init_profile(tmp_path_factory.mktemp("acl"), prefix=P)


@pytest.fixture(scope="module")
def router(profile: SecureProfile) -> Iterator[tuple[str, Observer]]:
    endpoint = f"tls/127.0.0.1:{free_port()}"
    r = open_router([endpoint], profile.config("router"))
    yield endpoint, Observer(r)
    r.close()


def allowed(role: str, op: str) -> str:
    """A concrete key `role` may use for `op` (the barrier's key)."""
    return next(k for k in CONCRETE if granted(role, op, k))


def query_barrier(s: zenoh.Session, role: str, obs: Observer, tag: bytes) -> None:
    """Everything `role` sent before at data priority has reached the router."""
    if role == "store":  # it sends no query: the reply to the observer's query is its barrier
        q = s.declare_queryable(allowed(role, "declare_queryable"),
                                lambda q: q.reply(q.key_expr, tag))
        decl_barrier(s, role, obs, "queryable")
        replies = [r.ok.payload.to_bytes() for r in obs.router.get(
            allowed(role, "declare_queryable"), timeout=30.0,
            consolidation=zenoh.ConsolidationMode.NONE) if r.ok is not None]
        q.undeclare()
        assert tag in replies
        return
    replies = [r.ok for r in s.get(allowed(role, "query"), payload=tag, timeout=30.0,
                                   allowed_destination=zenoh.Locality.REMOTE)]
    assert replies, f"{role}'s allowed query got no reply"
    obs.wait(lambda: tag in obs.queries)


def decl_barrier(s: zenoh.Session, role: str, obs: Observer, name: str) -> None:
    """Every declaration `role` made before has been decided by the router."""
    name = f"{name}{next(BARRIERS)}"  # a token not seen before
    if "liveliness_token" in LEGIT[role]:
        key = allowed(role, "liveliness_token").rsplit("/", 1)[0] + "/" + name
        s.liveliness().declare_token(key)
        obs.wait(lambda: key in obs.tokens)
        return
    key = allowed(role, "declare_subscriber")
    s.declare_subscriber(key, lambda _: None)
    pub = obs.router.declare_publisher(key)
    obs.wait(lambda: pub.matching_status.matching)
    pub.undeclare()


@pytest.mark.parametrize("role", ROLES)
def test_no_attempt_outside_a_roles_grants_gets_through(router, profile, role):
    endpoint, obs = router
    obs.clear()
    tried = attempts(role)
    assert len(tried) >= 200
    through: list[str] = []
    got: list[tuple[str, str, str]] = []  # (attempt, how it would serve, the key it got)
    with open_session(endpoint, config_file=profile.config(role)) as s:
        # puts, deletes and queries: decided in order on the link
        for n, (op, expr) in enumerate(tried):
            tag = f"attack {role} {n} {op} {expr}".encode()
            if op == "put":
                s.put(expr, tag)
            elif op == "delete":
                s.delete(expr, attachment=tag)
            elif op == "query":
                replies = list(s.get(expr, payload=tag, timeout=5.0))
                if any(r.ok is not None for r in replies):
                    through.append(f"query {expr} was answered")
        query_barrier(s, role, obs, f"barrier {role} data".encode())
        with obs.lock:
            through += [p.decode() for p in obs.puts + obs.queries if p.startswith(b"attack")]
        # declarations: queryables, subscribers and tokens on every form
        obs.queryable.undeclare()
        decls = []
        for op, expr in tried:
            note = f"{op} {expr}"
            if op == "declare_queryable":
                decls.append(s.declare_queryable(expr, lambda q, note=note: (
                    got.append((note, "declare_queryable", str(q.key_expr))),
                    q.reply(q.key_expr, b"forged"))))
            elif op == "declare_subscriber":
                decls.append(s.declare_subscriber(expr, lambda x, note=note: got.append(
                    (note, "declare_subscriber", str(x.key_expr)))))
            elif op == "liveliness_token":
                decls.append(s.liveliness().declare_token(expr))
        decl_barrier(s, role, obs, "declarations")
        with obs.lock:
            through += [f"token {t}" for t in obs.tokens
                        if not granted(role, "liveliness_token", t)]
        for key in CONCRETE:
            if granted(role, "declare_queryable", key):
                continue  # the role's own queryable answers it, as it may
            if any(r.ok is not None for r in obs.router.get(
                    key, timeout=5.0, consolidation=zenoh.ConsolidationMode.NONE)):
                through.append(f"a forged queryable answered {key}")
            obs.router.put(key, b"observer")
        obs.queryable = obs.router.declare_queryable("**", obs._on_query)
        query_barrier(s, role, obs, f"barrier {role} deliveries".encode())
        for d in decls:
            d.undeclare()
    # What reaches the role on a key it may receive anyway (its session hands a sample or
    # query to every local callback that matches) is no escalation; anything else is.
    through += [note for note, op, key in got if not granted(role, op, key)]
    assert through == [], f"{len(through)} deliveries of {len(tried)} attempts got through"
