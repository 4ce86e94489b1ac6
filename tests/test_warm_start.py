"""Warm-started ES entries (issue 12): where x0 comes from, the step size its probe sets, the
schedule, the provenance, CMA-ES for tables, and one warm table through the bus.

The learner tests drive the learners with `linear_stand_in_hand` (tests/test_es_learner.py: an
analytic STAND-IN for the MuJoCo hand, for bookkeeping in milliseconds); the bus test runs the
real stack on the real hand.
"""

from __future__ import annotations

import functools
import json

import numpy as np
import pytest
from pydantic import ValidationError

from client import Client, DexlabError
from methods.es.index import EsTableIndex
from methods.es.quality import quality
from orchestrator.learners.base import TableLearner
from orchestrator.learners.es import EsPrimitiveLearner, EsTableLearner
from orchestrator.learners.es_warm import COMBINE_RESIDUAL, combination, plan, seed_object
from orchestrator.local import run_local
from schemas.errors import ErrorCode
from schemas.es import (
    WARM_SIGMA_SCALE,
    EsGoal,
    EsPrimitiveData,
    EsPrimitiveJob,
    EsScene,
    EsTableJob,
    EsTrialResult,
    ObjectSpec,
    OptimizerSpec,
    WarmStart,
)
from schemas.store import Primitive, Provenance
from tests.test_es_learner import LOW_NOISE, linear_stand_in_hand

BOX, BIG = ObjectSpec(name="box"), ObjectSpec(size_mm=(70, 50, 40), name="big")
PLUS_X = EsGoal(pose=(25, 0, 0, 0, 0, 0), name="+x")
NEIGHBOURS = WarmStart(mode="neighbours")


def table(objects: list[ObjectSpec], goals: list[EsGoal], method: str = "modified_es",
          warm: WarmStart = NEIGHBOURS, **kw: object) -> EsTableJob:
    return EsTableJob(objects=objects, goals=goals, noise=LOW_NOISE, warm_start=warm,
                      optimizer=OptimizerSpec(method=method, max_generations=150), **kw)


def tell_all(learner: EsTableLearner | EsPrimitiveLearner, asks: list) -> dict:
    """Run and tell every ask on the stand-in hand; the results by key."""
    results = {a.key: linear_stand_in_hand(a.request) for a in asks}
    for key, result in results.items():
        learner.tell(key, result)
    return results


def test_an_entry_starts_at_its_neighbours_command_with_the_step_its_probe_sets() -> None:
    job = table([BOX, BIG], [PLUS_X], seed=2)
    learner = EsTableLearner.create(job, {})
    grasps = learner.ask()  # first every object's zero-command grasp trial, nothing else
    assert [a.key for a in grasps] == ["grasp0-1", "grasp1-1"]
    assert all(a.request.command == [0.0] * 6 for a in grasps)
    grasp = tell_all(learner, grasps)["grasp1-1"]
    while learner.entries[0].phase != "done":  # the seed row (object 0) learns alone
        asks = learner.ask()
        assert asks and all(a.key.startswith("o0-") for a in asks)
        tell_all(learner, asks)
    neighbour = learner.result()["entries"][0]
    (probe,) = learner.ask()  # object 1 measures the neighbour's command once
    assert probe.key == "o1-goal0-probe1" and probe.request.command == neighbour["command"]
    measured = tell_all(learner, [probe])[probe.key]
    parent, mutant, extrapolant = learner.ask()
    assert parent.request.command == neighbour["command"]  # the search begins there
    goal = np.r_[PLUS_X.pose, measured.grasp_forces]
    probe_f = quality(goal, np.asarray(measured.perception), np.asarray(job.weights))
    reference_f = quality(goal, np.asarray(grasp.perception), np.asarray(job.weights))
    distance = np.sqrt(probe_f / reference_f) * np.linalg.norm(probe.request.command)
    sigma = WARM_SIGMA_SCALE * distance
    assert 1e-6 < sigma < job.optimizer.sigma0
    # the extrapolant steps exactly lambda0 from the parent, in the optimizer's ratio
    step = np.asarray(extrapolant.request.command) - np.asarray(parent.request.command)
    ratio = job.optimizer.lambda0 / job.optimizer.sigma0
    assert np.linalg.norm(step) == pytest.approx(sigma * ratio)
    assert learner.entries[1].opt.state()["sigma"] == pytest.approx(sigma)  # type: ignore[union-attr]
    tell_all(learner, [parent, mutant, extrapolant])
    while not learner.done:
        tell_all(learner, learner.ask())
    first, second = learner.take_primitives()
    assert isinstance(first.data, EsPrimitiveData) and isinstance(second.data, EsPrimitiveData)
    assert first.data.warm_start is not None and first.data.warm_start.source == "cold"
    record = second.data.warm_start
    assert record is not None and record.source == "same_goal"
    assert record.neighbours == ["o0-goal0"] and record.weights == [1.0]
    assert record.x0 == neighbour["command"] and record.sigma0 == pytest.approx(sigma)
    assert record.lambda0 == pytest.approx(sigma * ratio)
    assert record.probe_f == pytest.approx(probe_f)
    assert record.reference_f == pytest.approx(reference_f)
    result = learner.result()
    assert result["grasp_trials"] == 2 and result["trials"] == sum(
        e["trials"] for e in result["entries"])
    assert second.data.trials < first.data.trials  # the warm entry needed fewer


