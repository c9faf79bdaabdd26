"""Shapes: the domain (a 1D interval or a 2D polygon of straight edges) and polygon arithmetic.

A 1D domain is an interval [a, b] with a wall at each end; a 2D domain is a simple
polygon stored counter-clockwise, edge k running from vertex k to vertex k + 1.
Each edge has a kind: wall, or inflow / outflow (open edges, whose settings are in
`Domain.open_edges`). Nothing here knows a numerical method: the methods' wall
treatments (SPH's ghosts, NVM's sliding wall nodes) live in their own packages.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from .compiled import njit

EDGE_KINDS = ("wall", "inflow", "outflow")


# --------------------------------------------------------------------------- polygons
def _next(a: np.ndarray) -> np.ndarray:
    """a[k + 1] cyclically: np.roll(a, -1) without its overhead (called once per seeding cell)."""
    return np.concatenate((a[1:], a[:1]))


def signed_area(vertices: np.ndarray) -> float:
    x, y = vertices[:, 0], vertices[:, 1]
    return 0.5 * float(np.dot(x, _next(y)) - np.dot(_next(x), y))


def polygon_centroid(vertices: np.ndarray) -> tuple[float, np.ndarray]:
    """Area (>= 0) and centroid of a polygon of either orientation."""
    x, y = vertices[:, 0], vertices[:, 1]
    xn, yn = _next(x), _next(y)
    cross = x * yn - xn * y
    a = 0.5 * cross.sum()
    if abs(a) < 1e-300:
        return 0.0, vertices.mean(axis=0)
    cx = ((x + xn) * cross).sum() / (6.0 * a)
    cy = ((y + yn) * cross).sum() / (6.0 * a)
    return abs(a), np.array([cx, cy])


@njit(cache=True)
def _orientation(ax, ay, bx, by, cx, cy) -> int:
    """Sign of the turn a -> b -> c (0 within round-off of collinear)."""
    v = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
    scale = max(abs(bx - ax) + abs(by - ay), abs(cx - ax) + abs(cy - ay), 1e-300)
    if abs(v) <= 1e-12 * scale * scale:
        return 0
    return 1 if v > 0 else -1


@njit(cache=True)
def _within_box(ax, ay, bx, by, cx, cy) -> bool:
    return (min(ax, bx) - 1e-12 <= cx <= max(ax, bx) + 1e-12) and (min(ay, by) - 1e-12 <= cy <= max(ay, by) + 1e-12)


@njit(cache=True)
def _segments_cross(p, q, r, s) -> bool:
    """True when the closed segments pq and rs share a point."""
    o1 = _orientation(p[0], p[1], q[0], q[1], r[0], r[1])
    o2 = _orientation(p[0], p[1], q[0], q[1], s[0], s[1])
    o3 = _orientation(r[0], r[1], s[0], s[1], p[0], p[1])
    o4 = _orientation(r[0], r[1], s[0], s[1], q[0], q[1])
    if o1 != o2 and o3 != o4:
        return True
    return ((o1 == 0 and _within_box(p[0], p[1], q[0], q[1], r[0], r[1]))
            or (o2 == 0 and _within_box(p[0], p[1], q[0], q[1], s[0], s[1]))
            or (o3 == 0 and _within_box(r[0], r[1], s[0], s[1], p[0], p[1]))
            or (o4 == 0 and _within_box(r[0], r[1], s[0], s[1], q[0], q[1])))


@njit(cache=True)
def _first_crossing(vertices, ends, order, low, high):
    """Sweep the edges in order of their smallest x, testing each against the later ones whose x
    range reaches it; (i, j) of the first touching non-adjacent pair found, (-1, -1) when none."""
    m = len(vertices)
    for k in range(m):
        i = order[k]
        for kk in range(k + 1, m):
            j = order[kk]
            if low[j] > high[i]:
                break
            gap = abs(j - i)
            if gap == 1 or gap == m - 1:   # neighbours share a vertex
                continue
            if _segments_cross(vertices[i], ends[i], vertices[j], ends[j]):
                return min(i, j), max(i, j)
    return -1, -1


def self_intersection(vertices: np.ndarray) -> tuple[int, int] | None:
    """A pair (i, j), i < j, of non-adjacent edges that touch, or None for a simple polygon
    (a sweep over x: a polygon of 1e4 vertices takes milliseconds)."""
    vertices = np.ascontiguousarray(vertices, dtype=float)
    ends = np.ascontiguousarray(_next(vertices))
    low = np.minimum(vertices[:, 0], ends[:, 0]) - 1e-12
    high = np.maximum(vertices[:, 0], ends[:, 0]) + 1e-12
    i, j = _first_crossing(vertices, ends, np.argsort(low, kind="stable"), low, high)
    return None if i < 0 else (int(i), int(j))


@njit(cache=True)
def points_in_polygon(points, vertices):
    """Even-odd test for many points; points on an edge count as inside."""
    n = points.shape[0]
    m = vertices.shape[0]
    inside = np.zeros(n, dtype=np.bool_)
    for k in range(n):
        px, py = points[k, 0], points[k, 1]
        c = False
        on_edge = False
        for i in range(m):
            x1, y1 = vertices[i, 0], vertices[i, 1]
            x2, y2 = vertices[(i + 1) % m, 0], vertices[(i + 1) % m, 1]
            # on-edge check (collinear and within the bounding box)
            cross = (x2 - x1) * (py - y1) - (y2 - y1) * (px - x1)
            scale = abs(x2 - x1) + abs(y2 - y1)
            if abs(cross) <= 1e-12 * scale * scale and min(x1, x2) - 1e-12 <= px <= max(x1, x2) + 1e-12 \
                    and min(y1, y2) - 1e-12 <= py <= max(y1, y2) + 1e-12:
                on_edge = True
                break
            if (y1 > py) != (y2 > py):
                xc = x1 + (py - y1) * (x2 - x1) / (y2 - y1)
                if px < xc:
                    c = not c
        inside[k] = c or on_edge
    return inside


@njit(cache=True)
def _segment_distance(points, vertices, use_edge):
    """Distance from each point to the nearest of the polygon edges flagged in use_edge."""
    n, m = points.shape[0], vertices.shape[0]
    out = np.full(n, np.inf)
    for k in range(m):
        if not use_edge[k]:
            continue
        ax, ay = vertices[k, 0], vertices[k, 1]
        ex, ey = vertices[(k + 1) % m, 0] - ax, vertices[(k + 1) % m, 1] - ay
        inv = 1.0 / (ex * ex + ey * ey)
        for i in range(n):
            t = min(max(((points[i, 0] - ax) * ex + (points[i, 1] - ay) * ey) * inv, 0.0), 1.0)
            dx = points[i, 0] - ax - t * ex
            dy = points[i, 1] - ay - t * ey
            out[i] = min(out[i], math.sqrt(dx * dx + dy * dy))
    return out


def distance_to_edges(points: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    """Distance of each 2D point to the nearest edge of the closed polygon `vertices`."""
    vertices = np.ascontiguousarray(vertices, dtype=float)
    return _segment_distance(np.ascontiguousarray(points, dtype=float), vertices,
                             np.ones(len(vertices), dtype=np.bool_))


def clip_to_convex(subject: np.ndarray, clip: np.ndarray) -> np.ndarray:
    """Sutherland–Hodgman: the part of polygon `subject` (any shape) inside convex CCW polygon `clip`.

    The result may contain zero-width bridges when the subject is non-convex; its
    area and centroid are still exact, which is all the seeding uses.
    """
    output = subject
    m = len(clip)
    for i in range(m):
        if len(output) == 0:
            break
        a, b = clip[i], clip[(i + 1) % m]
        ex, ey = b[0] - a[0], b[1] - a[1]
        side = ex * (output[:, 1] - a[1]) - ey * (output[:, 0] - a[0])  # >= 0 inside
        prev_pts = np.roll(output, 1, axis=0)
        prev_side = np.roll(side, 1)
        result = []
        for p, s, q, sq in zip(output, side, prev_pts, prev_side):
            if s >= 0:
                if sq < 0:
                    t = sq / (sq - s)
                    result.append(q + t * (p - q))
                result.append(p)
            elif sq >= 0:
                t = sq / (sq - s)
                result.append(q + t * (p - q))
        output = np.array(result).reshape(-1, 2)
    return output


# --------------------------------------------------------------------------- domain
@dataclass
class Domain:
    """The fluid domain: an interval (dim 1) or a counter-clockwise polygon (dim 2)."""

    dim: int
    vertices: np.ndarray                  # (M, 2); for dim 1 the two end points (a, 0), (b, 0)
    edge_kinds: list[str] = field(default_factory=list)
    open_edges: list = field(default_factory=list)   # boundaries.OpenEdge of the inflow/outflow edges

    def __post_init__(self):
        self.vertices = np.asarray(self.vertices, dtype=float)
        if self.dim == 2 and signed_area(self.vertices) < 0:
            # reversed vertices: the edge from v[k] to v[k+1] becomes edge M-2-k (mod M)
            m = len(self.vertices)
            self.vertices = self.vertices[::-1].copy()
            self.edge_kinds = self.edge_kinds[::-1][1:] + self.edge_kinds[::-1][:1] if self.edge_kinds else []
            for edge in self.open_edges:
                edge.index = (m - 2 - edge.index) % m
        if not self.edge_kinds:
            self.edge_kinds = ["wall"] * (2 if self.dim == 1 else len(self.vertices))

    @classmethod
    def interval(cls, a: float, b: float) -> "Domain":
        return cls(1, np.array([[a, 0.0], [b, 0.0]]))

    @property
    def area(self) -> float:
        """Length in 1D, area in 2D."""
        if self.dim == 1:
            return float(self.vertices[1, 0] - self.vertices[0, 0])
        return abs(signed_area(self.vertices))

    @property
    def is_rectangle(self) -> bool:
        """An axis-aligned rectangle (the lattice then tiles it exactly)."""
        if self.dim != 2 or len(self.vertices) != 4:
            return False
        lo, hi = self.bounds
        tol = 1e-12 * float(np.max(hi - lo))   # relative to the size, not to the coordinates (UTM)
        on_box = (np.abs(self.vertices - lo) <= tol) | (np.abs(self.vertices - hi) <= tol)
        return bool(np.all(on_box)) and abs(self.area - np.prod(hi - lo)) <= 1e-12 * np.prod(hi - lo)

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self.vertices.min(axis=0), self.vertices.max(axis=0)

    def edges(self):
        """(start, end, inward unit normal) of every 2D edge."""
        v = self.vertices
        out = []
        for k in range(len(v)):
            p0, p1 = v[k], v[(k + 1) % len(v)]
            t = (p1 - p0) / np.linalg.norm(p1 - p0)
            out.append((p0, p1, np.array([-t[1], t[0]])))  # CCW polygon: inside is on the left
        return out

    def contains(self, points: np.ndarray) -> np.ndarray:
        points = np.ascontiguousarray(points, dtype=float)
        if self.dim == 1:
            a, b = self.vertices[0, 0], self.vertices[1, 0]
            return (points[:, 0] >= a) & (points[:, 0] <= b)
        return points_in_polygon(points, self.vertices)

    # ------------------------------------------------------------------ walls
    def edge_distance(self, position: np.ndarray) -> np.ndarray:
        """Distance of each 2D point to the nearest domain edge, whatever its kind."""
        return distance_to_edges(position, self.vertices)

    def wall_distance(self, position: np.ndarray) -> np.ndarray:
        """Distance of each point to the nearest wall edge (inf when the domain has no walls)."""
        if self.dim == 1:
            out = np.full(len(position), np.inf)
            a, b = self.vertices[0, 0], self.vertices[1, 0]
            if self.edge_kinds[0] == "wall":
                out = np.minimum(out, np.abs(position[:, 0] - a))
            if self.edge_kinds[1] == "wall":
                out = np.minimum(out, np.abs(position[:, 0] - b))
            return out
        walls = np.array([kind == "wall" for kind in self.edge_kinds])
        return _segment_distance(np.ascontiguousarray(position), self.vertices, walls)

    def reflect_inside(self, position: np.ndarray, velocity: np.ndarray) -> int:
        """Put particles that crossed a wall back by reflection (normal velocity reversed), in place.

        A safety net behind a method's walls; returns how many were reflected.
        The normal velocity is reversed only where it points out of the domain, so a
        particle already moving back in is not sent out again. A particle beyond a
        corner is reflected across each wall it crossed; if that still does not bring
        it inside (a re-entrant corner), it is put on the nearest boundary point.
        """
        if self.dim == 1:
            a, b = self.vertices[0, 0], self.vertices[1, 0]
            lo = (position[:, 0] < a) & (self.edge_kinds[0] == "wall")
            hi = (position[:, 0] > b) & (self.edge_kinds[1] == "wall")
            position[lo, 0] = 2 * a - position[lo, 0]
            position[hi, 0] = 2 * b - position[hi, 0]
            velocity[lo, 0] = np.abs(velocity[lo, 0])
            velocity[hi, 0] = -np.abs(velocity[hi, 0])
            return int(lo.sum() + hi.sum())
        outside = np.nonzero(~self.contains(position))[0]
        if len(outside) == 0:
            return 0
        edges = self.edges()
        moved = 0
        for i in outside:
            p = position[i].copy()
            v = velocity[i].copy()
            for _ in range(len(edges)):
                if self.contains(p[None, :])[0]:
                    break
                d = [point_segment_distance(p, p0, p1) for p0, p1, _ in edges]
                crossed = [k for k in np.argsort(d) if (p - edges[k][0]) @ edges[k][2] < 0]
                if not crossed or self.edge_kinds[crossed[0]] != "wall":
                    break   # nothing crossed, or out through an open edge: the method's buffers take it
                p0, _, n = edges[crossed[0]]
                dist = (p - p0) @ n
                p = p - 2.0 * dist * n
                vn = v @ n
                if vn < 0:
                    v = v - 2.0 * vn * n
            if not self.contains(p[None, :])[0] and self.edge_kinds[int(np.argmin(
                    [point_segment_distance(p, p0, p1) for p0, p1, _ in edges]))] == "wall":
                # still out beyond a wall (a re-entrant corner): onto the nearest boundary point
                d = [point_segment_distance(p, p0, p1) for p0, p1, _ in edges]
                p0, p1, n = edges[int(np.argmin(d))]
                ab = p1 - p0
                p = p0 + np.clip(np.dot(p - p0, ab) / np.dot(ab, ab), 0.0, 1.0) * ab
                vn = v @ n
                if vn < 0:
                    v = v - vn * n
            moved += int(np.any(p != position[i]))
            position[i] = p
            velocity[i] = v
        return moved


def point_segment_distance(p, a, b):
    ab = b - a
    t = np.clip(np.dot(p - a, ab) / np.dot(ab, ab), 0.0, 1.0)
    return float(np.linalg.norm(p - (a + t * ab)))


