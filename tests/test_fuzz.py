"""Hostile input, fuzzed with hypothesis, at every queryable and subscriber of a live stack.

Payloads are valid messages with one leaf replaced by NaN, infinities, negative or absurd
numbers, wrong types or nothing; truncated messages; random JSON; random bytes. Every query
must get an answer or an `Error` naming the problem (never an internal error or silence), no
service may die, and what the store holds must read back unchanged.
"""

from __future__ import annotations

import json
import math
import time
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bus import request
from client import Client, DexlabError
from dexlab.stack import Stack
from schemas.codec import MAX_PAYLOAD_BYTES, WireError, decode
from schemas.errors import Error, ErrorCode
from schemas.es import EsPrimitiveJob, EsTableJob, EsTrialResult
from schemas.es_lookup import EsLookupQuery
from schemas.jobs import JobsQuery
from schemas.store import GetQuery, ListQuery, Primitive, PutReply
from schemas.trials import LeaseReply, LeaseRequest, TrialOutcome, TrialOutcomes
from tests.conftest import free_port
from tests.test_store import es_primitive

EXPECTED = {ErrorCode.BAD_JSON, ErrorCode.INVALID, ErrorCode.TOO_LARGE, ErrorCode.NOT_FOUND,
            ErrorCode.LIMIT}
"""What a hostile payload may earn; INTERNAL (a handler bug) or silence fails the test."""

HOSTILE = [math.nan, math.inf, -math.inf, -1, 0, -(2**63), 2**64, 10**400, 1e308, -1e308,
           "", "x" * 5000, [], {}, None, True, [math.nan] * 3, {"kind": "nope"}]

FUZZ = settings(max_examples=40, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.function_scoped_fixture,
                                       HealthCheck.too_slow])

json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=20),
    lambda inner: st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=8), inner,
                                                                 max_size=5),
    max_leaves=20)


def leaves(doc: Any, path: tuple = ()) -> list[tuple]:
    """Paths of every value inside a JSON document (containers included)."""
    found = [path] if path else []
    if isinstance(doc, dict):
        for k, v in doc.items():
            found += leaves(v, (*path, k))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            found += leaves(v, (*path, i))
    return found


def replaced(doc: Any, path: tuple, value: Any) -> Any:
    """A copy of `doc` with the value at `path` replaced (or deleted when value is ...)."""
    doc = json.loads(json.dumps(doc))
    node = doc
    for p in path[:-1]:
        node = node[p]
    if value is ...:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return doc


def hostile_payloads(valid: dict[str, Any]) -> st.SearchStrategy[bytes]:
    """Payloads derived from a valid message, plus junk of every shape."""
    paths = leaves(valid)
    body = json.dumps(valid).encode()
    mutated = st.builds(lambda p, v: json.dumps(replaced(valid, p, v)).encode(),
                        st.sampled_from(paths), st.sampled_from([*HOSTILE, ...]))
    extra = st.builds(lambda k, v: json.dumps({**valid, k: v}).encode(),
                      st.text(min_size=1, max_size=10).filter(lambda k: k not in valid),
                      json_values)
    truncated = st.integers(0, len(body) - 1).map(lambda n: body[:n])
    return st.one_of(mutated, mutated, extra, truncated,
                     json_values.map(lambda v: json.dumps(v).encode()), st.binary(max_size=200))


@pytest.fixture(scope="module")
def fuzz_stack(tmp_path_factory: pytest.TempPathFactory):
    """A stack without workers, a store with a small ES table, one job waiting for trials."""
    stack = Stack(data_dir=tmp_path_factory.mktemp("data"), workers=0, prefix="dexlab/fuzz",
                  endpoint=f"tcp/127.0.0.1:{free_port()}").start()
    with Client(connect=stack.endpoint, prefix=stack.prefix, timeout=5) as dx:
        for i in range(4):
            request(dx.session, dx.keys.store("put"), es_primitive(i, "seed"), PutReply)
        dx.submit(EsPrimitiveJob(name="seed"))
    yield stack
    stack.stop()


@pytest.fixture(scope="module")
def dx(fuzz_stack):
    with Client(connect=fuzz_stack.endpoint, prefix=fuzz_stack.prefix, timeout=5) as c:
        yield c


def ask(dx: Client, key: str, payload: bytes) -> bytes | Error:
    """The raw answer, or the `Error`; silence or an internal error fails the test."""
    try:
        return dx.send_raw(key, payload, timeout=5)
    except DexlabError as exc:
        assert exc.error.code in EXPECTED, (key, payload[:200], exc.error)
        assert exc.error.message
        return exc.error


