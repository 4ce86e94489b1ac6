"""The `dexlab` command: a thin layer over the client library and the services."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # MuJoCo picks its GL backend at first import
