"""The one contract every registered executor meets (like gymnasium's env checker)."""

from __future__ import annotations

import pytest

from schemas.trials import TRIAL_REQUEST, TRIAL_RESULT, trial_kinds
from workers.executors import EXECUTORS
from workers.runtime import _non_finite


def test_every_trial_kind_of_the_contract_has_an_executor():
    assert sorted(EXECUTORS) == sorted(trial_kinds())


@pytest.mark.parametrize("kind", sorted(EXECUTORS))
def test_executor_is_pure_and_speaks_the_contract(kind):
    executor = EXECUTORS[kind]()
    assert executor.kind == kind
    request = executor.example_request()
    assert request.kind == kind
    wire = TRIAL_REQUEST.validate_json(request.model_dump_json())  # survives the bus
    first = executor.run(wire)
    assert first.kind == kind
    assert _non_finite(first.model_dump()) is None
    again = EXECUTORS[kind]().run(wire)  # a fresh worker gives the same result
    strip = {"wall_s"}
    assert first.model_dump(exclude=strip) == again.model_dump(exclude=strip)
    assert TRIAL_RESULT.validate_json(first.model_dump_json()).model_dump(exclude=strip) == \
        first.model_dump(exclude=strip)
