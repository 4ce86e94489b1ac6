"""Which faces of an observed shape the finger reaches through its SOM, and how it curls."""

from __future__ import annotations

import numpy as np

from methods.novelty.faces import approach_clear
from methods.novelty.rules import looks_down, outward_normals
from methods.novelty.som import nearest_px
from schemas.novelty import Observation, PushWorld, SomData


def approach_reachable(obs: Observation, som: SomData, world: PushWorld, face: int,
                       ratios: np.ndarray) -> np.ndarray:
    """Whether the map reaches the approach point off face `face` at each ratio and the tip's
    way in from there clears the rest of the outline (methods/novelty/faces.py: inside
    a concave outline's notch). Faces that look down (lying on the mat) are never reachable.
    """
    px = np.asarray(obs.vertices_px)
    mm = np.asarray(obs.vertices_mm)
    n = outward_normals(mm)[face]
    if looks_down(n):
        return np.zeros(len(ratios), dtype=bool)
    scale = float(np.mean(np.hypot(*(np.roll(px, -1, 0) - px).T)) /
                  max(np.mean(np.hypot(*(np.roll(mm, -1, 0) - mm).T)), 1e-9))
    a, b = px[face], px[(face + 1) % len(px)]
    points = a + np.outer(ratios, b - a) + np.array([n[0], -n[1]]) * world.approach_mm * scale
    m = som.map_for(curl_for(n))
    return (nearest_px(m, points) <= m.reach_px) & approach_clear(
        mm, face, ratios, world.approach_mm, world.tip_radius_mm)


def face_reachability(obs: Observation, som: SomData, world: PushWorld) -> list[bool]:
    """Which faces the finger can start a push on (section 4: others are ignored for now):
    those with the approach point off their middle within the map's reach."""
    return [bool(approach_reachable(obs, som, world, j, np.array([0.5]))[0])
            for j in range(len(obs.vertices_px))]


def curl_for(normal: np.ndarray) -> int:
    """The flexion sign for pushing a face with this outward normal: toward +x curls +1."""
    return 1 if normal[0] <= 1e-9 else -1
