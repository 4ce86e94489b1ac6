"""One contract check's outcome: the kind, the check, and what failed (None when it passed)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass


@dataclass(frozen=True)
class Outcome:
    """One check of one kind, as `dexlab check` prints it."""

    kind: str
    check: str
    problem: str | None = None

    def line(self) -> str:
        """`ok   KIND: CHECK` or `FAIL KIND: CHECK: what failed`."""
        if self.problem is None:
            return f"ok   {self.kind}: {self.check}"
        return f"FAIL {self.kind}: {self.check}: {self.problem}"


def attempt(kind: str, check: str, run: Callable[[], str | None]) -> Outcome:
    """Run one check; an exception it raises is its problem, so one broken kind or check never
    hides the others."""
    try:
        problem = run()
    except Exception as exc:  # a new kind's bug, reported as what failed
        problem = f"raised {type(exc).__name__}: {exc}"
    return Outcome(kind, check, problem)
