"""Confirmed ES stops (issue 25): an entry stops on the threshold only once re-measurements of
its recommended command confirm it; the paper's single-reading stop stays selectable.

The learners are driven purely through ask/tell with crafted results (each trial lands a chosen
distance from the goal, so every f is exact), and once through the local loop on real MuJoCo.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pytest

from methods.es.optim.cma_es import CmaES
from orchestrator.learners.base import Ask
from orchestrator.learners.es import EsPrimitiveLearner, EsTableLearner
from orchestrator.local import run_local
from schemas.es import (
    EsGoal,
    EsPrimitiveData,
    EsPrimitiveJob,
    EsTableJob,
    EsTrialResult,
    ObjectSpec,
    OptimizerSpec,
    WarmStart,
)
from workers.executors.es import process_executor

GOAL = EsGoal(pose=(25, 0, 0, 0, 0, 0), name="+x")
FORCES = [1.0, 0.5, 0.5, 0.5]


def off_by(mm: float) -> EsTrialResult:
    """A trial `mm` past the goal in x with the grasp's forces: f = -2 mm^2 exactly."""
    p = [25.0 + mm, 0, 0, 0, 0, 0, *FORCES]
    return EsTrialResult(perception=p, true_perception=p, hand_config=[0.1] * 16,
                         grasp_forces=FORCES)


def job(**optimizer: Any) -> EsPrimitiveJob:
    """An es_primitive on GOAL with these optimiser settings (the rest default)."""
    return EsPrimitiveJob(goal=GOAL, seed=4, optimizer=OptimizerSpec(**optimizer))


def lucky_generation(learner: EsPrimitiveLearner) -> None:
    """One generation whose candidates land near the goal, the parent on it (f = 0, -0.5, -2
    >= -25: a target stop; not all equal, so CMA-ES sees no flat fitness)."""
    for k, a in enumerate(learner.ask()):
        learner.tell(a.key, off_by(0.5 * k))


def confirmation(learner: EsPrimitiveLearner) -> list[Ask]:
    """The confirmation's asks, checked: three fresh-seed runs of the recommended command."""
    asks = learner.ask()
    assert [a.key for a in asks] == [f"primitive-confirm{k}" for k in (1, 2, 3)]
    recommended = learner.entries[0].opt.recommend().tolist()  # type: ignore[union-attr]
    assert all(a.request.command == recommended for a in asks)
    assert len({a.request.seed for a in asks}) == 3  # fresh seeds
    return asks


FAR = (6.0, 5.0, 4.0)
"""Re-measurements at f = -72, -50, -32: all below the threshold."""
ONE_BELOW = (2.0, 4.0, 1.0)
"""f = -8, -32, -2: a mean of -14, but one reading below the threshold."""


@pytest.mark.parametrize(("method", "readings_mm"), [
    ("modified_es", FAR), ("one_plus_one", FAR), ("cma", FAR), ("modified_es", ONE_BELOW)])
def test_a_lucky_reading_not_confirmed_resumes_the_search(method: str,
                                                          readings_mm: tuple[float, ...]
                                                          ) -> None:
    learner = EsPrimitiveLearner.create(job(method=method), {})
    lucky_generation(learner)
    entry = learner.entries[0]
    assert "target" in entry.opt.stop() and entry.phase == "confirm"  # type: ignore[union-attr]
    for a, mm in zip(confirmation(learner), readings_mm, strict=True):
        learner.tell(a.key, off_by(mm))
    assert not learner.done and entry.phase == "search" and entry.final is None
    assert entry.opt.stop() == {}  # type: ignore[union-attr]
    if method != "cma":  # the parent now holds the re-measured mean, not the lucky 0
        mean_loss = np.mean([2 * mm**2 for mm in readings_mm])
        assert entry.opt.best_loss == pytest.approx(mean_loss)  # type: ignore[union-attr]
    nxt = learner.ask()
    assert nxt and all("-gen1-" in a.key for a in nxt)
    result = learner.result()
    assert result["confirm_failures"] == 1 and result["confirm_trials"] == 3
    assert result["trials"] == len(result["history"]) * (2 if method == "one_plus_one" else 3) + 3


