"""The one contract every registered learner meets, run by the package's checker (`dexlab check
learner KIND` runs the same functions): created from its spec (and the stored primitives it
names), it asks wire-valid trials; its state survives JSON and `from_state`, after which it asks
exactly what the original asks; the same seed asks the same, another seed not.

The stored primitives a learner needs (a SOM, a DMP, an ES table) come from the data directory
release bcf9a82 wrote (tests/data/v1), opened through the store's own upgrade path.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from dexlab.checks.learner import (
    Stored,
    known_kinds,
    registered,
    seeded,
    speaks_the_contract,
    stored_primitives,
)
from orchestrator.learners import LEARNERS


@pytest.fixture(scope="module")
def stored() -> Stored:
    """The fixture's primitives by kind."""
    found = stored_primitives(Path(__file__).parent / "data" / "v1")
    assert sorted(found) == ["dmp", "es", "som"]
    return found


def test_every_registered_learner_has_an_example() -> None:
    assert {kind: registered(kind) for kind in known_kinds()} == dict.fromkeys(known_kinds())


@pytest.mark.parametrize("kind", sorted(LEARNERS))
def test_learner_speaks_the_contract(kind: str, stored: Stored) -> None:
    assert speaks_the_contract(kind, stored) is None


@pytest.mark.parametrize("kind", sorted(LEARNERS))
def test_same_seed_asks_the_same_and_another_seed_not(kind: str, stored: Stored) -> None:
    assert seeded(kind, stored) is None
