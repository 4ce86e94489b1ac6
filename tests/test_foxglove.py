"""Foxglove-native recordings and the live view on a real stack: an ES job's and a novelty job's
MCAP files hold Foxglove's well-known schemas whose messages decode to what the simulation did,
the job's spec and outcome as metadata and the scene's MJCF as an attachment; `dexlab watch`
streams a running job over Foxglove's WebSocket protocol."""

from __future__ import annotations

import asyncio
import json
import os
import struct
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import cv2
import mujoco
import numpy as np
import pytest
import websockets
from mcap.decoder import DecoderFactory as McapDecoderFactory
from mcap.reader import make_reader
from mcap.records import Schema
from mcap_protobuf.decoder import DecoderFactory

from client import Client
from dexlab.stack import Stack
from schemas.codec import decode
from schemas.es import EsPrimitiveJob, EsTrialRequest, OptimizerSpec
from schemas.jobs import JobState
from schemas.novelty import NoveltyExploreJob, NoveltyPushRequest, PushWorld, SomCalibrateJob
from schemas.recording import RecordRequest
from schemas.trials import IssuedTrial, TrialOutcome, TrialOutcomes
from services.foxglove_channels import TOPICS
from services.foxglove_frames import JobView, SceneLibrary
from services.recorder_files import summarize_job
from services.segments import segments
from tests.conftest import free_port
from workers.executors.dmp import DmpDemoExecutor
from workers.executors.es import EsTrialExecutor
from workers.executors.novelty import NoveltyPushExecutor
from workers.runtime import without_recording

FOXGLOVE_SCHEMAS = {"foxglove.FrameTransforms", "foxglove.SceneUpdate",
                    "foxglove.CompressedImage", "foxglove.ImageAnnotations"}
WORLD = PushWorld(image_width=320, image_height=240, vision_period_s=0.05)


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    st = Stack(services_in_process=True, data_dir=tmp_path_factory.mktemp("foxglove") / "data",
               endpoint=f"tcp/127.0.0.1:{free_port()}", workers=2, prefix="dexlab/fox")
    yield st.start()
    st.stop()


@pytest.fixture(scope="module")
def dx(stack: Stack) -> Iterator[Client]:
    with Client(connect=stack.endpoint, prefix=stack.prefix, timeout=20) as client:
        yield client


def wait_until(condition: Callable[[], bool], what: str, timeout: float = 30.0) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"never happened: {what}")
        time.sleep(0.05)


def recording(stack: Stack, job_id: str) -> Path:
    """The job's one finished MCAP file."""
    records = stack.data_dir / "records"
    wait_until(lambda: (s := segments(job_id, records)) and summarize_job(s)["finished"]
               and summarize_job(s)["final_state"], "the job's recording was finished")
    (path,) = segments(job_id, records)
    return path


class JsonDecoder(McapDecoderFactory):
    """Decodes our JSON channels."""

    def decoder_for(self, message_encoding: str, schema: Any) -> Callable[[bytes], Any] | None:
        return json.loads if message_encoding == "json" else None


def read(path: Path) -> tuple[dict[str, list], dict[str, str], dict, list]:
    """(decoded messages by topic as (log_time, message), channel schema names by topic,
    metadata by name, attachments) of one MCAP file."""
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory(), JsonDecoder()])
        summary = reader.get_summary()
        assert summary is not None and summary.chunk_indexes  # indexed chunks
        assert {c.compression for c in summary.chunk_indexes} == {"zstd"}
        schemas = {c.topic: summary.schemas[c.schema_id].name
                   for c in summary.channels.values()}
        by_topic: dict[str, list] = {}
        for _schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=True):
            by_topic.setdefault(channel.topic, []).append((message.log_time, decoded))
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        attachments = list(reader.iter_attachments())
    return by_topic, schemas, metadata, attachments


def check_channels(schemas: dict[str, str]) -> None:
    """Our JSON channels stay; every other channel is Foxglove's, with its schema name."""
    for topic, name in schemas.items():
        if topic.startswith(("/trials/", "/job/", "/plot/")):
            assert not name.startswith("foxglove."), topic
        else:
            assert name in FOXGLOVE_SCHEMAS and TOPICS[topic].schema_name == name, topic


def object_position(transforms: Iterator, at: int | None = None) -> np.ndarray:
    """The object frame's position in the transforms message at log time `at` (first: None)."""
    for t, msg in transforms:
        if at is None or t == at:
            (tf,) = [x for x in msg.transforms if x.child_frame_id == "object"]
            return np.array([tf.translation.x, tf.translation.y, tf.translation.z])
    raise AssertionError(f"no transforms at {at}")