def test_a_rejected_command_is_not_confirmed_again() -> None:
    """The modified ES re-executes its parent: crossing again on the command a confirmation
    rejected asks no second confirmation; the search goes on from it."""
    learner = EsPrimitiveLearner.create(job(), {})
    lucky_generation(learner)
    for a, mm in zip(confirmation(learner), FAR, strict=True):
        learner.tell(a.key, off_by(mm))
    rejected = learner.entries[0].opt.recommend().tolist()  # type: ignore[union-attr]
    lucky_generation(learner)  # the parent lucky again: f = 0 on the same command
    asks = learner.ask()
    assert asks and all("-gen2-" in a.key for a in asks)
    assert asks[0].request.command == rejected
    assert learner.entries[0].opt.best_loss == pytest.approx(154 / 3)  # type: ignore[union-attr]
    result = learner.result()
    assert result["confirm_failures"] == 1 and result["confirm_trials"] == 3


def test_confirmed_readings_stop_with_their_mean_as_the_stored_f() -> None:
    learner = EsPrimitiveLearner.create(job(), {})
    lucky_generation(learner)
    for a, mm in zip(confirmation(learner), (2.0, 3.0, 1.0), strict=True):  # f = -8, -18, -2
        learner.tell(a.key, off_by(mm))
    assert learner.done and learner.ask() == []
    result = learner.result()
    assert result["f_readings"] == [-8.0, -18.0, -2.0]  # each >= -25
    assert result["f"] == pytest.approx(-28 / 3)
    assert result["reached"] and result["stop_reason"] == "target confirmed"
    assert result["perception"][0] == 27.0 and result["trials"] == 6
    assert result["confirm_failures"] == 0
    (prim,) = learner.take_primitives()
    assert isinstance(prim.data, EsPrimitiveData)
    assert prim.quality == prim.data.f == result["f"] and prim.data.reached


def test_the_single_rule_stops_on_one_reading_as_the_paper_does() -> None:
    learner = EsPrimitiveLearner.create(job(stop_rule="single"), {})
    lucky_generation(learner)
    (final,) = learner.ask()
    assert final.key == "primitive-final1"
    learner.tell(final.key, off_by(6.0))  # f = -72: measured once, stored as it is
    result = learner.result()
    assert learner.done and result["stop_reason"] == "target, one reading"
    assert result["f"] == -72.0 and not result["reached"] and result["trials"] == 4
    assert result["confirm_trials"] == 0 and result["stop_rule"] == "single"


def test_a_failed_re_measurement_is_asked_again_with_a_fresh_seed() -> None:
    learner = EsPrimitiveLearner.create(job(), {})
    lucky_generation(learner)
    first, second, third = confirmation(learner)
    learner.tell(first.key, None, "worker died")
    learner.tell(second.key, off_by(1.0))
    learner.tell(third.key, off_by(2.0))
    (again,) = learner.ask()
    assert again.key == "primitive-confirm4" and again.request.seed not in (
        first.request.seed, second.request.seed, third.request.seed)
    learner.tell(again.key, off_by(3.0))
    result = learner.result()
    assert result["f_readings"] == [-18.0, -2.0, -8.0]  # by re-measurement, not by arrival
    assert result["f"] == pytest.approx(-28 / 3) and result["confirm_trials"] == 4
    assert result["trials"] == 7


def test_a_spent_budget_ends_an_unconfirmed_entry_unreached() -> None:
    learner = EsPrimitiveLearner.create(job(max_generations=1), {})
    lucky_generation(learner)
    for a in confirmation(learner):
        learner.tell(a.key, off_by(4.0))  # f = -32 each time
    assert learner.done and learner.ask() == []
    result = learner.result()
    assert result["stop_reason"] == "target not confirmed; max_generations"
    assert result["stop"] == {"max_generations": 1.0}
    assert result["f"] == -32.0 and not result["reached"] and result["trials"] == 6
    assert not learner.take_primitives()[0].data.reached


