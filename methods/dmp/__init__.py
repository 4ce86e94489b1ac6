"""Dynamic movement primitives (Kulvicius et al. 2012) for Solak & Jamone's object trajectories."""

from methods.dmp.kulvicius import KulviciusDmp
from methods.dmp.pose import goal_pose, orthonormalise_frames, pose_error, pose_rollout
from methods.dmp.stored import dmp_of

__all__ = ["KulviciusDmp", "dmp_of", "goal_pose", "orthonormalise_frames", "pose_error",
           "pose_rollout"]
