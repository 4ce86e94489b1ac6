"""The per-sample Foxglove messages the recorder encodes straight from arrays, a batch of
trials at a time (`services.foxglove_wire`), decode with the channels' own schemas to the
messages foxglove.messages' classes build from the same recordings, sample for sample; a batch
shows what its trials show one at a time, a trial that cannot be shown among them too."""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import Any

import foxglove.messages as fm
import numpy as np
from mcap.records import Schema
from mcap_protobuf.decoder import DecoderFactory

from schemas.es import EsTrialResult
from schemas.novelty import NoveltyPushRequest, PushWorld
from schemas.recording import TrialRecording
from schemas.trials import TrialOutcome
from services import foxglove_wire as wire
from services.foxglove_channels import (
    FORCES,
    PERCEPTION,
    TIP_FORCES,
    TRANSFORMS,
    WORLD,
    Topic,
    pose_of,
)
from services.foxglove_frames import NEWTONS_PER_M, JobView, SceneLibrary, trials_messages
from workers.executors.novelty import NoveltyPushExecutor


def decoder(topic: Topic) -> Callable[[bytes], Any]:
    """The channel's messages decoded with its schema (as a reader of the file does)."""
    decode = DecoderFactory().decoder_for("protobuf", Schema(
        id=1, name=topic.schema_name, encoding=topic.schema_encoding, data=topic.schema))
    assert decode is not None
    return decode


def recording(seed: int, samples: int) -> TrialRecording:
    """A recording of random poses and contacts, some tips touching nothing at some samples,
    its times from 0 (a timestamp of 0 s 0 ns) across several seconds."""
    rng = np.random.default_rng(seed)
    bodies = ["palm", "object", "thumb_distal", "a_body_with_a_rather_long_name_" * 3]
    tips = ["thumb", "index", "middle", "ring"]
    poses = rng.normal(size=(samples, len(bodies), 7))
    poses[0, 0] = 0.0  # a zero pose: every double is written all the same
    contacts = rng.normal(size=(samples, len(tips), 6))
    contacts[::2, 1] = 0.0  # touching nothing
    contacts[1::3, 2, 3:] = [-1.0, 0.0, 0.0]  # a force along -x: half a turn
    t = sorted(rng.uniform(0, 4, size=samples).tolist())
    t[0] = 0.0
    return TrialRecording(bodies=bodies, tips=tips, t=t, poses=TrialRecording.pack(poses),
                          contacts=TrialRecording.pack(contacts))


