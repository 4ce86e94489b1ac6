"""The command basis of issue 14 (orchestrator/learners/es_condition.py): probes, the basis
they give, and an ES learner that measures one before it searches.

`ill_conditioned_stand_in` is a STAND-IN for the MuJoCo hand: a linear perception whose
command directions differ in steepness 30-fold, with a goal half a radian away along the flat
ones, as the real hand's +-y goals are (BENCHMARKS.md); the real executor's runs are
benchmarks (bench/es_early_phase.py).
"""

from __future__ import annotations

import json

import numpy as np

from orchestrator.learners.es import EsPrimitiveLearner
from orchestrator.learners.es_condition import STEP, basis, probe_commands
from orchestrator.local import run_local
from schemas.es import (
    EsGoal,
    EsPrimitiveJob,
    EsTrialRequest,
    EsTrialResult,
    NoiseSpec,
    OptimizerSpec,
)

ROTATION = np.linalg.qr(np.random.default_rng(3).normal(size=(6, 6)))[0]
POSE_GAIN = ROTATION @ np.diag([200.0, 100.0, 50.0, 25.0, 12.0, 6.0]) @ ROTATION.T
"""mm and deg per rad: steep and flat command directions, not along the command's axes."""
GOAL = POSE_GAIN @ (0.5 * (ROTATION[:, 4] + ROTATION[:, 5]) / np.sqrt(2))
"""The pose of a command 0.5 rad from the start along the two flattest directions."""
WEIGHTS = [2.0, 2.0, 2.0, 1.0, 1.0, 1.0]
FORCES = [1.0, 1.0, 1.0, 1.0]


def ill_conditioned_stand_in(req: EsTrialRequest) -> EsTrialResult:
    """Stand-in physics: pose = A x plus seeded noise, forces unchanged."""
    rng = np.random.default_rng(req.seed)
    true = np.r_[POSE_GAIN @ np.asarray(req.command), FORCES]
    noisy = true + np.r_[rng.normal(0, req.noise.pose_mm, 6), np.zeros(4)]
    return EsTrialResult(perception=noisy.tolist(), true_perception=true.tolist(),
                         hand_config=[0.2] * 16, grasp_forces=FORCES)


def test_probes_are_central_differences_along_each_element():
    probes = np.array(probe_commands([0.1, 0.0, -0.1]))
    assert probes.shape == (6, 3)
    assert np.allclose(probes[0] - probes[1], [2 * STEP, 0, 0])
    assert np.allclose(probes[4] - probes[5], [0, 0, 2 * STEP])
    assert np.allclose(probes.mean(axis=0), [0.1, 0.0, -0.1])


def test_the_basis_makes_the_hessian_isotropic_at_the_flattest_direction():
    weights = WEIGHTS + [1.0] * 4
    perceptions = [np.r_[POSE_GAIN @ np.asarray(x), FORCES]
                   for x in probe_commands([0.0] * 6)]
    m = basis(perceptions, weights)
    jac = np.vstack([POSE_GAIN, np.zeros((4, 6))])
    hess = 2 * jac.T @ np.diag(weights) @ jac
    values = np.linalg.eigvalsh(m.T @ hess @ m)
    assert np.allclose(values, np.linalg.eigvalsh(hess)[0], rtol=1e-6)


def job(precondition: bool, seed: int = 0) -> EsPrimitiveJob:
    return EsPrimitiveJob(
        seed=seed, goal=EsGoal(pose=tuple(GOAL.tolist())), weights=WEIGHTS + [0.0] * 4,
        noise=NoiseSpec(pose_mm=0.2, pose_deg=0.2, force_n=0.0),
        optimizer=OptimizerSpec(threshold=-5.0, max_generations=150,
                                precondition=precondition))


def test_a_preconditioned_entry_probes_first_then_searches_x0_plus_m_u():
    learner = EsPrimitiveLearner.create(job(True), {})
    first = learner.ask()
    assert [a.request.command for a in first] == probe_commands([0.0] * 6)
    assert learner.ask() == []  # nothing more until the probes are told
    resumed = EsPrimitiveLearner.from_state(job(True), json.loads(json.dumps(learner.state())))
    for a in first:
        resumed.tell(a.key, ill_conditioned_stand_in(a.request), None)
    entry = resumed.entries[0]
    assert entry.phase == "search" and entry.basis is not None
    generation = resumed.ask()
    commands = np.array([a.request.command for a in generation])
    assert np.allclose(commands, [entry.command(u) for u in entry.points])
    assert not np.allclose(commands, entry.points)  # the basis is not the identity
    # a checkpoint keeps the optimiser's points only where they differ from the commands
    again = EsPrimitiveLearner.from_state(job(True), json.loads(json.dumps(resumed.state())))
    assert again.entries[0].points == entry.points and "points" in entry.part()
    plain = EsPrimitiveLearner.create(job(False), {})
    plain.ask()
    assert "points" not in plain.entries[0].part()
    assert EsPrimitiveLearner.from_state(job(False), json.loads(json.dumps(
        plain.state()))).entries[0].points == plain.entries[0].candidates


def test_on_an_ill_conditioned_hand_the_basis_needs_fewer_trials():
    """Trials until the optimiser's parent meets the threshold (the budget where it never
    does), the probes included: the basis needs well under two thirds of the plain search's."""
    trials = {}
    for pre in (False, True):
        runs = [run_local(EsPrimitiveLearner.create(job(pre, s), {}),
                          ill_conditioned_stand_in).result() for s in range(5)]
        assert all(r["condition_trials"] == (12 if pre else 0) for r in runs)
        trials[pre] = np.median([r["trials"] if "target" in r["stop"] else 451 for r in runs])
    assert trials[True] < 0.6 * trials[False], trials


def test_a_failed_probe_leaves_the_plain_command():
    learner = EsPrimitiveLearner.create(job(True), {})
    probes = learner.ask()
    for k, a in enumerate(probes):
        learner.tell(a.key, None if k == 3 else ill_conditioned_stand_in(a.request),
                     None if k != 3 else "worker died")
    entry = learner.entries[0]
    assert entry.phase == "search" and np.allclose(entry.basis, np.eye(6))
