"""The dmp_refine learner: black-box search over a DMP correction, on the hand (DMPBBO's idea).

Three phases, each a batch of `dmp_exec` rollouts asked at once: the plain (uncorrected)
reproduction on the job's `repetitions` seeds (generation 0); the search, a population of
corrections a generation (CMA-ES or the modified ES over `methods.dmp.correction`'s
vector), every rollout of generation g on seed (g - 1) mod repetitions, so that a generation's
candidates are ranked on the same grasp; and the evaluation of the optimiser's recommendation
(CMA-ES's mean, the modified ES's parent) and of the best rollout's correction on the same
seeds as the plain one; the better of the two is the refined DMP. The seeds are
dmp_reproduce's (`trial_seed(job seed, repetition, attempt)`), so generation 0 is exactly the
dmp_reproduce job with the same conditions and seed. A rollout's cost is e_p (cm) + w e_R
(rad) + a penalty for a drop or a lost contact (`DmpCostSpec`). A failed trial is asked again
with the next attempt's seed, up to MAX_ATTEMPTS times; then the search is told +inf.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from methods.dmp import KulviciusDmp, dmp_of, pose_rollout
from methods.dmp.correction import Correction, corrected, correction_size, decode
from methods.es.optim import CmaES, ModifiedES, restore
from methods.es.optim.base import Optimizer
from orchestrator.learners.base import Ask, NewPrimitive, SpecLearner, expect_spec
from orchestrator.learners.dmp import (
    MAX_ATTEMPTS,
    duration_of,
    goals,
    planned_start,
    task_report,
    task_text,
    trial_seed,
)
from schemas.dmp import (
    DmpCostSpec,
    DmpExecRequest,
    DmpExecResult,
    DmpPrimitiveData,
    DmpRefineJob,
    DmpRefinement,
)
from schemas.jobs import JobSpec, Progress
from schemas.store import Primitive
from schemas.trials import TrialResult


def rollout_cost(result: DmpExecResult, cost: DmpCostSpec) -> float:
    """e_p (cm) + w e_R (rad), plus the drop and lost-contact penalties the rollout earned."""
    return (result.e_p_cm + cost.rotation_weight * result.e_r_rad
            + cost.drop_penalty * (not result.stable) + cost.contact_penalty * (not result.intact))


def _summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Mean cost over the rollouts that ran, e_p and e_R over those that kept the object."""
    ran = [r for r in rows if r.get("cost") is not None]
    kept = [r for r in ran if r["stable"]]
    return {"cost": float(np.mean([r["cost"] for r in ran])) if ran else None,
            "e_p_cm": float(np.mean([r["e_p_cm"] for r in kept])) if kept else None,
            "e_r_rad": float(np.mean([r["e_r_rad"] for r in kept])) if kept else None,
            "stable": sum(r["stable"] for r in ran), "intact": sum(r["intact"] for r in ran),
            "rollouts": len(rows), "failed": len(rows) - len(ran)}


def _lower(value: float | None, than: float | None) -> float | None:
    """How much lower `value` is than `than`, as a fraction of it (None when unknown)."""
    if value is None or than is None or than <= 0:
        return None
    return 1.0 - value / than


