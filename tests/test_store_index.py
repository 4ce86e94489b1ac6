"""The ES tables' lookup index against brute-force `interpolate`, and the store's batches:
`store/put_many` (one transaction) and `store/lookup_many` (an answer or an `Error` per query)."""

from __future__ import annotations

import signal
import sqlite3
import tempfile
import threading
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bus import DexlabError, request
from client import Client
from methods.errors import LookupFailed
from methods.es.lookup import interpolate, no_entries
from schemas.errors import Error, ErrorCode
from schemas.es import EsPrimitiveData, ObjectSpec
from schemas.es_lookup import EsLookupAnswer, EsLookupQuery
from schemas.novelty import ShapeData
from schemas.store import Primitive, Provenance
from services.security import access_control
from services.store.db import PrimitiveDB
from services.store.lookups import LOOKUPS

J_DIM, G_DIM = 3, 2
TABLES = ("t", "u")
OBJECTS = [ObjectSpec(name=f"o{i}") for i in range(4)]


def es(pid: str, table: str = "t", obj: int = 0, hand: list[float] | None = None,
       goal: list[float] | None = None, f: float = -1.0, created_at: float = 1.0,
       command: list[float] | None = None) -> Primitive:
    return Primitive(
        id=pid, table=table, quality=f,
        provenance=Provenance(job_id="j", job_kind="es_table", created_at=created_at),
        data=EsPrimitiveData(table=table, object=OBJECTS[obj],
                             hand_config=hand if hand is not None else [0.1 * obj] * J_DIM,
                             goal=goal if goal is not None else [0.0] * G_DIM,
                             command=command if command is not None else [float(obj)] * 2,
                             final_perception=[0.0] * 4, f=f, generations=1, trials=3,
                             reached=True))


def shape(pid: str, table: str) -> Primitive:
    """A non-ES primitive: putting one over an ES id must take that id out of its table."""
    return Primitive(id=pid, table=table,
                     provenance=Provenance(job_id="j", job_kind="novelty_explore",
                                           created_at=1.0),
                     data=ShapeData(key="k", vertices_px=[(0, 0), (1, 0), (0, 1)], hu=[0.1] * 7,
                                    face_novelty=[1.0], object_novelty=1.0, primitive_keys=[],
                                    trials=1, bored=False))


def index_answer(db: PrimitiveDB, table: str, hand: list[float],
                 goal: list[float]) -> EsLookupAnswer | Error:
    """What the store answers (the index), or the `Error` it fails with."""
    try:
        return LOOKUPS["es_table"](EsLookupQuery(table=table, hand_config=hand, goal=goal), db)
    except LookupFailed as exc:
        return exc.error


def brute_answer(db: PrimitiveDB, table: str, hand: list[float],
                 goal: list[float]) -> EsLookupAnswer | Error:
    """What `interpolate` answers over the table's rows as the store lists them."""
    entries = [(p.id, p.data) for p in db.list(kind="es", table=table)]
    if not entries:
        return no_entries(table).error
    try:
        return interpolate(entries, hand, goal)
    except LookupFailed as exc:
        return exc.error


# Few ids, objects, configurations, goals, f values and times, so that replaces, duplicate
# cells, equal f and equal distances (ties broken by list order) all come up; now and then a
# random vector, and in one example of five an entry of a length that does not fit.
COORD = st.sampled_from([0.0, -0.0, 0.5, 1.0]) | st.floats(-3, 3)
IDS = st.integers(0, 11).map(lambda n: f"p{n}")
OWN_HANDS = [[0.0, 0, 0], [1.0, 0, 0], [0.0, 1, 0], [1.0, 1, 0]]
"""Each object's usual configuration: the query (0.5, 0.5, 0) is as far from all four."""


def vectors(grid: list[list[float]], odd: int | None = None) -> st.SearchStrategy[list[float]]:
    """Mostly a vector of `grid`, else a random one of its length (or, given, of `odd`)."""
    lengths = [len(grid[0])] * 3 + ([odd] if odd is not None else [])
    return st.one_of(*[st.sampled_from(grid)] * 6, st.sampled_from(lengths).flatmap(
        lambda n: st.lists(COORD, min_size=n, max_size=n)))


def es_primitives(odd: bool) -> st.SearchStrategy[Primitive]:
    hands = st.integers(0, 3).flatmap(lambda obj: st.tuples(st.just(obj), st.one_of(
        *[st.just(OWN_HANDS[obj])] * 3,
        vectors([*OWN_HANDS, [0.5, 0.5, 0]], J_DIM + 1 if odd else None))))
    return st.builds(lambda pid, table, oh, *rest: es(pid, table, oh[0], oh[1], *rest),
                     IDS, st.sampled_from(TABLES), hands,
                     vectors([[0.0, 0], [1.0, 0], [0.0, 1], [1.0, 1], [-0.0, 0]],
                             G_DIM + 1 if odd else None),
                     st.sampled_from([-1.0, -2.0]), st.sampled_from([1.0, 2.0, 3.0]),
                     st.lists(COORD, min_size=2, max_size=2))