def resumed(learner: EsPrimitiveLearner) -> EsPrimitiveLearner:
    """The learner its checkpoint, through JSON, restarts as."""
    return EsPrimitiveLearner.from_state(learner.spec, json.loads(json.dumps(learner.state())))


@pytest.mark.parametrize("told", [0, 2])
@pytest.mark.parametrize("confirmed", [True, False])
def test_a_checkpoint_mid_confirmation_resumes_to_the_same_outcome(told: int, confirmed: bool
                                                                    ) -> None:
    """Restarted with `told` of the three re-measurements in: the same stop, f and next
    asks."""
    mm = 2.0 if confirmed else 5.0

    def run(restart: bool) -> tuple[dict[str, Any], list[Any]]:
        learner = EsPrimitiveLearner.create(job(), {})
        lucky_generation(learner)
        asks = confirmation(learner)
        for a in asks[:told]:
            learner.tell(a.key, off_by(mm))
        if restart:
            learner = resumed(learner)
            assert learner.entries[0].phase == "confirm" and learner.ask() == []  # in flight
        for a in asks[told:]:
            learner.tell(a.key, off_by(mm))
        return learner.result(), [(a.key, a.request) for a in learner.ask()]

    straight, again = run(False), run(True)
    assert straight == again
    assert straight[0]["reached"] is confirmed and bool(straight[1]) is not confirmed


def test_cma_checkpoints_from_before_confirmed_stops_keep_their_target() -> None:
    """A CMA state pickled when pycma checked `ftarget` itself restores with the target here."""
    old = CmaES([0.0] * 3, 0.1, rng=np.random.default_rng(1))
    old._es.opts["ftarget"] = 25.0
    state = old.state()
    del state["target"], state["target_stop"]
    es = CmaES.from_state(state)
    assert es.target == 25.0 and es._es.opts["ftarget"] == -np.inf
    es.tell(es.ask(), [30.0, 20.0, 40.0])
    assert es.stop() == {"target": 20.0}
    es.remeasure(28.0)
    assert es.stop() == {}


def test_a_real_run_stores_reached_exactly_when_its_f_meets_the_threshold() -> None:
    """Real MuJoCo through the local loop: every entry's reached, stop reason, stored f and
    trial count agree (a loose threshold on 10 mm goals, so it takes about a second; this
    seed's run has confirmations rejected before they pass)."""
    spec = EsTableJob(
        objects=[ObjectSpec(name="box")], warm_start=WarmStart(), seed=2,
        goals=[EsGoal(pose=(10, 0, 0, 0, 0, 0)), EsGoal(pose=(0, -10, 0, 0, 0, 0))],
        optimizer=OptimizerSpec(threshold=-60.0, max_generations=80))
    learner = run_local(EsTableLearner.create(spec, {}), process_executor().run)
    result = learner.result()
    prims = {p.key: p.data for p in learner.take_primitives()}
    assert sorted(prims) == ["o0-goal0", "o0-goal1"]
    for e in result["entries"]:
        assert e["reached"] == (e["f"] >= -60.0) == prims[e["key"]].reached
        assert prims[e["key"]].f == e["f"]
        if e["stop_reason"] == "target confirmed":
            assert e["reached"] and e["f"] == pytest.approx(np.mean(e["f_readings"]))
            assert min(e["f_readings"]) >= -60.0 and len(e["f_readings"]) == 3
        ended_confirming = e["stop_reason"].startswith("target ")
        assert e["trials"] == 3 * e["generations"] + e["confirm_trials"] + (not ended_confirming)
    assert result["stop_reasons"] == {"target confirmed": 2} and result["confirm_failures"] > 0
    assert result["confirm_failures"] == sum(e["confirm_failures"] for e in result["entries"])
