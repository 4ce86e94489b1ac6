"""A deterministic fingertip (precision) grasp of the ES scene's object, cached by scene hash.

Recipe (FACTS.md, hand probes): place the object where the thumb and middle fingertips meet it,
close every finger with gravity off (servo targets ramped over 0.6 s from 0.3 rad short of
first contact to `squeeze_rad` past it, then held 0.4 s), switch gravity on and let the grasp
sag for 0.5 s. The joint angles at the end are the hand configuration j of section 2.2.
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict
from dataclasses import dataclass

import mujoco
import numpy as np

from schemas.es import EsScene
from workers.scenes.es_scene import EsModel, compile_scene
from workers.scenes.objects import object_half_width
from workers.scenes.utah_hand import FINGERS

DIP_PIP_RATIO = 0.5
"""Closing synergy: MCP = s, PIP = DIP = 0.5 s (the last two flexion joints stay equal)."""

OPEN_RAD = 0.3
RAMP_S, HOLD_S, SAG_S = 0.6, 0.4, 0.5
CACHE_SIZE = 32

STATE = mujoco.mjtState.mjSTATE_INTEGRATION
"""Everything mj_step reads, warm start included: a restored state replays bit-identically."""


@dataclass(frozen=True)
class Grasp:
    """A compiled scene and its post-grasp state, the start of every trial."""

    es: EsModel
    state: np.ndarray
    ctrl: np.ndarray
    """Servo targets at the end of the grasp (16, actuator order)."""
    hand_config: np.ndarray
    """Joint angles after the grasp (16, rad): the table's j."""
    object_pos: np.ndarray
    object_quat: np.ndarray
    forces: np.ndarray
    """Normal force at each fingertip after the grasp (N), FINGERS order."""
    steps: int


def scene_hash(scene: EsScene) -> str:
    """The cache key of a scene: sha256 of its canonical JSON."""
    return hashlib.sha256(scene.model_dump_json().encode()).hexdigest()


def tip_forces(es: EsModel, data: mujoco.MjData) -> np.ndarray:
    """Normal force each fingertip exerts on the object (N), summed over its contacts.

    With the elliptic cone the first row of a contact's constraint force is its normal force
    in the contact frame (what mj_contactForce returns), read here for all contacts at once.
    """
    out = np.zeros(len(es.tip_geoms))
    n = data.ncon
    if n == 0:
        return out
    geom = data.contact.geom[:n]
    adr = data.contact.efc_address[:n]
    other = np.where(geom[:, 0] == es.object_geom, geom[:, 1], geom[:, 0])
    hit = ((geom[:, 0] == es.object_geom) | (geom[:, 1] == es.object_geom)) & (adr >= 0)
    for k, g in enumerate(es.tip_geoms):
        sel = hit & (other == g)
        out[k] = data.efc_force[adr[sel]].sum()
    return out


def _set_fingers(es: EsModel, data: mujoco.MjData, s: np.ndarray) -> None:
    """Put each finger at closing-synergy value s (abduction 0)."""
    q = np.zeros((len(FINGERS), 4))
    q[:, 1] = s
    q[:, 2:] = DIP_PIP_RATIO * s[:, None]
    data.qpos[es.joint_qpos] = q.ravel()


def _first_root(f, lo: float, hi: float, iters: int = 40) -> float:
    """The first value where f turns negative on [lo, hi] (coarse scan, then bisection)."""
    grid = np.arange(lo, hi, 0.05)
    signs = [f(v) > 0 for v in grid]
    if not signs[0] or all(signs):
        raise ValueError("the fingers cannot reach this object (no contact in the joint range)")
    k = signs.index(False)
    lo, hi = grid[k - 1], grid[k]
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if f(mid) > 0 else (lo, mid)
    return 0.5 * (lo + hi)


def contact_synergy(es: EsModel, data: mujoco.MjData, half_width: float) -> np.ndarray:
    """Place the object between the tips and find each finger's synergy value at first touch."""
    m = es.model
    tip_r = m.geom_size[es.tip_geoms[0], 0]
    s = np.zeros(len(FINGERS))

    def reach(k: int, v: float) -> float:
        s[k] = v
        _set_fingers(es, data, s)
        mujoco.mj_kinematics(m, data)
        return abs(data.geom_xpos[es.tip_geoms[k], 1]) - (half_width + tip_r)

    depth = []
    for k in (0, 2):  # thumb and middle finger set the object's height
        s[k] = _first_root(lambda v, k=k: reach(k, v), -0.5, 1.6)
        reach(k, s[k])
        depth.append(data.geom_xpos[es.tip_geoms[k], 2])
    data.qpos[es.object_qpos:es.object_qpos + 7] = [0, 0, float(np.mean(depth)), 1, 0, 0, 0]

    def gap(k: int, v: float) -> float:
        s[k] = v
        _set_fingers(es, data, s)
        mujoco.mj_kinematics(m, data)
        return mujoco.mj_geomDistance(m, data, int(es.tip_geoms[k]), es.object_geom, 0.1, None)

    for k in range(len(FINGERS)):
        s[k] = _first_root(lambda v, k=k: gap(k, v), -0.5, 1.6)
    return s.copy()


def _grasp(scene: EsScene) -> Grasp:
    """Run the grasp procedure on a freshly compiled scene."""
    es = compile_scene(scene)
    m = es.model
    d = mujoco.MjData(m)
    s_touch = contact_synergy(es, d, object_half_width(scene.object))
    _set_fingers(es, d, s_touch - OPEN_RAD)
    start = d.qpos[es.joint_qpos].copy()
    _set_fingers(es, d, s_touch + scene.hand.squeeze_rad)
    target = d.qpos[es.joint_qpos].copy()
    d.qpos[es.joint_qpos] = start
    d.qvel[:] = 0
    d.ctrl[es.actuators] = start
    gravity = m.opt.gravity.copy()
    m.opt.gravity[:] = 0
    mujoco.mj_forward(m, d)
    dt = m.opt.timestep
    n_ramp, n_hold, n_sag = (round(t / dt) for t in (RAMP_S, HOLD_S, SAG_S))
    try:
        for i in range(1, n_ramp + 1):
            d.ctrl[es.actuators] = start + (i / n_ramp) * (target - start)
            mujoco.mj_step(m, d)
        mujoco.mj_step(m, d, n_hold)
    finally:
        m.opt.gravity[:] = gravity
    mujoco.mj_step(m, d, n_sag)
    if not np.isfinite(d.qpos).all():
        raise ValueError("the grasp went unstable (non-finite state)")
    state = np.empty(mujoco.mj_stateSize(m, STATE))
    mujoco.mj_getState(m, d, state, STATE)
    oq = es.object_qpos
    return Grasp(es=es, state=state, ctrl=d.ctrl[es.actuators].copy(),
                 hand_config=d.qpos[es.joint_qpos].copy(), object_pos=d.qpos[oq:oq + 3].copy(),
                 object_quat=d.qpos[oq + 3:oq + 7].copy(), forces=tip_forces(es, d),
                 steps=n_ramp + n_hold + n_sag)


_CACHE: OrderedDict[str, Grasp] = OrderedDict()


def grasp(scene: EsScene) -> Grasp:
    """The scene's grasp, compiled and run once per scene hash (least recently used evicted)."""
    key = scene_hash(scene)
    if key in _CACHE:
        _CACHE.move_to_end(key)
        return _CACHE[key]
    g = _grasp(scene)
    _CACHE[key] = g
    if len(_CACHE) > CACHE_SIZE:
        _CACHE.popitem(last=False)
    return g
