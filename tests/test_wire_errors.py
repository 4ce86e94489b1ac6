"""Malformed payloads on every queryable get an `Error` naming the problem; services go on."""

from __future__ import annotations

import json
import random
import re

import pytest
import zenoh

from client import Client, DexlabError
from schemas.base import Finite, Wire
from schemas.codec import WireError, _suspect, decode, encode
from schemas.errors import Error, ErrorCode
from schemas.es import EsPrimitiveJob
from schemas.jobs import JobState

BAD_PAYLOADS = [
    (b"not json at all", ErrorCode.BAD_JSON),
    (b"", ErrorCode.BAD_JSON),
    (b"[1, 2, 3]", ErrorCode.INVALID),
    (json.dumps({"kind": "no_such_kind"}).encode(), ErrorCode.INVALID),
    (b"{" + b'"a": 1,' * 200_000 + b'"b": 2}', ErrorCode.TOO_LARGE),
]


@pytest.fixture(scope="module")
def bare_stack(tmp_path_factory: pytest.TempPathFactory):
    """Router, orchestrator, store and recorder; no workers needed to answer queries."""
    from dexlab.stack import Stack
    from tests.conftest import free_port

    st = Stack(services_in_process=True, data_dir=tmp_path_factory.mktemp("data"),
               endpoint=f"tcp/127.0.0.1:{free_port()}", workers=0, prefix="dexlab/test").start()
    yield st
    st.stop()


@pytest.fixture
def dx(bare_stack):
    with Client(connect=bare_stack.endpoint, prefix=bare_stack.prefix, timeout=5) as c:
        yield c


def _queryables(keys) -> list[str]:
    return [keys.submit, keys.jobs_list, keys.lease, keys.job_cancel("j-missing"),
            *(keys.store(op) for op in ("put", "get", "list", "delete", "lookup"))]


@pytest.mark.parametrize(("payload", "code"), BAD_PAYLOADS)
def test_every_queryable_answers_malformed_payloads_with_an_error(dx, payload, code):
    for key in _queryables(dx.keys):
        if key.endswith("cancel"):
            continue  # cancel reads no payload; an unknown job is tested below
        if payload in (b"", b'{"kind": "no_such_kind"}') and key.endswith("list"):
            continue  # for a list, no payload means no filter and any kind is a fine filter
        with pytest.raises(DexlabError) as err:
            dx.send_raw(key, payload)
        assert err.value.code == code, (key, err.value)
    # ... and everything still serves.
    assert dx.jobs() == []
    assert dx.store.list() == []


def test_wrong_types_name_the_field(dx):
    bad = EsPrimitiveJob().model_dump(mode="json")
    bad["goal"]["pose"] = ["a", 0, 0, 0, 0, 0]
    with pytest.raises(DexlabError) as err:
        dx.send_raw(dx.keys.submit, json.dumps(bad).encode())
    assert err.value.code == ErrorCode.INVALID
    assert err.value.error.field == "es_primitive.goal.pose.0"


def test_nan_and_out_of_range_values_are_refused(dx):
    spec = EsPrimitiveJob().model_dump(mode="json")
    spec["optimizer"]["sigma0"] = -1.0
    with pytest.raises(DexlabError) as err:
        dx.send_raw(dx.keys.submit, json.dumps(spec).encode())
    assert "sigma0" in (err.value.error.field or "")
    spec = EsPrimitiveJob().model_dump(mode="json")
    spec["weights"] = [float("nan")] * 10
    with pytest.raises(DexlabError) as err:
        dx.send_raw(dx.keys.submit, json.dumps(spec).encode())  # json emits NaN literally
    assert err.value.code == ErrorCode.INVALID
    assert "weights" in (err.value.error.field or "")


def test_unknown_job_and_primitive_are_not_found(dx):
    with pytest.raises(DexlabError) as err:
        dx.job("j-nope").status()
    assert err.value.code == ErrorCode.NOT_FOUND
    with pytest.raises(DexlabError) as err:
        dx.job("j-nope").cancel()
    assert err.value.code == ErrorCode.NOT_FOUND
    with pytest.raises(DexlabError) as err:
        dx.store.get("nope")
    assert err.value.code == ErrorCode.NOT_FOUND
    assert err.value.error.field == "id"


