"""The camera part of a scene: a fixed named camera and the render settings its images need
(the offscreen buffer it renders into and the headlight that lights what it sees)."""

from __future__ import annotations

import math

import mujoco

LOOK_ALONG_Y: tuple[float, float, float, float] = (math.sqrt(0.5), math.sqrt(0.5), 0.0, 0.0)
"""A camera orientation that looks along +y with +z up (a MuJoCo camera looks along its -z)."""

MIN_OFFSCREEN_PX: tuple[int, int] = (640, 480)
"""MuJoCo's default offscreen buffer: a scene never makes it smaller."""


def add_camera(spec: mujoco.MjSpec, name: str, pos_m: list[float], fovy_deg: float,
               quat: tuple[float, float, float, float] = LOOK_ALONG_Y) -> mujoco.MjsCamera:
    """A camera fixed in the world at `pos_m` with vertical field of view `fovy_deg`."""
    return spec.worldbody.add_camera(name=name, pos=pos_m, quat=list(quat), fovy=fovy_deg)


def set_render(spec: mujoco.MjSpec, width: int, height: int,
               headlight: tuple[float, float, float]) -> None:
    """An offscreen buffer that holds a `width` x `height` image and a grey headlight of
    `headlight` = (ambient, diffuse, specular) intensity."""
    spec.visual.global_.offwidth = max(MIN_OFFSCREEN_PX[0], width)
    spec.visual.global_.offheight = max(MIN_OFFSCREEN_PX[1], height)
    ambient, diffuse, specular = headlight
    spec.visual.headlight.ambient = [ambient] * 3
    spec.visual.headlight.diffuse = [diffuse] * 3
    spec.visual.headlight.specular = [specular] * 3