def reference_transforms(rec: TrialRecording, start_ns: int) -> list[bytes]:
    """FrameTransforms of every sample, built with foxglove.messages' classes."""
    out = []
    for t, poses in zip(rec.t, rec.pose_array().tolist(), strict=True):
        t_ns = start_ns + round(t * 1e9)
        ts = fm.Timestamp(sec=t_ns // 1_000_000_000, nsec=t_ns % 1_000_000_000)
        out.append(fm.FrameTransforms(transforms=[fm.FrameTransform(
            timestamp=ts, parent_frame_id=WORLD, child_frame_id=name,
            translation=fm.Vector3(x=x, y=y, z=z), rotation=fm.Quaternion(w=w, x=qx, y=qy, z=qz))
            for name, (x, y, z, w, qx, qy, qz) in zip(rec.bodies, poses, strict=True)]).encode())
    return out


def x_to(d: np.ndarray) -> np.ndarray:
    """The shortest rotations (quaternions w x y z, one per row) taking the x axis to the unit
    vectors `d` (one per row)."""
    q = np.column_stack([1.0 + d[:, 0], np.zeros(len(d)), -d[:, 2], d[:, 1]])
    q[q[:, 0] < 1e-9] = [0.0, 0.0, 0.0, 1.0]  # d = -x: half a turn about z
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def reference_forces(rec: TrialRecording, start_ns: int) -> list[tuple[bytes, bytes]]:
    """(SceneUpdate, plot JSON) of every sample, built with foxglove.messages' classes."""
    color = fm.Color(r=1.0, g=0.3, b=0.1, a=1.0)
    contacts = rec.contact_array()
    n_samples, n_tips = contacts.shape[:2]
    flat = contacts.reshape(-1, 6)
    size = np.linalg.norm(flat[:, 3:], axis=1)
    quats = x_to(flat[:, 3:] / np.maximum(size, 1e-12)[:, None]).reshape(n_samples, n_tips, 4)
    lengths = (size / NEWTONS_PER_M).reshape(n_samples, n_tips)
    out = []
    for t, point, quat, length, forces in zip(
            rec.t, contacts[:, :, :3].tolist(), quats.tolist(), lengths.tolist(),
            size.round(5).reshape(n_samples, n_tips).tolist(), strict=True):
        t_ns = start_ns + round(t * 1e9)
        ts = fm.Timestamp(sec=t_ns // 1_000_000_000, nsec=t_ns % 1_000_000_000)
        entities = [fm.SceneEntity(timestamp=ts, frame_id=WORLD, id=f"force/{name}", arrows=[
            fm.ArrowPrimitive(pose=pose_of(c, q), shaft_length=0.75 * n, shaft_diameter=0.002,
                              head_length=0.25 * n, head_diameter=0.005, color=color)]
            if n > 1e-7 else [])
            for name, c, q, n in zip(rec.tips, point, quat, length, strict=True)]
        out.append((fm.SceneUpdate(entities=entities).encode(),
                    json.dumps({"tips": rec.tips, "forces_n": forces}).encode()))
    return out


def trial(seed: int, samples: int, tips: bool = True) -> TrialOutcome:
    """An ES trial's outcome with a random recording."""
    rec = recording(seed, samples)
    if not tips:
        rec = TrialRecording(bodies=rec.bodies, t=rec.t, poses=rec.poses)
    return TrialOutcome(job_id="j-wire", trial_id=f"t{seed}", worker_id="w", result=EsTrialResult(
        perception=[float(seed)], true_perception=[0.5], hand_config=[], grasp_forces=[],
        sim_steps=samples, recording=rec))


BATCH = [(0, 1, True), (1, 2, True), (2, 40, False), (3, 101, True), (4, 2, True)]
"""(seed, samples, tips) of the trials of one batch."""
STARTS = [0, 1_000_000, 7_999_999_999, 123_456_789_012_345, 2**40]


def test_a_batch_of_trials_decodes_to_what_foxglove_messages_build_for_each():
    trials = [trial(*t) for t in BATCH]
    shown = trials_messages([(o, o.result.recording, start)
                             for o, start in zip(trials, STARTS, strict=True)])
    transforms, forces = decoder(TRANSFORMS), decoder(FORCES)
    arrows = 0
    for outcome, start, messages in zip(trials, STARTS, shown, strict=True):
        rec = outcome.result.recording
        times = [start + round(t * 1e9) for t in rec.t]
        by_topic: dict[str, list] = {}
        for m in messages:
            by_topic.setdefault(m.topic, []).append(m)
        got = by_topic.pop(TRANSFORMS.topic)
        assert [m.log_time for m in got] == times
        for mine, theirs in zip(got, reference_transforms(rec, start), strict=True):
            assert transforms(mine.data) == transforms(theirs)
        assert len(transforms(got[-1].data).transforms) == len(rec.bodies)
        if rec.tips:
            updates, plots = by_topic.pop(FORCES.topic), by_topic.pop(TIP_FORCES.topic)
            assert [m.log_time for m in updates] == [m.log_time for m in plots] == times
            for update, plot, (their_update, their_plot) in zip(
                    updates, plots, reference_forces(rec, start), strict=True):
                assert forces(update.data) == forces(their_update)
                assert plot.data == their_plot
                arrows += sum(len(e.arrows) for e in forces(update.data).entities)
        (perception,) = by_topic.pop(PERCEPTION.topic)
        assert json.loads(perception.data)["perception"] == outcome.result.perception
        assert not by_topic
    assert 0 < arrows < sum(s * 4 for _, s, tips in BATCH if tips)  # some touched nothing


def test_a_batch_shows_what_its_trials_show_one_at_a_time_and_one_that_cannot_be_shown_too():
    request = NoveltyPushRequest(world=PushWorld(image_width=160, image_height=120))
    result = NoveltyPushExecutor().run(request)
    broken = result.recording.model_copy(update={"images": [
        result.recording.images[0].model_copy(update={"jpeg_b64": "not base64!"})]})
    bad = TrialOutcome(job_id="j-wire", trial_id="bad", worker_id="w",
                       result=result.model_copy(update={"recording": broken}))
    trials = [trial(*t) for t in BATCH[:2]] + [bad] + [trial(*t) for t in BATCH[2:]]
    together, alone = JobView("j-wire", SceneLibrary()), JobView("j-wire", SceneLibrary())
    batched = together.outcomes(trials)
    assert batched == [alone.outcome(o) for o in trials]
    assert together.clock_ns == alone.clock_ns and together.failures == alone.failures == 1
    assert batched[2][1] == [] and all(shown for _, shown in batched[:2] + batched[3:])
    assert [t for t, _ in batched] == sorted({t for t, _ in batched})  # end to end


def test_a_varint_and_a_timestamp_are_protobufs():
    for t_ns in (0, 7, 5_000_000_000, 5_000_000_007, 2**40):
        message = wire.field(1, wire.stamp(t_ns))  # one transform: its timestamp
        stamp = decoder(TRANSFORMS)(message).transforms[0].timestamp
        assert stamp.seconds * 1_000_000_000 + stamp.nanos == t_ns
    assert [wire.varint(n) for n in (0, 127, 128, 300)] == [
        b"\x00", b"\x7f", b"\x80\x01", b"\xac\x02"]