def test_an_es_job_records_the_hand_and_object_moving_in_foxglove_schemas(stack, dx):
    spec = EsPrimitiveJob(optimizer=OptimizerSpec(max_generations=3, threshold=0.0), seed=5)
    status = dx.submit(spec).wait(timeout=60)
    assert status.state == JobState.DONE, status.error
    msgs, schemas, metadata, attachments = read(recording(stack, status.job_id))
    check_channels(schemas)
    assert {"/world/transforms", "/world/scene", "/world/goal", "/world/tip_forces",
            "/plot/perception", "/plot/tip_forces", "/plot/progress"} <= set(schemas)

    # one time base: 3 generations of 3 trials and the final measurement, laid end to end
    results = msgs["/trials/result"]
    assert len(results) == 10
    ends = [t for t, _ in results]
    assert ends == sorted(ends) and len(set(ends)) == 10 and 1e9 < ends[-1] < 20e9
    assert all("recording" not in r["result"] for _, r in results)  # in the Foxglove channels

    # the frames are the simulation's: each trial's end pose of the object, from the grasp
    # pose (the first sample), is the displacement its result measured without noise
    transforms = msgs["/world/transforms"]
    grasp = object_position(iter(transforms))
    moved = 0.0
    for t, result in results:
        end = object_position(iter(transforms), at=t)
        shift_mm = (end - grasp) * 1000.0
        assert np.allclose(shift_mm, result["result"]["true_perception"][:3], atol=0.01)
        moved = max(moved, float(np.linalg.norm(shift_mm)))
    assert moved > 0.5  # the object frame moves during the trials
    samples = [sum(a < t <= b for t, _ in transforms) for a, b in zip([0, *ends[:-1]], ends,
                                                                      strict=True)]
    assert sorted(samples)[:6] == [2] * 6  # start and end of the other trials
    assert min(sorted(samples)[6:]) >= 6  # the parents and the final one: 25 Hz streams

    (scene,) = [m for _, m in msgs["/world/scene"]]
    entities = {e.id: e for e in scene.entities}
    assert {"palm", "object", "thumb_distal", "ring_distal"} <= set(entities)
    (box,) = entities["object"].cubes
    assert entities["object"].frame_locked and entities["object"].frame_id == "object"
    assert np.allclose([box.size.x, box.size.y, box.size.z], [0.06, 0.04, 0.04])
    assert len(entities["thumb_middle"].cylinders) == 1  # a capsule link
    (goal,) = msgs["/world/goal"][0][1].entities
    (ghost,) = goal.cubes
    assert ghost.color.a < 1  # translucent, 25 mm along x from the grasp pose
    assert ghost.pose.position.x == pytest.approx(grasp[0] + 0.025, abs=1e-6)

    arrows = [a for _, m in msgs["/world/tip_forces"] for e in m.entities for a in e.arrows]
    assert arrows and all(0 < a.shaft_length < 0.5 for a in arrows)
    forces = [m["forces_n"] for _, m in msgs["/plot/tip_forces"]]
    assert len(forces[0]) == 4 and min(forces[0]) > 0.1  # every tip presses on the grasp
    progress = [m for _, m in msgs["/plot/progress"]]
    assert [p["done"] for p in progress][-1] == 3 and all("best" in p for p in progress)

    job = metadata["dexlab.job"]
    assert job["job_id"] == status.job_id and job["kind"] == "es_primitive"
    assert job["seed"] == "5" and json.loads(job["spec"])["optimizer"]["max_generations"] == 3
    assert metadata["dexlab.outcome"]["state"] == "done"
    (mjcf,) = attachments
    assert mjcf.media_type == "application/xml"
    model = mujoco.MjModel.from_xml_string(mjcf.data.decode())
    assert model.nbody == 15 and model.body("object").id > 0


def test_results_reach_the_orchestrator_without_recordings_and_the_recorder_whole(stack, dx):
    """The batch the orchestrator decodes leaves the recordings out; the same outcomes,
    recordings included, come on the recordings key; an outcome that recorded nothing is put
    as it is."""
    batches: dict[str, list[TrialOutcomes]] = {"results": [], "recordings": []}

    def keep(name: str) -> Callable[[Any], None]:
        return lambda s: batches[name].append(decode(TrialOutcomes, s.payload.to_bytes()))

    subs = [dx.session.declare_subscriber(dx.keys.all_trial_results, keep("results")),
            dx.session.declare_subscriber(dx.keys.all_trial_recordings, keep("recordings"))]
    try:
        job = dx.submit(EsPrimitiveJob(optimizer=OptimizerSpec(max_generations=2, threshold=0.0),
                                       seed=6))
        assert job.wait(timeout=60).state == JobState.DONE
        time.sleep(0.3)
    finally:
        for sub in subs:
            sub.undeclare()
    counted = [o for b in batches["results"] if b.job_id == job.id for o in b.outcomes]
    whole = [o for b in batches["recordings"] if b.job_id == job.id for o in b.outcomes]
    assert len(counted) == job.status().trials_done == 7
    assert all(o.result.recording is None for o in counted)
    # two workers: batches of one generation may come in either order on the two keys
    by_trial = {(o.trial_id, o.attempt): o for o in counted}
    assert sorted(by_trial) == sorted((o.trial_id, o.attempt) for o in whole)
    assert all(len(o.result.recording.t) >= 2 for o in whole)
    assert all(o.result.model_copy(update={"recording": None})
               == by_trial[o.trial_id, o.attempt].result for o in whole)
    assert all(without_recording(o) is o for o in counted)