class _Sample(Wire):
    """A string beside numbers, as a recorded trial's base64 arrays sit beside its floats."""

    blob: str
    x: list[Finite]


@pytest.mark.parametrize("payload, field", [
    (b'{"blob": "a", "x": [1.0, NaN]}', "x.1"),
    (b'{"blob": "a", "x":[-Infinity]}', "x.0"),
    (b'{"blob": "a", "x": [2.0, 3.0,\n 1e999]}', "x.2"),
])
def test_a_non_finite_value_is_refused_with_its_field(payload, field):
    with pytest.raises(WireError) as err:
        decode(_Sample, payload)
    assert err.value.error.field == field


def test_nan_and_infinity_inside_a_string_are_text():
    payload = b'{"blob": "QUJNaNe123+Infinity/e999", "x": [1.0, 2e10, -3.5e-300]}'
    assert not _suspect(payload)  # the fast path: straight to pydantic's JSON parser
    assert decode(_Sample, payload) == _Sample(blob="QUJNaNe123+Infinity/e999",
                                               x=[1.0, 2e10, -3.5e-300])


_NON_FINITE_VALUE = re.compile(rb"(?:^|[:\[,])\s*(?:-?Infinity|NaN|-?[\d.]+[eE]\+?\d{3})")
"""The rule `_suspect` implements, as one (slow) pattern: NaN, Infinity or a number with a
3-digit exponent where a JSON value starts."""


def test_the_suspect_scan_agrees_with_the_rule_on_random_text():
    rng = random.Random(0)
    alphabet = b'0123456789.eE+-NaInfity :[,{}"\n ab'
    for _ in range(50_000):
        payload = bytes(rng.choice(alphabet) for _ in range(rng.randint(1, 14)))
        assert _suspect(payload) == (_NON_FINITE_VALUE.search(payload) is not None), payload


def test_a_wildcard_query_changes_nothing_and_every_queryable_it_reaches_refuses_it(dx):
    """A query on a key expression that names a set (`*`, `**`, `$*`) reaches every matching
    queryable: each refuses it naming `key_expr`, so no put, submit, cancel or lease happens."""
    from tests.test_store import es_primitive

    p, primitive = dx.keys.prefix, encode(es_primitive(7))
    job = dx.submit(EsPrimitiveJob(goal={"pose": [5, 0, 0, 0, 0, 0]}))
    before = ([j.job_id for j in dx.jobs()], dx.store.list())
    for expr in ("**", f"{p}/**", f"{p}/store/*", "**/put", f"{p}/store/p$*", f"{p}/*/put",
                 f"{p}/jobs/*", f"{p}/jobs/*/cancel", f"{p}/jobs/{job.id[:4]}$*/cancel",
                 f"{p}/trials/*", f"{p}/*/lease", f"{p}/jobs/s$*"):
        replies = list(dx.session.get(expr, payload=primitive, timeout=5.0,
                                      consolidation=zenoh.ConsolidationMode.NONE))
        assert replies, expr
        for r in replies:
            assert r.ok is None, (expr, r.ok and r.ok.payload.to_bytes())
            error = decode(Error, r.err.payload.to_bytes())
            assert (error.code, error.field) == (ErrorCode.INVALID, "key_expr"), (expr, error)
    assert ([j.job_id for j in dx.jobs()], dx.store.list()) == before
    assert job.status().state == JobState.RUNNING  # not cancelled
    job.cancel()


def test_a_list_of_the_wrong_length_is_one_problem_saying_how_many():
    from schemas.jobs import JOB_SPEC

    for pose, message in (([25, 0, 0], "3 values given, 6 wanted"),
                          ([1] * 8, "Tuple should have at most 6 items after validation, not 8")):
        with pytest.raises(ValueError) as exc:
            JOB_SPEC.validate_python({"kind": "es_primitive", "goal": {"pose": pose}})
        error = Error.from_validation(exc.value, JOB_SPEC)
        assert error.message == f"es_primitive.goal.pose: {message}"
        assert error.field == "es_primitive.goal.pose"
