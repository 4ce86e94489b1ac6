"""Dynamic movement primitives (Kulvicius et al. 2012) for Solak & Jamone's object trajectories."""

from orchestrator.dmp.kulvicius import KulviciusDmp
from orchestrator.dmp.pose import goal_pose, orthonormalise_frames, pose_rollout

__all__ = ["KulviciusDmp", "goal_pose", "orthonormalise_frames", "pose_rollout"]
