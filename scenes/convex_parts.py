"""A simple polygon split into convex parts, for MuJoCo, which collides (and renders a vertex-only
mesh) as its convex hull: a concave prism is one convex mesh geom per part.

Ear clipping triangulates the counter-clockwise polygon; Hertel-Mehlhorn then removes each
diagonal whose two sides merge into a convex polygon, until none can go. The parts tile the
polygon exactly (their areas sum to its area), use only its vertices, and number at most four
times the fewest possible; a convex polygon stays one part.
"""

from __future__ import annotations

from collections.abc import Sequence

from schemas.polygons import Point, orient


def _eps(points: Sequence[Point]) -> float:
    """The orientation tolerance for a polygon of this size (mm^2 for mm)."""
    xs, zs = [p[0] for p in points], [p[1] for p in points]
    size = max(max(xs) - min(xs), max(zs) - min(zs), 1e-12)
    return 1e-9 * size * size


def is_convex(points: Sequence[Point], eps: float = 0.0) -> bool:
    """Whether a counter-clockwise polygon turns left (or goes straight) at every vertex."""
    n = len(points)
    return all(orient(points[i - 1], points[i], points[(i + 1) % n]) >= -eps for i in range(n))


def _in_triangle(p: Point, a: Point, b: Point, c: Point, eps: float) -> bool:
    """Whether p lies inside or on the counter-clockwise triangle abc."""
    return orient(a, b, p) >= -eps and orient(b, c, p) >= -eps and orient(c, a, p) >= -eps


def triangulate(points: Sequence[Point]) -> list[tuple[int, int, int]]:
    """Ear clipping: counter-clockwise triangles (vertex indices) tiling a simple
    counter-clockwise polygon. An ear is a strictly convex vertex whose triangle with its
    neighbours holds no other remaining vertex; a simple polygon always has one (Meisters)."""
    eps = _eps(points)
    left = list(range(len(points)))
    out: list[tuple[int, int, int]] = []
    while len(left) > 3:
        m = len(left)
        for k in range(m):
            a, b, c = left[k - 1], left[k], left[(k + 1) % m]
            pa, pb, pc = points[a], points[b], points[c]
            if orient(pa, pb, pc) <= eps:
                continue
            if any(_in_triangle(points[v], pa, pb, pc, eps) for v in left if v not in (a, b, c)):
                continue
            out.append((a, b, c))
            del left[k]
            break
        else:
            raise ValueError("no ear found: the polygon is not simple and counter-clockwise")
    out.append((left[0], left[1], left[2]))
    return out


def _merged(p: list[int], q: list[int]) -> list[int] | None:
    """The union of two parts that share a side (a->b in p, b->a in q), or None if none."""
    for i in range(len(p)):
        a, b = p[i], p[(i + 1) % len(p)]
        for j in range(len(q)):
            if (q[j], q[(j + 1) % len(q)]) == (b, a):
                p_from_b = p[i + 1:] + p[:i + 1]  # b ... a
                q_from_a = q[j + 1:] + q[:j + 1]  # a ... b
                return p_from_b + q_from_a[1:-1]
    return None


def convex_parts(points: Sequence[Point]) -> list[list[int]]:
    """Convex counter-clockwise parts (vertex indices) tiling a simple counter-clockwise
    polygon: Hertel-Mehlhorn on the ear-clipping triangulation; a convex polygon is one part."""
    eps = _eps(points)
    if is_convex(points, eps):
        return [list(range(len(points)))]
    parts = [list(t) for t in triangulate(points)]
    merged = True
    while merged:
        merged = False
        for i in range(len(parts)):
            for j in range(i + 1, len(parts)):
                union = _merged(parts[i], parts[j])
                if union is not None and is_convex([points[v] for v in union], eps):
                    parts[i] = union
                    del parts[j]
                    merged = True
                    break
            if merged:
                break
    return parts