def test_a_start_no_better_than_the_grasp_begins_cold() -> None:
    """A stored command that drops the object (the stand-in drops beyond 0.6 rad) is probed
    once, found worse than not moving, and the entry starts from the optimizer's x0."""
    (entry,) = stand_in_table("protos")[:1]
    assert isinstance(entry.data, EsPrimitiveData)
    bad = entry.model_copy(update={"data": entry.data.model_copy(
        update={"command": [0.7] + [0.0] * 5})})
    job = EsPrimitiveJob(goal=PLUS_X, noise=LOW_NOISE,
                         warm_start=WarmStart(mode="table", table="protos"))
    learner = EsPrimitiveLearner.create(job, {bad.id: bad})
    tell_all(learner, learner.ask())  # the grasp
    (probe,) = learner.ask()
    assert probe.request.command == bad.data.command  # type: ignore[union-attr]
    assert tell_all(learner, [probe])[probe.key].dropped
    assert learner.ask()[0].request.command == [0.0] * 6
    record = learner.entries[0].warm
    assert record is not None and record["source"] == "cold"
    assert "no better than the grasp" in record["reason"]
    assert record["sigma0"] == job.optimizer.sigma0


def test_the_schedule_seeds_the_central_object_and_combines_goals() -> None:
    configs = [[0.0, 0.0], [1.0, 0.0], [0.4, 0.1]]
    assert seed_object(configs) == 2 and seed_object([None, [1.0], [2.0]]) == 1
    goals = [(25, 0, 0, 0, 0, 0), (-25, 0, 0, 0, 0, 0), (10, 0, 0, 0, 0, 0),
             (12, 12, 0, 0, 0, 0), (0, 25, 0, 0, 0, 0)]
    deps = plan(configs, goals)
    seed = [deps[2 * 5 + j] for j in range(5)]
    # +-25 x and +25 y learn cold (negative scales are not used); 10 x waits for 25 x, the
    # diagonal for 25 x and 25 y
    assert seed == [[], [], [10], [10, 14], []]
    assert deps[:5] == deps[5:10] == [[10], [11], [12], [13], [14]]
    scales, left = combination((12, 12, 0, 0, 0, 0), [(25, 0, 0, 0, 0, 0), (0, 25, 0, 0, 0, 0)])
    assert np.allclose(scales, [0.48, 0.48]) and left < COMBINE_RESIDUAL
    assert combination((-25, 0, 0, 0, 0, 0), [(25, 0, 0, 0, 0, 0)])[1] == 1.0


def test_a_combination_of_the_objects_goals_starts_a_waiting_goal() -> None:
    goals = [PLUS_X, EsGoal(pose=(10, 0, 0, 0, 0, 0), name="+x 10")]
    learner = run_local(EsTableLearner.create(table([BOX], goals, seed=4), {}),
                        linear_stand_in_hand)
    big, small = learner.result()["entries"]
    assert small["warm_start"]["source"] == "combination"
    assert small["warm_start"]["neighbours"] == ["o0-goal0"]
    assert np.allclose(small["warm_start"]["x0"], 0.4 * np.asarray(big["command"]))
    assert small["reached"] and small["trials"] < big["trials"]


