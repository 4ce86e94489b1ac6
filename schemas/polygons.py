"""Plane polygon checks for the wire contract, in plain Python: the signed area and the first
problem that keeps a vertex list from being a simple counter-clockwise polygon, the outline a
`ShapeSpec` accepts (convex or not: an L, a U, a comb)."""

from __future__ import annotations

from collections.abc import Sequence

Point = tuple[float, float]


def signed_area(points: Sequence[Point]) -> float:
    """The shoelace area: positive for a counter-clockwise polygon (x right, z up)."""
    n = len(points)
    return sum(points[i][0] * points[(i + 1) % n][1] - points[(i + 1) % n][0] * points[i][1]
               for i in range(n)) / 2.0


def orient(a: Point, b: Point, c: Point) -> float:
    """Twice the signed area of triangle abc: > 0 when c lies left of a->b."""
    return (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])


def _on_segment(p: Point, a: Point, b: Point) -> bool:
    """Whether p, known collinear with a and b, lies within their bounding box."""
    return (min(a[0], b[0]) <= p[0] <= max(a[0], b[0])
            and min(a[1], b[1]) <= p[1] <= max(a[1], b[1]))


def segments_meet(a: Point, b: Point, c: Point, d: Point, eps: float) -> bool:
    """Whether segments ab and cd share any point (crossing, touching or overlapping)."""
    d1, d2 = orient(c, d, a), orient(c, d, b)
    d3, d4 = orient(a, b, c), orient(a, b, d)
    if ((d1 > eps and d2 < -eps) or (d1 < -eps and d2 > eps)) and (
            (d3 > eps and d4 < -eps) or (d3 < -eps and d4 > eps)):
        return True
    return any(abs(o) <= eps and _on_segment(p, s, t) for o, p, s, t in
               ((d1, a, c, d), (d2, b, c, d), (d3, c, a, b), (d4, d, a, b)))


def polygon_problem(points: Sequence[Point]) -> str | None:
    """What keeps `points` from being a simple counter-clockwise polygon, as a sentence, or None.

    In order: a repeated point, a vertex on the straight line through its neighbours (the
    camera would see one side there, so the faces would not be the ones given), two sides that
    cross or touch, and a clockwise order. Tolerances scale with the polygon's size.
    """
    n = len(points)
    size = max(max(p[0] for p in points) - min(p[0] for p in points),
               max(p[1] for p in points) - min(p[1] for p in points), 1e-12)
    eps = 1e-9 * size * size
    for i in range(n):
        for j in range(i + 1, n):
            if abs(points[i][0] - points[j][0]) + abs(points[i][1] - points[j][1]) <= 1e-9 * size:
                return f"vertices {i} and {j} are the same point; give each corner once"
    for i in range(n):
        prev, here, nxt = points[i - 1], points[i], points[(i + 1) % n]
        if abs(orient(prev, here, nxt)) <= eps:
            return (f"vertex {i} lies on the straight line through its neighbours; drop it "
                    "(a side is one face)")
    for i in range(n):
        for j in range(i + 2, n):
            if i == 0 and j == n - 1:
                continue  # neighbours: they share vertex 0
            if segments_meet(points[i], points[(i + 1) % n], points[j], points[(j + 1) % n], eps):
                return (f"sides {i} and {j} cross or touch; give a simple polygon (no "
                        "self-intersections)")
    if signed_area(points) < 0:
        return "the vertices run clockwise; list them counter-clockwise (x right, z up)"
    return None