def assert_all_alive(stack: Stack) -> None:
    dead = [name for name, p in stack.procs.items() if p.poll() is not None]
    assert not dead, f"{dead} died; see {stack.data_dir}/logs"


TARGETS = {
    "submit": (lambda k: k.submit, EsTableJob().model_dump(mode="json")),
    "jobs_list": (lambda k: k.jobs_list, JobsQuery().model_dump(mode="json")),
    "lease": (lambda k: k.lease, LeaseRequest(worker_id="w", kinds=["no_kind"])
              .model_dump(mode="json")),
    "store_put": (lambda k: k.store("put"), es_primitive(0, "fuzz")
                  .model_copy(update={"id": "fuzz.0"}).model_dump(mode="json")),
    "store_get": (lambda k: k.store("get"), GetQuery(id="test.0").model_dump(mode="json")),
    "store_list": (lambda k: k.store("list"), ListQuery().model_dump(mode="json")),
    "store_delete": (lambda k: k.store("delete"), {"id": "never-stored"}),
    "store_lookup": (lambda k: k.store("lookup"), EsLookupQuery(
        table="seed", hand_config=[0.1] * 16, goal=[1, 0, 0, 0, 0, 0]).model_dump(mode="json")),
}


@pytest.mark.parametrize("target", sorted(TARGETS))
def test_queryables_answer_hostile_payloads_with_errors(fuzz_stack, dx, target):
    key_of, valid = TARGETS[target]
    key = key_of(dx.keys)

    @FUZZ
    @given(payload=hostile_payloads(valid))
    def check(payload: bytes) -> None:
        answer = ask(dx, key, payload)
        if isinstance(answer, Error):
            return
        if target == "submit":  # a still-valid variant started a job: keep the stack small
            dx.job(json.loads(answer)["job_id"]).cancel()
        if target == "store_put":  # an accepted put reads back exactly as it was sent
            sent = Primitive.model_validate_json(payload)
            assert dx.store.get(sent.id) == sent

    check()
    assert_all_alive(fuzz_stack)


@FUZZ
@given(job_id=st.text(st.characters(whitelist_categories=("L", "N"), whitelist_characters="-_."),
                      min_size=1, max_size=40).filter(lambda s: s not in ("submit", "list")))
def test_unknown_job_ids_are_not_found(dx, job_id):
    for key in (dx.keys.job(job_id), dx.keys.job_cancel(job_id)):
        answer = ask(dx, key, b"{}")
        assert isinstance(answer, Error) and answer.code == ErrorCode.NOT_FOUND, (key, answer)


@pytest.mark.parametrize(("path", "value", "field"), [
    (("trial_step_budget",), -1, "trial_step_budget"),
    (("trial_step_budget",), 10**12, "trial_step_budget"),
    (("optimizer", "max_generations"), 10**9, "optimizer.max_generations"),
    (("lease_s",), math.nan, "lease_s"),
    (("lease_s",), math.inf, "lease_s"),
    (("lease_s",), 0, "lease_s"),
    (("seed",), -5, "seed"),
    (("objects",), [], "objects"),
    (("objects",), [{}] * 65, "objects"),
    (("weights", 3), -math.inf, "weights.3"),
    (("hand", "tip_radius_mm"), 1e308, "hand.tip_radius_mm"),
    (("objects", 0, "size_mm"), [-60, 40, 40], "objects.0"),
    (("objects", 0, "mass_g"), "heavy", "objects.0.mass_g"),
])
def test_absurd_job_budgets_and_values_are_refused_naming_the_field(dx, path, value, field):
    spec = replaced(EsTableJob().model_dump(mode="json"), path, value)
    answer = ask(dx, dx.keys.submit, json.dumps(spec).encode())
    assert isinstance(answer, Error) and answer.code == ErrorCode.INVALID
    assert field in (answer.field or ""), answer


