"""Controllers over plain arrays and MuJoCo data: PID, damped-least-squares IK, virtual springs."""
