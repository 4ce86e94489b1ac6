"""MuJoCo scenes built with MjSpec: the Utah/MIT-like hand, grasped objects, the ES scene."""
