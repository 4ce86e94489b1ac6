"""The `dexlab` command: a thin layer over the client library and the services."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # MuJoCo picks its GL backend at first import
# One BLAS thread per process (read when numpy is first imported): Dexlab scales by processes
# (a worker runs one trial at a time, on small matrices), and OpenBLAS's default pool of one
# spinning thread per core costs each process 0.1 CPU-s at start-up and steals the cores that
# the machine's other workers and services run on.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
