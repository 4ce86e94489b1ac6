"""The SOM calibration learner (paper 002, section 2.1): babbling, Kohonen maps, their test."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from methods.es.optim.base import rng_from_state, rng_state
from methods.novelty.som import som_map, train_som
from orchestrator.learners.base import Ask, NewPrimitive, SpecLearner
from schemas.jobs import Progress
from schemas.novelty import SomBabbleRequest, SomBabbleResult, SomCalibrateJob, SomData, SomMap
from schemas.trials import TrialResult

MAX_BABBLE_ROUNDS = 3
"""Babbling is asked again (for the poses whose LED was out of view) at most this often."""

def _stats(errors: list[float]) -> tuple[float | None, float | None]:
    if not errors:
        return None, None
    return float(np.median(errors)), float(np.percentile(errors, 90))


class SomCalibrateLearner(SpecLearner):
    """Motor babbling -> Kohonen map -> positioning test, for `som_calibrate` jobs (section 2.1).

    Babbling draws the knuckle angle at random and one flexion angle shared by the middle and
    distal joints (a tendon-coupled finger): with three free hinges a tip point has a continuum
    of joint solutions, and a map node averaging several of them is none of them. Each flexion
    sign gets its own map (curl +1 pushes rightwards, -1 leftwards). The test moves the tip to
    held-out babbled points through each map and, as a baseline, to the nearest babbled sample.
    """

    job = SomCalibrateJob

    def __init__(self, spec: SomCalibrateJob, state: dict[str, Any] | None = None) -> None:
        self.spec = spec
        if state is None:
            state = {"rng": rng_state(np.random.default_rng(spec.seed)), "phase": "babble",
                     "asked": False, "pending": [], "samples": [], "maps": [], "tests": {},
                     "errors": {}, "mm_per_px": None, "emitted": False, "failures": 0,
                     "rounds": 0}
        self.s = state
        self.rng = rng_from_state(state["rng"])

    def _keep_rng(self) -> None:
        self.s["rng"] = rng_state(self.rng)

    def ask(self) -> list[Ask]:
        """All babbling batches at once, then all positioning tests at once."""
        s, spec = self.s, self.spec
        if s["asked"] or s["phase"] == "done":
            return []
        asks: list[Ask] = []
        if s["phase"] == "babble":
            s["rounds"] += 1
            n = spec.samples - len(s["samples"])
            q1 = self.rng.uniform(*np.radians(spec.base_range_deg), n)
            flex = self.rng.uniform(-math.radians(spec.flex_deg), math.radians(spec.flex_deg), n)
            poses = [(float(a), float(f), float(f)) for a, f in zip(q1, flex, strict=True)]
            for i in range(0, n, spec.batch):
                key = f"babble-{len(s['samples'])}-{i}"
                asks.append(Ask(key, SomBabbleRequest(world=spec.world,
                                                      joints=poses[i:i + spec.batch])))
        else:
            for key, test in s["tests"].items():
                if test["mode"] == "som":
                    req = SomBabbleRequest(world=spec.world, targets_px=test["targets"],
                                           som=SomMap(**s["maps"][test["map"]]))
                else:
                    req = SomBabbleRequest(world=spec.world, joints=test["joints"])
                asks.append(Ask(key, req))
        s["pending"] = [a.key for a in asks]
        s["asked"] = True
        self._keep_rng()
        return asks

    def tell(self, key: str, result: TrialResult | None, error: str | None = None) -> None:
        """Collect babbled samples or test errors; a failed batch is asked again."""
        s = self.s
        if key not in s["pending"]:
            return
        s["pending"].remove(key)
        if not isinstance(result, SomBabbleResult):
            s["failures"] += 1
        elif s["phase"] == "babble":
            s["mm_per_px"] = result.mm_per_px
            s["samples"] += [[list(tip), list(q)] for tip, q in
                             zip(result.tip_px, result.joints, strict=True) if tip is not None]
        else:
            test = s["tests"][key]
            s["errors"][key] = [float(math.hypot(seen[0] - t[0], seen[1] - t[1]))
                                for seen, t in zip(result.tip_px, test["targets"], strict=True)
                                if seen is not None]
        if s["pending"]:
            return
        s["asked"] = False
        if s["phase"] == "babble":
            if (len(s["samples"]) < self.spec.rows * self.spec.cols // 2
                    and s["rounds"] < MAX_BABBLE_ROUNDS):
                return
            self._train()
        elif s["phase"] == "test":
            if len(s["errors"]) < len(s["tests"]):
                return
            s["phase"] = "done"

    def _train(self) -> None:
        """One map per flexion sign, trained on all but the held-out test points."""
        s, spec = self.s, self.spec
        samples = s["samples"]
        for curl in (1, -1):
            own = [x for x in samples if (x[1][1] >= 0) == (curl == 1)]
            if len(own) < 8:
                continue
            order = self.rng.permutation(len(own))
            n_test = min(spec.test_points // 2, len(own) // 4)
            test = [own[i] for i in order[:n_test]]
            train = [own[i] for i in order[n_test:]]
            px = np.array([x[0] for x in train])
            q = np.array([x[1] for x in train])
            w_px, w_q = train_som(px, q, spec.rows, spec.cols, spec.epochs, self.rng)
            m = som_map(w_px, w_q, spec.rows, spec.cols)
            m.curl = curl
            s["maps"].append(m.model_dump(mode="json"))
            if test:
                targets = [x[0] for x in test]
                nearest = [train[int(np.argmin(np.hypot(*(px - t).T)))][1] for t in targets]
                i = len(s["maps"]) - 1
                s["tests"][f"test-som-{curl}"] = {"mode": "som", "map": i, "targets": targets}
                s["tests"][f"test-nearest-{curl}"] = {"mode": "nearest", "map": i,
                                                      "targets": targets, "joints": nearest}
        s["phase"] = "test" if s["tests"] else "done"
        self._keep_rng()

    @property
    def done(self) -> bool:
        """Maps trained and measured."""
        return self.s["phase"] == "done"

    def progress(self) -> Progress:
        """Babbled samples seen so far, and the phase."""
        s = self.s
        return Progress(done=len(s["samples"]), total=self.spec.samples, unit="samples seen",
                        message=f"phase {s['phase']}")

    def _errors(self, mode: str) -> list[float]:
        """Every test error (px) of the "som" or "nearest" tests."""
        s = self.s
        return [e for k, errs in s["errors"].items() if s["tests"][k]["mode"] == mode
                for e in errs]

    def som_data(self) -> SomData:
        """The trained maps with their measured positioning error."""
        med, p90 = _stats(self._errors("som"))
        base, _ = _stats(self._errors("nearest"))
        mmpx = self.s["mm_per_px"] or 0.0
        return SomData(world=self.spec.world, maps=[SomMap(**m) for m in self.s["maps"]],
                       samples_seen=len(self.s["samples"]), error_px_median=med,
                       error_px_p90=p90, error_mm_median=None if med is None else med * mmpx,
                       nearest_sample_px_median=base)

    def take_primitives(self) -> list[NewPrimitive]:
        """The "som" primitive, once, when done."""
        if not self.done or self.s["emitted"] or not self.s["maps"]:
            return []
        self.s["emitted"] = True
        data = self.som_data()
        return [NewPrimitive(key="som", table=self.spec.table, quality=data.error_px_median,
                             data=data)]

    def result(self) -> dict[str, Any]:
        """Samples seen and positioning errors (px and mm)."""
        d = self.som_data() if self.s["maps"] else None
        return {"samples_seen": len(self.s["samples"]), "maps": len(self.s["maps"]),
                "failed_trials": self.s["failures"],
                **({} if d is None else d.model_dump(include={
                    "error_px_median", "error_px_p90", "error_mm_median",
                    "nearest_sample_px_median"}))}

    def state(self) -> dict[str, Any]:
        """Samples, maps, tests and the RNG, as JSON."""
        self._keep_rng()
        return self.s