class DmpRefineLearner(SpecLearner):
    """Refines a stored DMP for one reproduction; emits the refined DMP with its record."""

    job = DmpRefineJob
    needs = "dmp_id"

    def __init__(self, spec: DmpRefineJob, parent: DmpPrimitiveData, table: str,
                 state: dict[str, Any] | None = None) -> None:
        self.spec = spec
        self.parent = parent
        self.table = table
        st = state or {}
        self.goal: list[float] = st.get("goal") or goals(spec, parent)[1].tolist()
        self.phase: str = st.get("phase", "plain")
        self.generation: int = st.get("generation", 0)
        self.batch: dict[str, Any] = st.get("batch") or self._batch(
            [[0.0] * correction_size(spec.correction)], list(range(spec.repetitions)))
        self.optimiser: dict[str, Any] | None = st.get("optimiser")
        self.plain: list[dict[str, Any]] = st.get("plain", [])
        self.rollouts: list[dict[str, Any]] = st.get("rollouts", [])
        self.cost_curve: list[float | None] = st.get("cost_curve", [])
        self.finals: list[list[dict[str, Any]]] = st.get("finals", [])
        self.chosen: int | None = st.get("chosen")
        self.failure: str | None = st.get("failure")
        self.emitted: bool = st.get("emitted", False)
        self.told: int = st.get("told", 0)

    # -- batches: the rollouts of one phase or generation, each a (candidate, seed) slot --

    def _batch(self, xs: list[list[float]], reps: list[int]) -> dict[str, Any]:
        """Every candidate in `xs` on every repetition's seed in `reps`, none asked yet."""
        slots = [[i, r] for i in range(len(xs)) for r in reps]
        return {"xs": xs, "slots": slots, "attempts": [0] * len(slots),
                "pending": [False] * len(slots), "outcomes": [None] * len(slots)}

    def _key(self, slot: int) -> str:
        return f"{self.phase}{self.generation}-s{slot}-a{self.batch['attempts'][slot]}"

    def _corrected(self, x: list[float]) -> tuple[Correction, KulviciusDmp, np.ndarray]:
        """The correction x describes, the corrected DMP and its goal."""
        fix = decode(np.asarray(x), self.spec.correction)
        return fix, *corrected(dmp_of(self.parent), np.asarray(self.goal), fix)

    def _request(self, slot: int) -> DmpExecRequest:
        """The rollout of a slot's corrected DMP, scored against the planned goal."""
        spec, batch = self.spec, self.batch
        i, rep = batch["slots"][slot]
        _, dmp, goal = self._corrected(batch["xs"][i])
        times, frames, response = pose_rollout(dmp, planned_start(spec, self.parent), goal,
                                               duration_of(spec, self.parent), spec.n_samples)
        placed = tuple(a + b for a, b in zip(spec.grasp.object_offset_mm, spec.start_offset_mm,
                                             strict=True))
        return DmpExecRequest(seed=trial_seed(spec.seed, rep, batch["attempts"][slot]),
                              grasp=spec.grasp.model_copy(update={"object_offset_mm": placed}),
                              settings=spec.settings, goal_frame=spec.goal_frame,
                              times_s=times.tolist(), trajectory=frames.tolist(),
                              start_response=response.tolist(), goal=self.goal)

    def ask(self) -> list[Ask]:
        if self.done:
            return []
        batch, asks = self.batch, []
        for slot, outcome in enumerate(batch["outcomes"]):
            if outcome is None and not batch["pending"][slot]:
                batch["attempts"][slot] += 1
                batch["pending"][slot] = True
                asks.append(Ask(key=self._key(slot), request=self._request(slot),
                                group="batch"))  # the learner waits on the whole batch
        return asks

    def tell(self, key: str, result: TrialResult | None, error: str | None = None) -> None:
        batch = self.batch
        slot = next((s for s in range(len(batch["slots"]))
                     if batch["pending"][s] and self._key(s) == key), None)
        if slot is None:  # a stale or duplicate result
            return
        batch["pending"][slot] = False
        i, rep = batch["slots"][slot]
        if isinstance(result, DmpExecResult) or batch["attempts"][slot] >= MAX_ATTEMPTS:
            self.told += 1
        if isinstance(result, DmpExecResult):
            batch["outcomes"][slot] = {
                "generation": self.generation, "x": batch["xs"][i], "repetition": rep,
                "cost": rollout_cost(result, self.spec.cost), "e_p_cm": result.e_p_cm,
                "e_r_rad": result.e_r_rad, "stable": result.stable, "intact": result.intact,
                "start_frame": result.start_frame, "final_frame": result.final_frame}
        elif batch["attempts"][slot] >= MAX_ATTEMPTS:
            batch["outcomes"][slot] = {"generation": self.generation, "x": batch["xs"][i],
                                       "repetition": rep, "cost": None,
                                       "error": error or "no result"}
        if all(o is not None for o in batch["outcomes"]):
            self._conclude()

    # -- phases --

    def _conclude(self) -> None:
        """The batch is complete: record it and start the next one (or finish)."""
        outcomes = self.batch["outcomes"]
        if self.phase == "plain":
            self.plain = outcomes
            plain = _summary(outcomes)
            if plain["cost"] is None:
                self.failure = (f"the plain reproduction failed on every seed: "
                                f"{outcomes[0].get('error')}")
                return
            self.cost_curve.append(plain["cost"])
            self.optimiser = self._new_optimiser().state()
            self.phase = "search"
            self._next_generation()
        elif self.phase == "search":
            opt = restore(self.optimiser or {})
            costs = [o["cost"] for o in outcomes]
            opt.tell([np.asarray(x) for x in self.batch["xs"]],
                     [float("inf") if c is None else c for c in costs])
            self.optimiser = opt.state()
            self.rollouts.extend(outcomes)
            ran = [c for c in costs if c is not None]
            self.cost_curve.append(min(ran) if ran else None)
            if len(self.rollouts) + self._per_generation() > self.spec.budget or opt.stop():
                self._final(opt)
            else:
                self._next_generation()
        else:
            self.finals = [outcomes[k:k + self.spec.repetitions]
                           for k in range(0, len(outcomes), self.spec.repetitions)]
            costs = [_summary(rows)["cost"] for rows in self.finals]
            if all(c is None for c in costs):
                self.failure = (f"the refined DMP failed on every seed: "
                                f"{outcomes[0].get('error')}")
                return
            self.chosen = int(np.argmin([np.inf if c is None else c for c in costs]))
            self.phase = "done"

    def _per_generation(self) -> int:
        return self.spec.popsize if self.spec.optimiser == "cma" else 3

    def _new_optimiser(self) -> Optimizer:
        spec = self.spec
        x0 = np.zeros(correction_size(spec.correction))
        rng = np.random.default_rng(np.random.SeedSequence([spec.seed, 12]))
        generations = spec.budget // self._per_generation()
        if spec.optimiser == "cma":
            return CmaES(x0, spec.sigma0, popsize=spec.popsize, max_generations=generations,
                         rng=rng)
        return ModifiedES(x0, spec.sigma0, spec.sigma0, max_generations=generations, rng=rng)

    def _next_generation(self) -> None:
        opt = restore(self.optimiser or {})
        xs = [x.tolist() for x in opt.ask()]
        self.optimiser = opt.state()
        self.generation += 1
        self.batch = self._batch(xs, [(self.generation - 1) % self.spec.repetitions])

    def _final(self, opt: Optimizer) -> None:
        """Evaluate the optimiser's recommendation and the best rollout's correction."""
        mean = opt.recommend().tolist()
        ran = [r for r in self.rollouts if r["cost"] is not None]
        xs = [mean]
        if ran:
            best = min(ran, key=lambda r: r["cost"])["x"]
            if not np.allclose(best, mean):
                xs.append(best)
        self.phase = "final"
        self.generation += 1
        self.batch = self._batch(xs, list(range(self.spec.repetitions)))

    # -- the protocol's reports --

    @property
    def done(self) -> bool:
        return self.phase == "done" or self.failure is not None

    def _planned_total(self) -> int:
        per = self._per_generation()
        return self.spec.repetitions * 3 + self.spec.budget // per * per

    def progress(self) -> Progress:
        known = [c for c in self.cost_curve if c is not None]
        return Progress(done=self.told, total=max(self.told, self._planned_total()),
                        unit="rollouts", best=-min(known) if known else None,
                        message=self.failure or (task_text(self._task()) if self.done else ""))

    def _task(self) -> dict[str, Any]:
        """The refined DMP's error to the task's (the planned) goal over its evaluation, with
        the corrected goal it aims at; no errors before it is chosen."""
        rows, aim = [], None
        if self.phase == "done" and self.failure is None:
            assert self.chosen is not None
            rows = [r for r in self.finals[self.chosen] if r.get("cost") is not None]
            aim = self._corrected(self.finals[self.chosen][0]["x"])[2]
            if np.allclose(aim, self.goal, rtol=0.0, atol=1e-12):
                aim = None
        start = planned_start(self.spec, self.parent).tolist()
        return task_report(rows, start, self.goal, None if aim is None else aim.tolist())

    def _refined(self) -> tuple[DmpPrimitiveData, dict[str, Any]]:
        """The chosen correction's DMP and its summary."""
        assert self.chosen is not None
        x = self.finals[self.chosen][0]["x"]
        fix, dmp, goal = self._corrected(x)
        plain, refined = _summary(self.plain), _summary(self.finals[self.chosen])
        record = DmpRefinement(
            parent_id=self.spec.dmp_id, planned_goal=self.goal,
            goal_offset_mm=tuple((fix.goal_offset_m * 1000.0).tolist()),
            goal_rotation_deg=tuple(fix.goal_rotation_deg.tolist()),
            kernel_weights_mm=(fix.weights_m * 1000.0).tolist(),
            rollout_costs=[r["cost"] for r in self.rollouts], cost_curve=self.cost_curve,
            plain_cost=plain["cost"], refined_cost=refined["cost"])
        data = self.parent.model_copy(update={
            "offsets": dmp.offsets.tolist(), "goal": goal.tolist(),
            "tau_s": duration_of(self.spec, self.parent), "refinement": record})
        return data, {"plain": plain, "refined": refined, "correction": {
            "x": x, "goal_offset_mm": record.goal_offset_mm,
            "goal_rotation_deg": record.goal_rotation_deg,
            "kernel_weights_mm": record.kernel_weights_mm}}

    def take_primitives(self) -> list[NewPrimitive]:
        if self.phase != "done" or self.failure is not None or self.emitted:
            return []
        self.emitted = True
        data, summary = self._refined()
        return [NewPrimitive(key="refined", table=self.table, quality=-summary["refined"]["cost"],
                             data=data)]

    def result(self) -> dict[str, Any]:
        head: dict[str, Any] = {"dmp_id": self.spec.dmp_id, "failure": self.failure,
                                "cost_curve": self.cost_curve,
                                "rollout_costs": [r["cost"] for r in self.rollouts],
                                "search_rollouts": len(self.rollouts),
                                "evaluation_rollouts": len(self.plain)
                                + sum(map(len, self.finals)),
                                "plain": _summary(self.plain) if self.plain else None,
                                **self._task()}
        if self.phase != "done" or self.failure is not None:
            return head
        _, summary = self._refined()
        plain, refined = summary["plain"], summary["refined"]
        chosen = "recommendation" if self.chosen == 0 else "best rollout"
        return {**head, **summary, "chosen": chosen,
                "e_p_lower": _lower(refined["e_p_cm"], plain["e_p_cm"]),
                "e_r_lower": _lower(refined["e_r_rad"], plain["e_r_rad"]),
                "improved": refined["cost"] < plain["cost"]}

    def state(self) -> dict[str, Any]:
        return {"goal": self.goal, "phase": self.phase, "generation": self.generation,
                "batch": self.batch, "optimiser": self.optimiser, "plain": self.plain,
                "rollouts": self.rollouts, "cost_curve": self.cost_curve,
                "finals": self.finals, "chosen": self.chosen, "failure": self.failure,
                "emitted": self.emitted, "told": self.told, "table": self.table,
                "parent": self.parent.model_dump(mode="json")}

    @classmethod
    def create(cls, spec: JobSpec, primitives: dict[str, Primitive]) -> DmpRefineLearner:
        spec, prim = cls.needed(spec, primitives, DmpPrimitiveData, "DMP primitive")
        duration_of(spec, prim.data)  # a duration_scale past the longest reproduction is refused
        return cls(spec, prim.data, spec.table or prim.table)

    @classmethod
    def from_state(cls, spec: JobSpec, state: dict[str, Any]) -> DmpRefineLearner:
        return cls(expect_spec(spec, DmpRefineJob, cls),
                   DmpPrimitiveData.model_validate(state["parent"]), state["table"], state)
