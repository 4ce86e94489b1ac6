"""The second and third methods' jobs through the real bus (the first's are in test_jobs_bus)."""

from __future__ import annotations

import pytest

from client import Client, DexlabError
from schemas.dmp import DmpDemonstrateJob, DmpReproduceJob, DmpRolloutQuery, OperatorMotion
from schemas.errors import ErrorCode
from schemas.jobs import JobState
from schemas.novelty import (
    NoveltyExploreJob,
    PushPrimitivesQuery,
    PushWorld,
    ShapeMatchQuery,
    SomCalibrateJob,
)

SHORT = OperatorMotion(translation_mm=(-5.0, 0.0, 0.0), move_s=0.5, duration_s=0.8)


def test_dmp_demonstrate_then_reproduce_through_the_bus(stack_factory):
    st = stack_factory(workers=2)
    with Client(connect=st.endpoint, prefix=st.prefix, timeout=10) as dx:
        demo = dx.submit(DmpDemonstrateJob(motion=SHORT, table="dmp")).wait(timeout=120)
        assert demo.state == JobState.DONE, demo.error
        (dmp,) = dx.store.list(kind="dmp")
        rollout = dx.store.lookup(DmpRolloutQuery(primitive_id=dmp.id, duration_s=1.2,
                                                  n_samples=50))
        assert len(rollout.frames) == 50 and rollout.times_s[-1] == pytest.approx(1.2)
        with pytest.raises(DexlabError) as err:
            dx.store.lookup(DmpRolloutQuery(primitive_id="no-such-dmp"))
        assert err.value.code == ErrorCode.NOT_FOUND

        job = dx.submit(DmpReproduceJob(dmp_id=dmp.id, repetitions=2, goal_offset_mm=(-3, 0, 0)))
        status = job.wait(timeout=120)
        assert status.state == JobState.DONE, status.error
        assert status.trials_done == 2
        result = status.result
        assert result["stable"] == result["intact"] == 2 and len(result["trials"]) == 2
        assert 0 <= result["e_p_cm"] < 1.0  # a 3 mm move lands within a centimetre
        with pytest.raises(DexlabError) as err:
            dx.submit(DmpReproduceJob(dmp_id="missing"))
        assert err.value.code == ErrorCode.NOT_FOUND and "missing" in str(err.value)


@pytest.mark.slow(10)
def test_som_calibrate_then_novelty_explore_through_the_bus(stack_factory):
    world = PushWorld(image_width=320, image_height=240, vision_period_s=0.05)
    st = stack_factory(workers=2)
    with Client(connect=st.endpoint, prefix=st.prefix, timeout=10) as dx:
        som = dx.submit(SomCalibrateJob(world=world, samples=600, batch=150, rows=14, cols=14,
                                        epochs=30, test_points=40)).wait(timeout=180)
        assert som.state == JobState.DONE, som.error
        (som_prim,) = dx.store.list(kind="som")
        job = dx.submit(NoveltyExploreJob(som_id=som_prim.id, world=world, max_trials=40,
                                          seed=3))
        status = job.wait(timeout=240)
        assert status.state == JobState.DONE, status.error
        (shape,) = dx.store.list(kind="shape", job_id=job.id)
        pushes = dx.store.lookup(PushPrimitivesQuery(shape_id=shape.id))
        assert pushes.primitives and all(p.face is not None for p in pushes.primitives)
        match = dx.store.lookup(ShapeMatchQuery(vertices_px=shape.data.vertices_px))
        assert match.shape_id == shape.id and match.distance < 0.01
        triangle = dx.store.lookup(ShapeMatchQuery(vertices_px=[(0, 0), (40, 0), (20, 30)]))
        assert triangle.shape_id is None  # a triangle is not the block