def operations(odd: bool) -> st.SearchStrategy[list[tuple[str, Any]]]:
    """A batch that fills both tables, then puts (of one, or a batch), deletes, restarts and
    lookups in any order."""
    primitives = st.one_of(*[es_primitives(odd)] * 6, st.builds(shape, IDS,
                                                                 st.sampled_from(TABLES)))
    op = st.one_of(*[st.tuples(st.just("put"), st.lists(primitives, min_size=1, max_size=5))] * 3,
                   *[st.tuples(st.just("delete"), IDS)] * 3,
                   st.tuples(st.just("restart"), st.none()),
                   *[st.tuples(st.just("look"), st.none())] * 3)
    fill = st.tuples(st.just("put"), st.lists(es_primitives(odd), min_size=6, max_size=24))
    return st.tuples(fill, st.lists(op, min_size=3, max_size=30)).map(
        lambda f_ops: [f_ops[0], *f_ops[1]])


QUERIES = st.lists(st.tuples(vectors([[0.5, 0.5, 0], [0.5, 0, 0], [0.0, 0, 0], [1.0, 0.5, 0]],
                                     J_DIM - 1),
                             vectors([[0.5, 0.5], [0.5, 0], [1.0, 0], [0.0, 0]], G_DIM - 1)),
                   min_size=1, max_size=4)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(ops=st.integers(0, 4).flatmap(lambda k: operations(odd=k == 0)), queries=QUERIES)
def test_index_answers_as_interpolate_after_random_writes_and_restarts(
        ops: list[tuple[str, Any]], queries: list[tuple[list[float], list[float]]]) -> None:
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "primitives.sqlite"
        db = PrimitiveDB(path)
        try:
            for op, arg in [*ops, ("look", None)]:
                if op == "put" and len(arg) == 1:
                    db.put(arg[0])
                elif op == "put":
                    db.put_many(arg)
                elif op == "delete":
                    db.delete(arg)
                elif op == "restart":
                    db.close()
                    db = PrimitiveDB(path)
                else:
                    for table in TABLES:
                        for hand, goal in queries:
                            assert (index_answer(db, table, hand, goal)
                                    == brute_answer(db, table, hand, goal))
        finally:
            db.close()


def test_put_many_writes_all_or_nothing(tmp_path: Path) -> None:
    db = PrimitiveDB(tmp_path / "primitives.sqlite")
    assert db.put_many([es("a"), es("b", obj=1)]) == [True, True]
    q = ([0.05] * J_DIM, [0.0, 0.0])
    before = index_answer(db, "t", *q)
    with sqlite3.connect(db.path) as conn:  # SQLite itself refuses the batch's last row
        conn.execute("CREATE TRIGGER refuse BEFORE INSERT ON primitives WHEN NEW.id = 'bad' "
                     "BEGIN SELECT RAISE(ABORT, 'refused'); END")
    with pytest.raises(sqlite3.IntegrityError):
        db.put_many([es("a", command=[9.0, 9.0]), es("c", obj=2), es("bad")])
    assert sorted(p.id for p in db.list()) == ["a", "b"]
    assert db.get("a") == es("a") and index_answer(db, "t", *q) == before
    assert db.put_many([es("a", command=[9.0, 9.0]), es("c", obj=2), es("c", obj=3)]) == [
        False, True, False]
    assert db.get("c").data.object == OBJECTS[3]
    answer = index_answer(db, "t", [0.0] * J_DIM, [0.0, 0.0])
    assert answer.command == [9.0, 9.0] and answer == brute_answer(db, "t", [0.0] * J_DIM,
                                                                   [0.0, 0.0])
    db.close()


def test_lookups_during_writes_from_many_threads(tmp_path: Path) -> None:
    db = PrimitiveDB(tmp_path / "primitives.sqlite")
    db.put_many([es(f"p{r}.{g}", obj=r, goal=[float(g), 0.0]) for r in range(4) for g in range(6)])
    errors: list[BaseException] = []

    def reader() -> None:
        try:
            for k in range(300):
                index_answer(db, "t", [0.03 * (k % 10)] * J_DIM, [k % 6 / 2, 0.0])
        except BaseException as exc:  # surfaced by the assertion below
            errors.append(exc)

    threads = [threading.Thread(target=reader) for _ in range(4)]
    for t in threads:
        t.start()
    for k in range(40):  # entries move between rows and tables, and come and go
        db.put_many([es(f"p{k % 4}.{g}", table=TABLES[k % 2], obj=(k + g) % 4,
                        goal=[float(g), 0.0], hand=[0.01 * k] * J_DIM) for g in range(6)])
        db.delete(f"p{(k + 1) % 4}.{k % 6}")
    for t in threads:
        t.join()
    assert not errors
    for table in TABLES:
        assert index_answer(db, table, [0.2] * J_DIM, [1.5, 0.0]) == brute_answer(
            db, table, [0.2] * J_DIM, [1.5, 0.0])
    db.close()