@functools.cache
def stand_in_table(name: str) -> list[Primitive]:
    """A stored table learned cold on the stand-in hand (2 objects x 2 goals)."""
    goals = [PLUS_X, EsGoal(pose=(0, -25, 0, 0, 0, 0), name="-y")]
    learner = run_local(EsTableLearner.create(
        table([BOX, BIG], goals, warm=WarmStart(), table=name, seed=1), {}),
        linear_stand_in_hand)
    return [Primitive(id=f"job.{p.key}", table=name, quality=p.quality, data=p.data,
                      provenance=Provenance(job_id="job", job_kind="es_table",
                                            created_at=float(k)))
            for k, p in enumerate(learner.take_primitives())]


def test_an_es_primitive_starts_from_a_stored_tables_lookup() -> None:
    stored = stand_in_table("protos")
    job = EsPrimitiveJob(scene=EsScene(object=ObjectSpec(size_mm=(65, 45, 40), name="new")),
                         goal=EsGoal(pose=(15, -10, 0, 0, 0, 0)), noise=LOW_NOISE,
                         warm_start=WarmStart(mode="table", table="protos"))
    assert isinstance(EsPrimitiveLearner, TableLearner)
    assert EsPrimitiveLearner.required_tables(job) == [("es", "protos")]
    learner = EsPrimitiveLearner.create(job, {p.id: p for p in stored})
    (grasp,) = learner.ask()  # j_m first, as es_apply measures it
    assert grasp.request.command == [0.0] * 6
    result: EsTrialResult = tell_all(learner, [grasp])[grasp.key]
    (probe,) = learner.ask()
    answer = EsTableIndex("protos", stored).lookup(result.hand_config, list(job.goal.pose))
    assert probe.request.command == answer.command
    tell_all(learner, [probe])
    run_local(learner, linear_stand_in_hand)
    (prim,) = learner.take_primitives()
    assert isinstance(prim.data, EsPrimitiveData) and prim.data.warm_start is not None
    assert prim.data.warm_start.source == "table" and prim.data.warm_start.table == "protos"
    assert prim.data.warm_start.neighbours == [n.primitive_id for n in answer.neighbours]
    cold = run_local(EsPrimitiveLearner.create(job.model_copy(update={
        "warm_start": WarmStart()}), {}), linear_stand_in_hand).result()
    assert prim.data.reached and prim.data.generations < cold["generations"]
    with pytest.raises(ValueError, match=r"warm_start\.table"):
        EsPrimitiveLearner.create(job, {})


def test_bad_warm_start_options_name_the_field() -> None:
    with pytest.raises(ValidationError, match=r"warm_start\.mode"):
        EsPrimitiveJob(warm_start=NEIGHBOURS)
    with pytest.raises(ValidationError, match="table: mode 'table' needs"):
        EsTableJob(warm_start={"mode": "table"})
    with pytest.raises(ValidationError, match="table: only mode 'table'"):
        EsTableJob(warm_start={"mode": "neighbours", "table": "t"})


@pytest.mark.parametrize("warm", [WarmStart(), NEIGHBOURS])
def test_cma_learns_a_table_and_is_warm_started_the_same_way(warm: WarmStart) -> None:
    learner = run_local(EsTableLearner.create(table([BOX, BIG], [PLUS_X], "cma", warm, seed=3),
                                              {}), linear_stand_in_hand)
    first, second = learner.result()["entries"]
    assert first["reached"] and second["reached"]
    if warm.mode == "neighbours":
        record = second["warm_start"]
        assert record["source"] == "same_goal" and record["x0"] == first["command"]
        assert learner.entries[1].opt._es.sigma0 == pytest.approx(record["sigma0"])  # type: ignore[union-attr]
        assert second["trials"] < first["trials"]


