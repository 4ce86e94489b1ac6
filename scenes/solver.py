"""The solver-settings part every scene is composed with: the MjSpec option fields it sets.

One place for the step, integrator and contact solver, so that the scenes that hold a fingertip
grasp (scenes/es_scene.py, scenes/allegro_hand.py) share one setting and the
push world (scenes/push_world.py) states that it keeps MuJoCo's contact defaults.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco


@dataclass(frozen=True)
class SolverSettings:
    """Step, integrator and contact-solver options; the defaults past the integrator are
    MuJoCo's own (pyramidal cone, impratio 1, no noslip, 100 iterations)."""

    timestep_s: float
    integrator: mujoco.mjtIntegrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    """implicitfast: velocity-dependent forces (joint damping, servo damping) are implicit."""
    cone: mujoco.mjtCone = mujoco.mjtCone.mjCONE_PYRAMIDAL
    impratio: float = 1.0
    noslip_iterations: int = 0
    iterations: int = 100

    def apply(self, spec: mujoco.MjSpec) -> None:
        """Set these fields of `spec.option` (the others keep MuJoCo's defaults)."""
        opt = spec.option
        opt.timestep = self.timestep_s
        opt.integrator = self.integrator
        opt.cone = self.cone
        opt.impratio = self.impratio
        opt.noslip_iterations = self.noslip_iterations
        opt.iterations = self.iterations


def grasp_solver(timestep_s: float) -> SolverSettings:
    """The settings that hold a fingertip grasp (docs/facts.md): elliptic friction cone,
    impratio 10 and 10 noslip iterations; MuJoCo's defaults drop the object within seconds."""
    return SolverSettings(timestep_s=timestep_s, cone=mujoco.mjtCone.mjCONE_ELLIPTIC,
                          impratio=10.0, noslip_iterations=10, iterations=100)
