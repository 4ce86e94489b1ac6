"""The one contract every registered executor meets (like gymnasium's env checker): registered
on both sides of the wire, pure, wire-valid and finite, seeded, and held to its step budget."""

from __future__ import annotations

from dexlab.checks.outcome import Outcome, attempt
from schemas.trials import TRIAL_REQUEST, TRIAL_RESULT, trial_kinds
from workers.executors import EXECUTORS, StepBudgetExceeded
from workers.runtime import _non_finite

NOISELESS = {"novelty_push", "som_babble"}
"""Kinds whose sensing has no noise model yet: the novelty camera renders an exact image (its
vision is deterministic given the scene), so their seed changes nothing."""

KINEMATIC = {"null", "som_babble"}
"""Kinds that step no physics (babbling poses the finger kinematically): no step budget to hold."""


def known_kinds() -> list[str]:
    """Every trial kind with an executor or a place in the wire contract."""
    return sorted(set(EXECUTORS) | set(trial_kinds()))


def registered(kind: str) -> str | None:
    """The kind has an executor and is a trial kind of the contract (schemas/trials.py)."""
    if kind not in EXECUTORS:
        return "no executor registered in workers/executors/__init__.py"
    if kind not in trial_kinds():
        return "not a trial kind of schemas/trials.py's TrialRequest"
    return None


def speaks_the_contract(kind: str) -> str | None:
    """Its example request survives the bus, and its result is finite, of its kind, survives
    the bus, and is the same from a fresh executor (pure)."""
    executor = EXECUTORS[kind]()
    if executor.kind != kind:
        return f"its executor's kind is {executor.kind!r}"
    request = executor.example_request()
    if request.kind != kind:
        return f"its example request's kind is {request.kind!r}"
    wire = TRIAL_REQUEST.validate_json(request.model_dump_json())  # survives the bus
    first = executor.run(wire)
    if first.kind != kind:
        return f"its result's kind is {first.kind!r}"
    bad = _non_finite(first.model_dump())
    if bad is not None:
        return f"{bad} is not finite"
    strip = {"wall_s"}
    again = EXECUTORS[kind]().run(wire)  # a fresh worker gives the same result
    if first.model_dump(exclude=strip) != again.model_dump(exclude=strip):
        return "a fresh executor gave another result for the same request (not pure)"
    if TRIAL_RESULT.validate_json(first.model_dump_json()).model_dump(exclude=strip) != \
            first.model_dump(exclude=strip):
        return "its result changes on the way over the bus (JSON and back)"
    return None


def another_seed(kind: str) -> str | None:
    """The seed drives the trial's sensor noise (or, for null, is echoed): a trial that ignored
    it would make every repetition of a job identical."""
    executor = EXECUTORS[kind]()
    request = executor.example_request()
    strip = {"wall_s", "sim_steps"}
    one = executor.run(request.model_copy(update={"seed": 11})).model_dump(exclude=strip)
    other = executor.run(request.model_copy(update={"seed": 12})).model_dump(exclude=strip)
    return "seeds 11 and 12 gave the same result" if one == other else None


def step_budget(kind: str) -> str | None:
    """Its example steps the physics (more than 10 steps), and half that budget stops it with
    StepBudgetExceeded."""
    executor = EXECUTORS[kind]()
    request = executor.example_request()
    used = executor.run(request).sim_steps
    if used <= 10:
        return f"its example request took {used} simulation steps (more than 10 expected)"
    try:
        executor.run(request.model_copy(update={"step_budget": used // 2}))
    except StepBudgetExceeded:
        return None
    return f"a step budget of {used // 2} (half its {used} steps) did not stop it"


def check(kind: str) -> list[Outcome]:
    """Every check that applies to `kind`, in order; the rest need it registered first."""
    outcomes = [attempt(kind, "registered", lambda: registered(kind))]
    if outcomes[0].problem is not None:
        return outcomes
    outcomes.append(attempt(kind, "pure and speaks the contract",
                            lambda: speaks_the_contract(kind)))
    if kind not in NOISELESS:
        outcomes.append(attempt(kind, "another seed gives another result",
                                lambda: another_seed(kind)))
    if kind not in KINEMATIC:
        outcomes.append(attempt(kind, "the step budget is enforced", lambda: step_budget(kind)))
    return outcomes
