"""The novelty-driven exploration learner (paper 002, sections 2.3-2.4).

`NoveltyExploreLearner` runs Figure 4's loop one push at a time, each push chained from the
previous one's true end state, until bored of every object. The SOM it moves the finger with
comes from orchestrator/learners/som_calibrate.py.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from methods.es.optim.base import rng_from_state, rng_state
from methods.novelty.faces import blocked_faces
from methods.novelty.memory import known_entries
from methods.novelty.rules import (
    INITIAL_FACE_NOVELTY,
    PushPrimitive,
    bored_of_face,
    bored_of_object,
    choose_face,
    half_perimeter,
    looks_down,
    mirror_twins,
    normalised_displacement,
    outward_normals,
    polygon_centroid,
    record_movement,
    resting_pose,
    update_face_novelty,
)
from orchestrator.learners.base import Ask, NewPrimitive, SpecLearner, expect_spec
from orchestrator.learners.novelty_reach import approach_reachable, curl_for, face_reachability
from orchestrator.learners.novelty_shapes import (
    explorable_novelty,
    explored_novelty,
    met_shapes,
    primitive_tails,
    push_counts,
    push_primitive_data,
    shape_data,
    twins_skipped,
    with_mirrors,
)
from schemas.jobs import JobSpec, Progress
from schemas.novelty import (
    MAX_KNOWN_SHAPES,
    KnownShape,
    NoveltyExploreJob,
    NoveltyPushRequest,
    NoveltyPushResult,
    ObjectPose,
    Observation,
    SomData,
)
from schemas.store import Primitive
from schemas.trials import TrialResult

MAX_FAILURES = 10
"""Failed trials in a row after which the current object is given up."""
RATIO_DRAWS = 8
"""Random target ratios tried for one push before settling for an unreachable one."""


class NoveltyExploreLearner(SpecLearner):
    """Figure 4's primitive generation: choose the most novel reachable face, push it at a random
    point, evaluate (Figure 3), merge or add a primitive, until bored; then the next object.

    Sequential: one trial at a time, each starting from the previous trial's true end state. An
    observation trial (no push) opens each object and follows every re-placement; an object
    pushed out of the workspace (lost from view, or with no face in reach) is put back at a
    random x on a random face. Observations whose shape is not the object's (a polygon caught
    mid-fall) are re-placed the same way. With `symmetry`, one face of each mirror pair is
    explored and its primitives are mirrored onto the other (rules.py). Eq. 3's C is counted
    per object or per primitive (`similar_count`, kept in the state so that a resumed run goes
    on with the rule it started with). Shapes and their primitives are emitted at the end.
    The memory starts from the shapes stored in the job's table (`memory` "store",
    methods/novelty/memory.py): a known object is recognised on its first look and only
    extended, and its stored shape is rewritten in place. Boredom is eq. 2 under the
    threshold with no reachable face left untried (`_bored_of`).
    """

    job = NoveltyExploreJob
    needs = "som_id"  # the SOM that moves the finger

    def __init__(self, spec: NoveltyExploreJob, som: SomData,
                 state: dict[str, Any] | None = None,
                 memory: list[dict[str, Any]] | None = None) -> None:
        self.spec = spec
        self.som = som
        if state is None:
            rng = np.random.default_rng(spec.seed)
            state = {"object": 0, "pose": None, "obs": None, "shape": None, "pending": None,
                     "pushes": 0, "object_pushes": 0, "failures": 0, "stuck": 0,
                     "shapes": list(memory or []), "log": [], "objects": [], "emitted": False,
                     "done": False,
                     "similar_count": spec.similar_count}
            self.rng = rng
            state["pose"] = self._random_pose(0)
        else:
            self.rng = rng_from_state(state["rng"])
            # a run checkpointed before eq. 3's count was a setting counted per primitive
            state.setdefault("similar_count", "primitive")
        self.s = state

    # -- helpers ---------------------------------------------------------------------------
    def _random_pose(self, obj: int) -> dict[str, float]:
        shape = self.spec.objects[obj]
        poly = np.asarray(shape.polygon_mm, dtype=float)
        poly = poly - polygon_centroid(poly)
        face = int(self.rng.integers(len(poly)))
        return resting_pose(poly, face, float(self.rng.uniform(*self.spec.start_x_range_mm)))

    def _entry(self) -> dict[str, Any]:
        return self.s["shapes"][self.s["shape"]]

    def _request(self, face: int | None, ratio: float = 0.5, curl: int = 1) -> NoveltyPushRequest:
        s, spec = self.s, self.spec
        known = [KnownShape(key=e["key"], vertices_px=e["vertices_px"]) for e in s["shapes"]]
        return NoveltyPushRequest(
            world=spec.world, shape=spec.objects[s["object"]], start=ObjectPose(**s["pose"]),
            face=face, ratio=ratio, som=None if face is None else self.som.map_for(curl),
            known_shapes=known, match_threshold=spec.match_threshold,
            match_measure=spec.match_measure, match_signature=spec.match_signature,
            seed=int(self.rng.integers(0, 2**32)))

    def _ratio(self, obs: Observation, face: int) -> float:
        """A random point along the face, drawn among those the finger can approach."""
        ratios = self.rng.uniform(*self.spec.ratio_range, RATIO_DRAWS)
        ok = approach_reachable(obs, self.som, self.spec.world, face, ratios)
        return float(ratios[int(np.argmax(ok))] if ok.any() else ratios[0])

    def _reach(self, entry: dict[str, Any], obs: Observation) -> list[bool]:
        """The faces of `obs` the finger can push, less the skipped mirror twins."""
        skipped = twins_skipped(entry)
        return [r and j not in skipped for j, r in
                enumerate(face_reachability(obs, self.som, self.spec.world))]

    def _untried(self, entry: dict[str, Any], obs: Observation) -> list[bool]:
        """Per face of `obs`: never pushed, within reach and not boring (eq. 2 alone cannot bore
        the object while one is left; `bored_of`)."""
        return [r and j not in entry["pushed"]
                and not bored_of_face(entry["face_novelty"][j], self.spec.face_boredom)
                for j, r in enumerate(self._reach(entry, obs))]

    def _bored_of(self, entry: dict[str, Any], obs: Observation) -> bool:
        """Figure 4's "bored of current object?": eq. 2 under `object_boredom` with no face
        left untried that the finger reaches from here.

        Eq. 2 alone lets the object bore while a reachable face was never tried (the mean of
        0.3, 0 and an untried 0.5 is under 0.3). The paper's own run left only faces it could
        not or need not push at 0.5 (Table 1: the bottom, on the mat, and the right face, the
        explored left one's twin), so an untried face the finger can reach is pushed first.
        Faces still unpushed at the end are reported with the rule that excused them
        (`UnpushedFace`).
        """
        return (bored_of_object(explorable_novelty(entry), self.spec.object_boredom)
                and not any(self._untried(entry, obs)))

    def _unpushed(self, entry: dict[str, Any]) -> list[dict[str, Any]]:
        """The entry's faces never pushed, each with its reason (schemas.novelty
        `UnpushedReason`), judged from the last view of the object (none: "ended")."""
        obs = None if self.s["obs"] is None else Observation(**self.s["obs"])
        reach = None if obs is None else self._reach(entry, obs)
        normals = None if obs is None else outward_normals(np.asarray(obs.vertices_mm))
        skipped, blocked = twins_skipped(entry), set(entry.get("blocked", []))
        out = []
        for j, f in enumerate(entry["face_novelty"]):
            if j in entry["pushed"]:
                continue
            if j in skipped:
                why = "mirror_twin"
            elif j in blocked:
                why = "blocked"
            elif normals is not None and looks_down(normals[j]):
                why = "on_the_mat"
            elif bored_of_face(f, self.spec.face_boredom):
                why = "boring"
            elif reach is not None and not reach[j]:
                why = "out_of_reach"
            else:
                why = "ended"
            out.append({"face": j, "reason": why})
        return out

    def _replace(self) -> None:
        """Put the object back at a random pose; it must be looked at again."""
        self.s["pose"] = self._random_pose(self.s["object"])
        self.s["obs"] = None
        self.s["stuck"] += 1

    def _finish_object(self, reason: str) -> None:
        """End the current object, noting which faces it left unpushed and by which rule."""
        s = self.s
        entry = None if s["shape"] is None else self._entry()
        s["objects"].append({"object": s["object"], "name": self.spec.objects[s["object"]].name,
                             "shape": None if entry is None else entry["key"],
                             "known": entry is not None and entry["stored_id"] is not None,
                             "pushes": s["object_pushes"], "reason": reason})
        if entry is not None:
            entry["bored"] = reason == "bored"
            entry["unpushed"] = self._unpushed(entry)
        s["object"] += 1
        s["object_pushes"] = s["stuck"] = 0
        s["shape"] = s["obs"] = None
        if s["object"] >= len(self.spec.objects):
            s["done"] = True
        else:
            s["pose"] = self._random_pose(s["object"])

    # -- protocol --------------------------------------------------------------------------
    def ask(self) -> list[Ask]:
        """One trial: look at a freshly placed object, or push the most novel reachable face (an
        untried one while eq. 2 is under the threshold); or end the object, bored."""
        s = self.s
        if s["done"] or s["pending"] is not None:
            return []
        while s["obs"] is not None:
            obs = Observation(**s["obs"])
            entry = self._entry()
            if self._bored_of(entry, obs):
                self._finish_object("bored")
                if s["done"]:
                    self._keep_rng()
                    return []
                continue
            eq2_bored = bored_of_object(explorable_novelty(entry), self.spec.object_boredom)
            reach = self._untried(entry, obs) if eq2_bored else self._reach(entry, obs)
            face = choose_face(entry["face_novelty"], reach, self.spec.face_boredom, self.rng)
            if face is not None:
                normal = outward_normals(np.asarray(obs.vertices_mm))[face]
                ratio = self._ratio(obs, face)
                key = f"push-{s['pushes']}"
                s["pending"] = {"key": key, "face": face, "ratio": ratio}
                self._keep_rng()
                return [Ask(key, self._request(face, ratio, curl_for(normal)))]
            if s["stuck"] >= 5:
                self._finish_object("no reachable face")
                if s["done"]:
                    self._keep_rng()
                    return []
            else:
                self._replace()
        key = f"look-{s['pushes']}-{len(s['log'])}-{s['stuck']}"
        s["pending"] = {"key": key, "face": None}
        self._keep_rng()
        return [Ask(key, self._request(None))]

    def tell(self, key: str, result: TrialResult | None, error: str | None = None) -> None:
        """Evaluate the push (Figure 3), update novelty and primitives, chain the end state."""
        s = self.s
        pending = s["pending"]
        if pending is None or key != pending["key"]:
            return
        s["pending"] = None
        if not isinstance(result, NoveltyPushResult):
            s["failures"] += 1
            if s["failures"] >= MAX_FAILURES:
                self._finish_object("failed trials")
            else:
                self._replace()
            self._keep_rng()
            return
        s["failures"] = 0
        if pending["face"] is None:
            self._look(result)
        else:
            self._evaluate(pending["face"], pending["ratio"], result)
        self._keep_rng()

    def _look(self, result: NoveltyPushResult) -> None:
        """An observation: find or add the shape in the memory; re-place if it is not usable."""
        s = self.s
        s["pose"] = result.true_start.model_dump()
        obs = result.before
        if not obs.found or obs.touches_border:
            self._replace()
            return
        key = result.match.key
        if key is None:
            if s["shape"] is not None:
                self._replace()
                return
            s["shapes"].append({
                "key": f"shape-{len(s['shapes'])}", "name": self.spec.objects[s["object"]].name,
                "vertices_px": [list(v) for v in obs.vertices_px], "hu": list(obs.hu),
                "face_novelty": [INITIAL_FACE_NOVELTY] * len(obs.vertices_px),
                "twins": (mirror_twins(np.asarray(obs.vertices_mm)) if self.spec.symmetry
                          else list(range(len(obs.vertices_px)))),
                "blocked": blocked_faces(np.asarray(obs.vertices_mm), self.spec.world.approach_mm,
                                         self.spec.world.tip_radius_mm, self.spec.ratio_range),
                "pushed": [], "primitives": [], "trials": 0, "bored": False,
                "stored_id": None, "met": True, "unpushed": None})
            index = len(s["shapes"]) - 1
        else:
            index = next(i for i, e in enumerate(s["shapes"]) if e["key"] == key)
            if s["shape"] is not None and index != s["shape"]:
                self._replace()
                return
            entry = s["shapes"][index]
            if not entry["met"]:  # a stored shape, recognised: its faces' rules from this view
                entry.update(met=True, twins=(
                    mirror_twins(np.asarray(obs.vertices_mm)) if self.spec.symmetry
                    else list(range(len(obs.vertices_px)))), blocked=blocked_faces(
                    np.asarray(obs.vertices_mm), self.spec.world.approach_mm,
                    self.spec.world.tip_radius_mm, self.spec.ratio_range))
        s["shape"] = index
        s["obs"] = obs.model_dump()

    def _evaluate(self, face: int, ratio: float, result: NoveltyPushResult) -> None:
        """Figure 3 on one push, then the next start (or a re-placement); boredom is judged
        on the next view (`ask`), where the faces still untried can be seen."""
        s, spec = self.s, self.spec
        entry = self._entry()
        before, after = result.before, result.after
        f_before = entry["face_novelty"][face]
        record: dict[str, Any] = {
            "push": s["pushes"], "object": s["object"], "shape": entry["key"], "face": face,
            "ratio": ratio, "outcome": result.outcome, "moved": result.moved,
            "start": result.true_start.model_dump(), "end": result.true_end.model_dump(),
            "rotation_deg": result.rotation_deg, "primitive": None}
        if result.moved and after.found and before.found:
            shift = (after.pose.x_mm - before.pose.x_mm, after.pose.z_mm - before.pose.z_mm)
            size = half_perimeter(np.asarray(before.vertices_mm))
            q = normalised_displacement(shift, result.rotation_deg, size)
            prims = [PushPrimitive(**p) for p in entry["primitives"]]
            evaluation, index, count = record_movement(
                prims, q, face, ratio, before.pose.model_dump(), shift, result.rotation_deg,
                spec.merge_dot, s["similar_count"])
            entry["primitives"] = [p.to_dict() for p in prims]
            record.update(primitive=index, displacement=[float(v) for v in q])
        elif result.moved:
            evaluation, count = "unreachable", 0
        else:
            evaluation = "unreachable" if result.outcome == "unreachable" else "no_movement"
            count = 0
        entry["face_novelty"][face] = update_face_novelty(f_before, evaluation, count,
                                                          spec.a, spec.b)
        entry["trials"] += 1
        if face not in entry["pushed"]:
            entry["pushed"].append(face)
        record.update(evaluation=evaluation, similar_count=count, novelty_before=f_before,
                      novelty_after=entry["face_novelty"][face],
                      object_novelty=explored_novelty(entry))
        s["log"].append(record)
        s["pushes"] += 1
        s["object_pushes"] += 1
        s["pose"] = result.true_end.model_dump()
        s["stuck"] = 0
        usable = (after.found and not after.touches_border and result.outcome != "lost"
                  and len(after.vertices_px) == len(entry["face_novelty"]))
        s["obs"] = after.model_dump() if usable else None
        if s["object_pushes"] >= spec.max_trials:
            self._finish_object("bored" if usable and self._bored_of(entry, after)
                                else "max_trials")
        elif (not any(face_reachability(after, self.som, spec.world)) if usable
              else not after.found or after.touches_border or result.outcome == "lost"):
            self._replace()  # out of the finger's reach, or of the camera's view

    def _keep_rng(self) -> None:
        self.s["rng"] = rng_state(self.rng)

    @property
    def done(self) -> bool:
        """Bored of (or given up on) every object."""
        return bool(self.s["done"])

    def progress(self) -> Progress:
        """Pushes so far (those that moved the object and those that moved nothing in the
        message), with the current object's novelty (eq. 2) as `best`."""
        s = self.s
        nov = explored_novelty(self._entry()) if s["shape"] is not None else None
        counts = push_counts(s["log"])
        return Progress(done=s["pushes"], total=self.spec.max_trials * len(self.spec.objects),
                        unit="pushes", best=nov,
                        message=f"object {min(s['object'] + 1, len(self.spec.objects))}"
                                f"/{len(self.spec.objects)}, {len(met_shapes(s))} shapes, "
                                f"pushes: {counts['pushes_moved']} moved it, "
                                f"{counts['pushes_still']} moved nothing")

    def take_primitives(self) -> list[NewPrimitive]:
        """Every shape the run met and its push primitives, once, when the run is over; a
        shape it started from the store is rewritten at its stored id, its primitives at the
        same tails (methods/shapes/stored.py), so the store keeps one version of each shape."""
        s = self.s
        if not s["done"] or s["emitted"]:
            return []
        s["emitted"] = True
        out = []
        for e in met_shapes(s):
            stored = e["stored_id"]
            tails = primitive_tails(e)
            keys = [e["key"] + tail for tail in tails]
            out.append(NewPrimitive(key=e["key"], table=self.spec.table,
                                    quality=explored_novelty(e), data=shape_data(e, keys),
                                    id=stored))
            for k, tail, p in zip(keys, tails, with_mirrors(e), strict=True):
                out.append(NewPrimitive(key=k, table=self.spec.table, quality=None,
                                        data=push_primitive_data(e["key"], p),
                                        id=None if stored is None else stored + tail))
        return out

    def result(self) -> dict[str, Any]:
        """Pushes (all, those that moved the object, those that moved nothing) in all and per
        object until bored, the eq. 3 count used; per shape met: whether it came from the
        store, face novelty, primitives, the faces blocked to the tip (a concave outline's
        notch; left out of eq. 2) and those never pushed with the rule that allowed it."""
        s = self.s
        log = s["log"]
        return {**push_counts(log), "similar_count": s["similar_count"],
                "objects": [{**o, **push_counts(log, o["object"])} for o in s["objects"]],
                "shapes": [{"key": e["key"], "name": e["name"], "trials": e["trials"],
                            "face_novelty": e["face_novelty"],
                            "blocked_faces": e.get("blocked", []),
                            "known": e["stored_id"] is not None,
                            "pushed_faces": sorted(e["pushed"]),
                            "unpushed_faces": e["unpushed"],
                            "primitives": len(e["primitives"])} for e in met_shapes(s)]}

    def state(self) -> dict[str, Any]:
        """The learner's state with the SOM it was given, so a resume needs no store read."""
        self._keep_rng()
        return {**self.s, "som": self.som.model_dump(mode="json")}

    @classmethod
    def _som(cls, spec: JobSpec, primitives: dict[str, Primitive]) -> SomData:
        """The job's SOM from the fetched primitives, checked against the job's camera."""
        spec, prim = cls.needed(spec, primitives, SomData, "SOM")
        som = prim.data
        if (som.world.image_width, som.world.image_height) != (
                spec.world.image_width, spec.world.image_height):
            raise ValueError("the SOM was calibrated for another camera resolution")
        return som

    @classmethod
    def memory_tables(cls, spec: JobSpec) -> list[tuple[str, str]]:
        """With `memory` "store", the shapes and push primitives of the job's table
        (`MemoryLearner`: an empty table is a first job's empty memory)."""
        spec = expect_spec(spec, NoveltyExploreJob, cls)
        if spec.memory == "fresh":
            return []
        return [("shape", spec.table), ("push_primitive", spec.table)]

    @classmethod
    def create(cls, spec: JobSpec, primitives: dict[str, Primitive]) -> NoveltyExploreLearner:
        """A fresh learner for a `novelty_explore` job, moving the finger with its SOM and
        starting from the stored shapes among `primitives` unless its `memory` is "fresh"."""
        som = cls._som(spec, primitives)
        spec = expect_spec(spec, NoveltyExploreJob, cls)
        memory = [] if spec.memory == "fresh" else known_entries(spec.table, primitives)
        room = MAX_KNOWN_SHAPES - len(spec.objects)
        if len(memory) > room:
            raise ValueError(
                f"memory: table {spec.table!r} holds {len(memory)} shapes and a push carries "
                f"at most {MAX_KNOWN_SHAPES} known shapes with this job's {len(spec.objects)} "
                f"objects: give memory \"fresh\" or another table")
        return cls(spec, som, memory=memory)

    @classmethod
    def from_state(cls, spec: JobSpec, state: dict[str, Any]) -> NoveltyExploreLearner:
        """Resume; the SOM travels in the checkpoint so no store read is needed."""
        return cls(spec, SomData(**state["som"]), {k: v for k, v in state.items()
                                                    if k != "som"})
