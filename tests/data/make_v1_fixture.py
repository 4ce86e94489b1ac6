"""Write the upgrade test's data directory with the layout of release bcf9a82 (data version 1).

Run it with that release's code first on the path, e.g.

    git worktree add /tmp/v1 bcf9a82
    PYTHONPATH=/tmp/v1 MUJOCO_GL=egl .venv/bin/python tests/data/make_v1_fixture.py OUT

It learns a SOM, records a demonstration, learns a small ES table (all stored), starts another
ES table and a novelty run,
and kills the orchestrator while those two are running, so OUT holds finished primitives, the
two jobs' checkpoints and their MCAP recordings, exactly as that release left them.
"""

from __future__ import annotations

import json
import signal
import sqlite3
import sys
import time
from pathlib import Path

from client import Client
from dexlab.stack import Stack
from schemas.dmp import DmpDemonstrateJob, OperatorMotion
from schemas.es import EsGoal, EsTableJob, ObjectSpec, OptimizerSpec
from schemas.novelty import NoveltyExploreJob, PushWorld, SomCalibrateJob


def main(out: Path) -> None:
    world = PushWorld(image_width=320, image_height=240, vision_period_s=0.05)
    with Stack(out, "tcp/127.0.0.1:17937", workers=2, prefix="dexlab") as st, \
            Client(connect=st.endpoint, prefix=st.prefix, timeout=10) as dx:
        som = dx.submit(SomCalibrateJob(world=world, samples=600, batch=150, rows=14, cols=14,
                                        epochs=30, test_points=40)).wait(timeout=300)
        dmp = dx.submit(DmpDemonstrateJob(motion=OperatorMotion(
            translation_mm=(-5.0, 0.0, 0.0), move_s=0.5, duration_s=0.8),
            table="dmp")).wait(timeout=300)
        learned = dx.submit(EsTableJob(
            objects=[ObjectSpec(size_mm=(60, 40, 40), name="box-40")],
            goals=[EsGoal(pose=(20, 0, 0, 0, 0, 0), name="+x"),
                   EsGoal(pose=(-20, 0, 0, 0, 0, 0), name="-x")],
            optimizer=OptimizerSpec(max_generations=25, threshold=-60), table="v1",
            seed=4)).wait(timeout=300)
        (som_prim,) = dx.store.list(kind="som")
        table = dx.submit(EsTableJob(
            objects=[ObjectSpec(size_mm=(60, 40, 40), name="box-40"),
                     ObjectSpec(size_mm=(60, 50, 40), name="box-50")],
            goals=[EsGoal(pose=(20, 0, 0, 0, 0, 0), name="+x"),
                   EsGoal(pose=(0, 20, 0, 0, 0, 0), name="+y")],
            optimizer=OptimizerSpec(max_generations=400), table="v1-running", seed=5))
        novelty = dx.submit(NoveltyExploreJob(som_id=som_prim.id, world=world, max_trials=40,
                                              seed=3))
        while table.status().trials_done < 150 or novelty.status().trials_done < 4:
            time.sleep(0.5)
        st.kill("orchestrator", signal.SIGKILL)
        print(json.dumps({"som": som.state, "dmp": dmp.state, "learned": learned.state,
                          "table": table.id,
                          "novelty": novelty.id}))


if __name__ == "__main__":
    main(Path(sys.argv[1]))
    for name in ("orchestrator.sqlite", "primitives.sqlite"):  # one file per database
        with sqlite3.connect(Path(sys.argv[1]) / name) as c:
            c.execute("PRAGMA wal_checkpoint(TRUNCATE)")
        with sqlite3.connect(Path(sys.argv[1]) / name) as c:
            c.execute("VACUUM")