def test_only_the_orchestrator_and_an_admin_may_put_many() -> None:
    acl = access_control("p")
    allowed = {r["id"] for r in acl["rules"] if r["permission"] == "allow"
               and "query" in r["messages"] and "p/store/put_many" in r["key_exprs"]}
    assert sorted(s for p in acl["policies"] if allowed & set(p["rules"])
                  for s in p["subjects"]) == ["admin", "orchestrator"]


def test_put_many_and_lookup_many_over_the_bus(stack_factory) -> None:
    st = stack_factory(processes=("store",), workers=0)
    table = [es(f"b.{r}.{g}", obj=r, goal=[float(g), 0.0]) for r in range(4) for g in range(6)]
    q = EsLookupQuery(table="t", hand_config=[0.15] * J_DIM, goal=[2.5, 0.0])
    with Client(connect=st.endpoint, prefix=st.prefix) as dx:
        reply = dx.store.put_many(table)
        assert reply.ids == [p.id for p in table] and all(reply.created)
        reply = dx.store.put_many([es("b.1.2", obj=1, goal=[2.0, 0.0], command=[7.0, 7.0]),
                                   es("b.new", obj=3, goal=[9.0, 0.0])])
        assert reply.created == [False, True]
        assert dx.store.get("b.1.2").data.command == [7.0, 7.0]
        answer = dx.store.lookup(q)
        assert {n.primitive_id for n in answer.neighbours} == {"b.1.2", "b.1.3", "b.2.2",
                                                               "b.2.3"}

        bad = es("b.bad").model_dump(mode="json")
        bad["data"]["hand_config"] = "not a list"
        with pytest.raises(DexlabError) as exc:  # refused whole, naming the field
            request(dx.session, dx.keys.store("put_many"),
                    {"primitives": [es("b.other").model_dump(mode="json"), bad]}, Any)
        assert exc.value.error.field == "primitives.1.data.es.hand_config"
        with pytest.raises(DexlabError) as exc:
            dx.store.get("b.other")
        assert exc.value.code == ErrorCode.NOT_FOUND
        too_many = [es(f"x.{k}").model_copy(update={"provenance": Provenance(
            job_id="x", job_kind="es_table", created_at=1.0)}) for k in range(1001)]
        with pytest.raises(DexlabError) as exc:
            request(dx.session, dx.keys.store("put_many"),
                    {"primitives": [p.model_dump(mode="json") for p in too_many]},
                    Any)
        assert exc.value.error.field == "primitives" and not dx.store.list(job_id="x")

        answers = dx.store.lookup_many([
            q,
            {"method": "es_table", "table": "t", "hand_config": [0.1], "goal": [1.0, 0.0]},
            {"method": "es_table", "table": "nowhere", "hand_config": [0.1] * 3,
             "goal": [1.0, 0.0]},
            {"method": "es_table", "table": "t", "goal": [1.0, 0.0]},
            {"method": "es_combine", "primitive_ids": ["gone"], "scales": [1.0]},
            {"method": "es_combine", "primitive_ids": ["b.0.0", "b.0.1"], "scales": [1.0, -1.0]},
        ])
        assert answers[0] == answer
        assert [(a.code, a.field) for a in answers[1:5]] == [
            (ErrorCode.INVALID, "hand_config"), (ErrorCode.NOT_FOUND, "table"),
            (ErrorCode.INVALID, "es_table.hand_config"), (ErrorCode.NOT_FOUND, "primitive_ids.0")]
        assert answers[5].goal == [-1.0, 0.0]
        with pytest.raises(DexlabError) as exc:
            dx.store.lookup_many([])
        assert exc.value.error.field == "queries"

        queries = [EsLookupQuery(table="t", hand_config=[0.01 * k] * J_DIM, goal=[k / 20, 0.0])
                   for k in range(100)]
        assert dx.store.lookup_many(queries) == [dx.store.lookup(x) for x in queries]

        st.kill("store", signal.SIGKILL)  # the restarted store rebuilds the index from SQLite
        st.start_store()
        st.wait_ready(timeout=30, workers=0)
        assert dx.store.lookup(q) == answer
        assert dx.store.lookup_many([q] * 3) == [answer] * 3