def test_a_novelty_push_records_camera_frames_with_vision_annotations(stack, dx):
    som = dx.submit(SomCalibrateJob(world=WORLD, samples=200, batch=100, rows=8, cols=8,
                                    epochs=10, test_points=20)).wait(timeout=60)
    assert som.state == JobState.DONE, som.error
    (som_prim,) = dx.store.list(kind="som")
    status = dx.submit(NoveltyExploreJob(som_id=som_prim.id, world=WORLD, max_trials=2,
                                         seed=3)).wait(timeout=60)
    assert status.state == JobState.DONE, status.error
    msgs, schemas, metadata, attachments = read(recording(stack, status.job_id))
    check_channels(schemas)
    pushes = [r["result"] for _, r in msgs["/trials/result"]]
    images = msgs["/camera/image"]
    assert len(images) == 2 * len(pushes)  # before and after each push
    for _, image in images:
        assert image.format == "jpeg" and image.frame_id == "camera"
        pixels = cv2.imdecode(np.frombuffer(image.data, np.uint8), cv2.IMREAD_COLOR)
        assert pixels.shape == (240, 320, 3)
    notes = msgs["/camera/annotations"]
    assert [t for t, _ in notes] == [t for t, _ in images]
    before = notes[0][1]
    (outline,) = [p for p in before.points if len(p.points) > 2]
    assert len(outline.points) == len(pushes[0]["before"]["vertices_px"]) == 4  # the block
    assert outline.points[0].x == pytest.approx(pushes[0]["before"]["vertices_px"][0][0])
    transforms = [m for _, m in msgs["/world/transforms"]]
    assert {"object", "link_distal"} <= {tf.child_frame_id for tf in transforms[0].transforms}
    entities = {e.id for _, m in msgs["/world/scene"] for e in m.entities}
    assert {"world", "object", "link_knuckle"} <= entities  # the mat, the prism, the finger
    assert metadata["dexlab.job"]["kind"] == "novelty_explore"
    assert {a.name for a in attachments} == {"push_world-block-1.xml"}


async def first_message(port: int, topic: str, timeout: float) -> tuple[int, bytes]:
    """Subscribe to `topic` over Foxglove's WebSocket protocol; its first message's
    (log time, payload)."""
    async with websockets.connect(f"ws://127.0.0.1:{port}",
                                  subprotocols=["foxglove.sdk.v1"]) as ws:
        async with asyncio.timeout(timeout):
            while True:
                frame = await ws.recv()
                if isinstance(frame, str):
                    doc = json.loads(frame)
                    for ch in doc.get("channels", []) if doc["op"] == "advertise" else []:
                        if ch["topic"] == topic:
                            assert ch["schemaName"] == "foxglove.FrameTransforms"
                            await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                                {"id": 1, "channelId": ch["id"]}]}))
                elif frame[0] == 1:  # message data: opcode, subscription, log time, payload
                    sub, log_time = struct.unpack_from("<IQ", frame, 1)
                    assert sub == 1
                    return log_time, frame[13:]


def test_dexlab_watch_streams_a_running_job_to_a_foxglove_client(stack, dx):
    job = dx.submit(EsPrimitiveJob(optimizer=OptimizerSpec(max_generations=400, threshold=0.0)))
    port = free_port()
    watch = subprocess.Popen(
        [sys.executable, "-m", "dexlab", "watch", job.id, "--connect", stack.endpoint,
         "--prefix", stack.prefix, "--port", str(port)], stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, env={**os.environ, "MUJOCO_GL": "egl"})
    try:
        line = watch.stdout.readline().decode()
        assert f"ws://127.0.0.1:{port}" in line, watch.stderr.read().decode()
        # a bound on a hang, not a timing: the first recorded trial comes after the watch
        # process, the worker's first scene and a grasp, 13-15 s on a busy 2-core machine
        try:
            log_time, payload = asyncio.run(first_message(port, "/world/transforms", 120))
        except TimeoutError:  # say what the watch and the job did meanwhile
            watch.terminate()
            _out, err = watch.communicate(timeout=10)
            raise AssertionError(f"no transforms in 120 s; job {job.status()}; the watch's "
                                 f"stderr: {err.decode()[-3000:]}") from None
        assert log_time > 0 and b"object" in payload  # a frame of the hand's trial
    finally:
        job.cancel()
        watch.terminate()
        watch.wait(timeout=10)
    assert watch.returncode == 0