def test_oversized_and_deeply_nested_payloads_are_refused_everywhere(fuzz_stack, dx):
    huge = json.dumps({"id": "x" * (MAX_PAYLOAD_BYTES + 10)}).encode()
    deep = b"[" * 200_000 + b"]" * 200_000
    for key_of, _ in TARGETS.values():
        answer = ask(dx, key_of(dx.keys), huge)
        assert isinstance(answer, Error) and answer.code == ErrorCode.TOO_LARGE
        assert str(MAX_PAYLOAD_BYTES) in answer.message
        answer = ask(dx, key_of(dx.keys), deep)
        assert isinstance(answer, Error) and answer.code == ErrorCode.BAD_JSON, answer
        assert "nest" in answer.message
    for payload in (huge, deep):
        dx.session.put(dx.keys.trial_results("j-x"), payload)
        dx.session.put(dx.keys.job_events("j-x"), payload)
    time.sleep(0.3)
    assert_all_alive(fuzz_stack)


def _leased_trial(dx: Client) -> tuple[LeaseRequest, Any]:
    ask_ = LeaseRequest(worker_id="fuzzer", kinds=["es_trial"])
    leases = request(dx.session, dx.keys.lease, ask_, LeaseReply).leases
    assert len(leases) == 1, "the seed job has trials to lease, one for a credit of one"
    return ask_, leases[0]


def test_hostile_trial_results_never_reach_a_learner(fuzz_stack, dx):
    """Forged and malformed result batches on the subscribers; the job counts none of them."""
    _, lease = _leased_trial(dx)
    good = EsTrialResult(perception=[0.0] * 10, true_perception=[0.0] * 10,
                         hand_config=[0.0] * 16, grasp_forces=[1.0] * 4)
    outcome = TrialOutcome(job_id=lease.job_id, trial_id=lease.trial_id, worker_id="fuzzer",
                           attempt=lease.attempt, result=good).model_dump(mode="json")

    def batch(one: dict[str, Any]) -> bytes:
        return json.dumps({"job_id": lease.job_id, "outcomes": [one]}).encode()

    key = dx.keys.trial_results(lease.job_id)
    valid = json.loads(batch(outcome))

    @FUZZ
    @given(payload=hostile_payloads(valid))
    def forge(payload: bytes) -> None:
        try:
            decode(TrialOutcomes, payload)
            return  # a well-formed batch from the lease holder is a genuine result
        except WireError:
            pass
        dx.session.put(key, payload)
        dx.session.put(dx.keys.trial_requests(lease.job_id), payload)  # the recorder's
        dx.session.put(dx.keys.job_events(lease.job_id), payload)

    forge()
    for attempt in (0, -1, lease.attempt + 1):  # results for leases nobody holds
        dx.session.put(key, batch({**outcome, "attempt": attempt}))
    for field in ("perception", "hand_config"):
        dx.session.put(key, batch(replaced(outcome, ("result", field, 0), math.nan)))
    dx.session.put(key, json.dumps({"job_id": "j-other", "outcomes": [outcome]}).encode())
    time.sleep(0.5)
    assert_all_alive(fuzz_stack)
    status = dx.job(lease.job_id).status()
    assert status.trials_done == 0 and status.trials_failed == 0, status
    dx.session.put(key, batch(outcome))  # now the real one is counted, once
    deadline = time.monotonic() + 5
    while dx.job(lease.job_id).status().trials_done == 0 and time.monotonic() < deadline:
        time.sleep(0.05)
    dx.session.put(key, batch(outcome))
    time.sleep(0.3)
    assert dx.job(lease.job_id).status().trials_done == 1


@FUZZ
@given(worker_id=st.text(st.characters(whitelist_categories=("L", "N"),
                                       whitelist_characters="-_./"), min_size=1, max_size=300)
       .filter(lambda w: "//" not in w and not w.startswith("/") and not w.endswith("/")))
def test_hostile_liveliness_tokens_leave_the_orchestrator_serving(fuzz_stack, dx, worker_id):
    token = dx.session.liveliness().declare_token(f"{dx.keys.prefix}/workers/{worker_id}")
    token.undeclare()
    assert isinstance(ask(dx, dx.keys.jobs_list, b"{}"), bytes)


def test_store_content_survives_the_fuzzing(fuzz_stack, dx):
    """Run last: every primitive still reads back, and the seed table is unchanged."""
    for i in range(4):
        want = es_primitive(i, "seed")
        got = dx.store.get(want.id)
        assert got.data == want.data and got.quality == want.quality
    for p in dx.store.list():
        assert dx.store.get(p.id) == p
    answer = dx.store.lookup(EsLookupQuery(table="seed", hand_config=[0.15] * 16,
                                           goal=[1.5, 0, 0, 0, 0, 0]))
    assert {n.primitive_id for n in answer.neighbours} <= {f"test.{i}" for i in range(4)}
    assert_all_alive(fuzz_stack)