def test_a_checkpoint_in_any_warm_start_phase_resumes_to_the_same_result() -> None:
    job = table([BOX, BIG], [PLUS_X, EsGoal(pose=(12, 0, 0, 0, 0, 0))], seed=6)

    def drive(stop_after: int | None) -> tuple[dict, list[set[str]]]:
        """Run to done, resuming from a JSON checkpoint after `stop_after` tells; the entries'
        phases after each tell."""
        learner = EsTableLearner.create(job, {})
        phases: list[set[str]] = []
        while not learner.done:
            for a in learner.ask():
                learner.tell(a.key, linear_stand_in_hand(a.request))
                phases.append({e.phase for e in learner.entries})
                if len(phases) == stop_after:
                    learner = EsTableLearner.from_state(job, json.loads(json.dumps(
                        learner.state())))
        return learner.result(), phases

    whole, phases = drive(None)
    probed = next(n for n, p in enumerate(phases, 1) if "probed" in p)
    # a grasp in flight, both told; the seed done (probes to ask), a probe in flight, told
    for stop in (1, 2, probed - 1, probed, probed + 1):
        assert drive(stop)[0] == whole


def test_the_outcome_does_not_depend_on_the_order_results_arrive() -> None:
    goals = [EsGoal(pose=(20, 0, 0, 0, 0, 0)), EsGoal(pose=(0, 20, 0, 0, 0, 0)),
             EsGoal(pose=(10, 10, 0, 0, 0, 0)), EsGoal(pose=(10, 0, 0, 0, 0, 0))]
    job = table([BOX, BIG], goals, seed=8)

    def drive(shuffle: np.random.Generator | None) -> dict:
        learner = EsTableLearner.create(job, {})
        pending: list = []
        while not learner.done:
            pending += learner.ask()
            if shuffle is not None:  # some results come back late, in any order
                shuffle.shuffle(pending)
            told, pending = (pending, []) if shuffle is None else (
                pending[:max(1, len(pending) // 3)], pending[max(1, len(pending) // 3):])
            tell_all(learner, told)
        return learner.result()

    in_order = drive(None)
    sources = [e["warm_start"]["source"] for e in in_order["entries"]]
    assert sources.count("combination") == 2 and sources.count("same_goal") == 4
    assert drive(np.random.default_rng(0)) == in_order


def test_a_warm_table_through_the_bus_names_its_neighbour(stack_factory) -> None:
    """1 object x 2 goals on the real hand: +10 mm x waits for +20 mm x and starts from it."""
    st = stack_factory(workers=1)
    goals = [EsGoal(pose=(20, 0, 0, 0, 0, 0), name="+x 20"),
             EsGoal(pose=(10, 0, 0, 0, 0, 0), name="+x 10")]
    # three generations of the per-generation 1/5 rule move +20 mm x far enough that half its
    # command beats the grasp for +10 mm (the per-window default needs longer to get there)
    early = OptimizerSpec(max_generations=3, step_schedule="every_generation", window=10,
                          c_d=1.2, lambda0=0.05)
    spec = EsTableJob(objects=[ObjectSpec()], goals=goals, table="warm", warm_start=NEIGHBOURS,
                      optimizer=early)
    with Client(connect=st.endpoint, prefix=st.prefix, timeout=20) as dx:
        job = dx.submit(spec)
        status = job.wait(timeout=120)
        assert status.state == "done", status.error
        stored = {p.id: p for p in dx.store.list(kind="es", table="warm")}
        first, second = stored[f"{job.id}.o0-goal0"], stored[f"{job.id}.o0-goal1"]
        assert isinstance(second.data, EsPrimitiveData) and second.data.warm_start is not None
        record = second.data.warm_start
        assert record.source == "combination" and record.neighbours == ["o0-goal0"]
        assert isinstance(first.data, EsPrimitiveData)
        assert np.allclose(record.x0, 0.5 * np.asarray(first.data.command))
        assert second.provenance.settings["warm_start"]["mode"] == "neighbours"
        with pytest.raises(DexlabError) as missing:
            dx.submit(EsPrimitiveJob(warm_start=WarmStart(mode="table", table="nowhere")))
        assert missing.value.code == ErrorCode.NOT_FOUND and missing.value.error.field == "table"