def test_the_shipped_layout_shows_the_channels_recordings_hold():
    layout = json.loads((Path(__file__).parents[1] / "foxglove/dexlab-layout.json").read_text())
    panels = layout["configById"]

    def leaves(node: Any) -> list[str]:
        return [node] if isinstance(node, str) else leaves(node["first"]) + leaves(
            node["second"])

    assert sorted(leaves(layout["layout"])) == sorted(panels)  # every panel placed, once
    kinds = {name.split("!")[0]: cfg for name, cfg in panels.items()}
    assert {"3D", "Image", "Plot"} <= set(kinds)
    for topic in kinds["3D"]["topics"]:
        assert TOPICS[topic].schema_name == "foxglove.SceneUpdate"
    image = kinds["Image"]["imageMode"]
    assert TOPICS[image["imageTopic"]].schema_name == "foxglove.CompressedImage"
    for topic in image["annotations"]:
        assert TOPICS[topic].schema_name == "foxglove.ImageAnnotations"
    plots = [cfg for name, cfg in panels.items() if name.startswith("Plot!")]
    paths = [p["value"] for cfg in plots for p in cfg["paths"]]
    paths += [cfg["xAxisPath"]["value"] for cfg in plots if "xAxisPath" in cfg]
    assert "/plot/progress.best" in paths and "/plot/tip_forces.forces_n[0]" in paths
    for path in paths:  # a JSON channel and one of its schema's fields
        topic, field = path.split(".", 1)
        schema = json.loads(TOPICS[topic].schema)
        assert field.split("[")[0] in schema["properties"], path


def decoder(topic: str) -> Callable[[bytes], Any]:
    """The protobuf decoder of one of our Foxglove channels."""
    t = TOPICS[topic]
    schema = Schema(id=1, name=t.schema_name, encoding=t.schema_encoding, data=t.schema)
    return DecoderFactory().decoder_for(t.encoding, schema)


def test_recording_a_trial_changes_nothing_it_does_and_dmp_trials_show_the_virtual_frame():
    ex = EsTrialExecutor()
    plain = EsTrialRequest(command=[0.0, 0.05, 0.02, 0.0, 0.03, 0.0], seed=3)
    off = ex.run(plain)
    on = ex.run(plain.model_copy(update={"record": RecordRequest(hz=50)}))
    assert off.recording is None and on.recording is not None
    assert on.perception == off.perception and on.sim_steps == off.sim_steps
    assert len(on.recording.t) > 10 and on.recording.t[-1] == pytest.approx(on.sim_steps * 0.002)

    demo = DmpDemoExecutor()
    result = demo.run(demo.example_request())
    view = JobView("j-dmp", SceneLibrary())
    end, shown = view.outcome(TrialOutcome(job_id="j-dmp", trial_id="t", worker_id="w",
                                           result=result))
    assert end == round(result.sim_steps * 0.002 * 1e9) + 1_000_000  # after a 1 ms gap
    decode = decoder("/world/transforms")
    frames = [decode(m.data).transforms[0] for m in shown if m.topic == "/world/transforms"]
    assert len(frames) == len(result.frames)
    for tf, frame in zip(frames, result.frames, strict=True):
        assert tf.child_frame_id == "virtual_frame"
        assert [tf.translation.x, tf.translation.y, tf.translation.z] == pytest.approx(frame[:3])
    forces = [json.loads(m.data) for m in shown if m.topic == "/plot/tip_forces"]
    assert [f["forces_n"] for f in forces] == result.trace.forces_n


def test_a_trial_that_cannot_be_shown_keeps_its_place_on_the_time_base():
    view = JobView("j-bad", SceneLibrary())
    request = NoveltyPushRequest(world=PushWorld(image_width=160, image_height=120))
    view.requests([IssuedTrial(trial_id="t", seq=0, request=request)])
    result = NoveltyPushExecutor().run(request)
    broken = result.recording.model_copy(update={"images": [
        result.recording.images[0].model_copy(update={"jpeg_b64": "not base64!"})]})
    end, shown = view.outcome(TrialOutcome(
        job_id="j-bad", trial_id="t", worker_id="w",
        result=result.model_copy(update={"recording": broken})))
    assert shown == [] and view.failures == 1 and "'t'" in view.last_failure
    assert end == view.clock_ns == round(result.recording.duration_s * 1e9) + 1_000_000
