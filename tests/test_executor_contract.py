"""The one contract every registered executor meets (like gymnasium's env checker), run by the
package's checker (`dexlab check executor KIND` runs the same functions)."""

from __future__ import annotations

import pytest

from dexlab.checks.executor import (
    KINEMATIC,
    NOISELESS,
    another_seed,
    known_kinds,
    registered,
    speaks_the_contract,
    step_budget,
)
from workers.executors import EXECUTORS


def test_every_trial_kind_of_the_contract_has_an_executor():
    assert {kind: registered(kind) for kind in known_kinds()} == dict.fromkeys(known_kinds())


@pytest.mark.parametrize("kind", sorted(EXECUTORS))
def test_executor_is_pure_and_speaks_the_contract(kind):
    assert speaks_the_contract(kind) is None


@pytest.mark.parametrize("kind", sorted(set(EXECUTORS) - NOISELESS))
def test_another_seed_gives_another_result(kind):
    """The seed drives the trial's sensor noise (or, for null, is echoed)."""
    assert another_seed(kind) is None


@pytest.mark.parametrize("kind", sorted(set(EXECUTORS) - KINEMATIC))
def test_the_step_budget_is_enforced(kind):
    """Null and som_babble step no physics (babbling poses the finger kinematically)."""
    assert step_budget(kind) is None
