"""Checkpoint migrations: a learner's saved state from an older layout into the current one.

One function per version step, applied in order, so a checkpoint of any older version resumes;
a newer one is refused (schemas.versions.NewerDataError). Unversioned checkpoints are versions
0 or 1, told apart by their shape.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from schemas.versions import CHECKPOINT_VERSION, NewerDataError

ES_KINDS = ("es_primitive", "es_table")

State = dict[str, Any]


def _v0_to_v1(kind: str, state: State) -> State:
    """An ES learner's `entries` became `parts`; a novelty shape gained `twins` (which faces
    mirror which). A v0 shape never recorded that, so none is assumed: every face is its
    own twin and all are explored, as a v0 learner did."""
    if kind in ES_KINDS and "entries" in state:
        state = {**{k: v for k, v in state.items() if k != "entries"},
                 "parts": state["entries"]}
    if kind == "novelty_explore":
        state = {**state, "shapes": [
            {**s, "twins": s.get("twins", list(range(len(s["vertices_px"]))))}
            for s in state.get("shapes", [])]}
    return state


def _v1_to_v2(kind: str, state: State) -> State:
    """An ES entry's per-generation history moved out of its part into log rows, which the
    database hands back under `log`."""
    if kind in ES_KINDS:
        state = {**state, "parts": [
            {**{k: v for k, v in p.items() if k != "history"},
             "log": p["history"] if "history" in p else p.get("log", [])}
            for p in state.get("parts", [])]}
    return state


def _v2_to_v3(kind: str, state: State) -> State:
    """A novelty shape gained `stored_id` (the store's id of a shape the job started from),
    `met` (whether the job has seen it) and `unpushed` (the faces its object left unpushed, and
    why): a v2 job started with an empty memory, so none is stored, every one was met, and
    what it left unpushed was not recorded (None)."""
    if kind == "novelty_explore":
        state = {**state, "shapes": [{"stored_id": None, "met": True, "unpushed": None, **s}
                                     for s in state.get("shapes", [])]}
    return state


STEPS: dict[int, Callable[[str, State], State]] = {0: _v0_to_v1, 1: _v1_to_v2, 2: _v2_to_v3}
"""STEPS[v] turns version v into version v + 1."""


def _spec_v1_to_v2(kind: str, spec: State) -> State:
    """A novelty job's shape memory gained a measure and an outline signature; a job started
    before keeps the rule it started with (matchShapes I1, vertex count only)."""
    if kind == "novelty_explore" and "match_measure" not in spec:
        spec = {**spec, "match_measure": "i1", "match_signature": False}
    return spec


def _spec_v2_to_v3(kind: str, spec: State) -> State:
    """A novelty job gained `memory`; one started before began with an empty memory, so it is
    shown as `fresh`, as it ran."""
    if kind == "novelty_explore" and "memory" not in spec:
        spec = {**spec, "memory": "fresh"}
    return spec


SPEC_STEPS: dict[int, Callable[[str, State], State]] = {0: lambda kind, spec: spec,
                                                        1: _spec_v1_to_v2, 2: _spec_v2_to_v3}
"""SPEC_STEPS[v] turns a job spec stored beside a version-v checkpoint into version v + 1."""


def migrate_spec(kind: str, spec: State, version: int | None) -> State:
    """A stored job spec (beside a checkpoint of `version`; None: 1 or older) in the current
    layout, so a resumed job goes on with the settings it started with."""
    return _step_up(SPEC_STEPS, "the job's spec", kind, spec, 1 if version is None else version)


def unversioned_version(kind: str, state: State) -> int:
    """The version of a checkpoint written before versions were recorded: 0 or 1."""
    if kind in ES_KINDS and "entries" in state:
        return 0
    if kind == "novelty_explore" and any("twins" not in s for s in state.get("shapes", [])):
        return 0
    return 1


def migrate_checkpoint(kind: str, state: State, version: int | None) -> State:
    """`state` (of a `kind` job, written with `version`; None: not recorded) in the current
    layout."""
    v = unversioned_version(kind, state) if version is None else version
    return _step_up(STEPS, "the checkpoint", kind, state, v)


def _step_up(steps: dict[int, Callable[[str, State], State]], what: str, kind: str,
             doc: State, version: int) -> State:
    """`doc` of `version` through each step up to CHECKPOINT_VERSION; newer is refused."""
    if version > CHECKPOINT_VERSION:
        raise NewerDataError(what, version, CHECKPOINT_VERSION)
    for v in range(version, CHECKPOINT_VERSION):
        doc = steps[v](kind, doc)
    return doc
