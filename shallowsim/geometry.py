"""Domains (a 1D interval or a 2D polygon of straight edges), particle seeding and walls.

A 1D domain is an interval [a, b] with a wall at each end; a 2D domain is a simple
polygon stored counter-clockwise, edge k running from vertex k to vertex k + 1.
Each edge has a kind: wall, or inflow / outflow (open edges, whose settings are in
`Domain.open_edges`; the particle buffers beyond them live in `boundaries.py`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit
from scipy.spatial import cKDTree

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


def _segments_cross(p1, p2, p3, p4) -> bool:
    """True when the closed segments p1p2 and p3p4 share a point."""
    def orient(a, b, c):
        v = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
        scale = max(abs(b[0] - a[0]) + abs(b[1] - a[1]), abs(c[0] - a[0]) + abs(c[1] - a[1]), 1e-300)
        return 0 if abs(v) <= 1e-12 * scale * scale else (1 if v > 0 else -1)

    def on_segment(a, b, c):
        return min(a[0], b[0]) - 1e-12 <= c[0] <= max(a[0], b[0]) + 1e-12 and \
            min(a[1], b[1]) - 1e-12 <= c[1] <= max(a[1], b[1]) + 1e-12

    o1, o2, o3, o4 = orient(p1, p2, p3), orient(p1, p2, p4), orient(p3, p4, p1), orient(p3, p4, p2)
    if o1 != o2 and o3 != o4:
        return True
    return (o1 == 0 and on_segment(p1, p2, p3)) or (o2 == 0 and on_segment(p1, p2, p4)) or \
        (o3 == 0 and on_segment(p3, p4, p1)) or (o4 == 0 and on_segment(p3, p4, p2))


def self_intersection(vertices: np.ndarray) -> tuple[int, int] | None:
    """First pair of non-adjacent edges that touch, or None for a simple polygon."""
    m = len(vertices)
    for i in range(m):
        a, b = vertices[i], vertices[(i + 1) % m]
        for j in range(i + 1, m):
            if j == i or (j + 1) % m == i or (i + 1) % m == j:
                continue
            if _segments_cross(a, b, vertices[j], vertices[(j + 1) % m]):
                return i, j
    return None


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
    along_x_only: bool = False   # a 1D case's interval as a channel: the flow has no y component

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
        on_box = np.isclose(self.vertices, lo) | np.isclose(self.vertices, hi)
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

    def mirror_particles(self, position: np.ndarray, velocity: np.ndarray, radius: float):
        """Ghost particles mirroring the fluid across every wall within `radius` (slip walls, SPEC §2).

        Each wall reflects the particles closer than `radius` to it; at a convex corner
        the ghosts of one wall are reflected once more across the other wall, which
        tiles the corner exactly for right angles and approximately otherwise. Ghosts
        that land inside the fluid (re-entrant corners) are discarded. The normal
        velocity is reversed, the tangential one kept. Returns (positions, velocities,
        index of the source particle).
        """
        if self.dim == 1:
            return self._mirror_1d(position, velocity, radius)
        ghosts_p, ghosts_v, ghosts_src = [], [], []
        per_edge = []
        edges = self.edges()
        for k, (p0, p1, n) in enumerate(edges):
            if self.edge_kinds[k] != "wall":
                per_edge.append(None)
                continue
            sel = _near_segment(position, p0, p1, n, radius)
            gp, gv = _reflect(position[sel], velocity[sel], p0, n)
            per_edge.append((gp, gv, sel))
            ghosts_p.append(gp), ghosts_v.append(gv), ghosts_src.append(sel)
        m = len(edges)
        for k in range(m):  # corner between edge k-1 and edge k
            prev, cur = (k - 1) % m, k
            if per_edge[prev] is None or per_edge[cur] is None:
                continue
            t_prev = edges[prev][1] - edges[prev][0]
            t_cur = edges[cur][1] - edges[cur][0]
            if t_prev[0] * t_cur[1] - t_prev[1] * t_cur[0] <= 0:  # reflex or straight vertex
                continue
            gp, gv, src = per_edge[prev]
            p0, _, n = edges[cur]
            dist = (gp - p0) @ n
            sel = (dist >= 0) & (dist < radius)
            if np.any(sel):
                gp2, gv2 = _reflect(gp[sel], gv[sel], p0, n)
                ghosts_p.append(gp2), ghosts_v.append(gv2), ghosts_src.append(src[sel])
        if not ghosts_p:
            return np.empty((0, 2)), np.empty((0, 2)), np.empty(0, dtype=np.int64)
        gp = np.concatenate(ghosts_p)
        gv = np.concatenate(ghosts_v)
        src = np.concatenate(ghosts_src).astype(np.int64)
        outside = ~self.contains(gp)
        return gp[outside], gv[outside], src[outside]

    def _mirror_1d(self, position, velocity, radius):
        a, b = self.vertices[0, 0], self.vertices[1, 0]
        x = position[:, 0]
        parts = []
        for wall, kind, sel in ((a, self.edge_kinds[0], x - a < radius), (b, self.edge_kinds[1], b - x < radius)):
            if kind != "wall":
                continue
            src = np.nonzero(sel)[0]
            gp = position[src].copy()
            gp[:, 0] = 2.0 * wall - gp[:, 0]
            gv = velocity[src].copy()
            gv[:, 0] = -gv[:, 0]
            parts.append((gp, gv, src))
        if not parts:
            return np.empty((0, 2)), np.empty((0, 2)), np.empty(0, dtype=np.int64)
        return (np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts]),
                np.concatenate([p[2] for p in parts]).astype(np.int64))

    def reflect_inside(self, position: np.ndarray, velocity: np.ndarray) -> int:
        """Put particles that crossed a wall back by reflection (normal velocity reversed), in place.

        A safety net behind the ghost-particle walls; returns how many were reflected.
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
                d = [_point_segment_distance(p, p0, p1) for p0, p1, _ in edges]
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
                    [_point_segment_distance(p, p0, p1) for p0, p1, _ in edges]))] == "wall":
                # still out beyond a wall (a re-entrant corner): onto the nearest boundary point
                d = [_point_segment_distance(p, p0, p1) for p0, p1, _ in edges]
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


def _near_segment(position, p0, p1, n, radius):
    """Indices of particles on the inner side of an edge and within `radius` of it."""
    rel = position - p0
    dist = rel @ n
    seg = p1 - p0
    length = np.linalg.norm(seg)
    s = rel @ (seg / length)
    sel = (dist >= 0) & (dist < radius) & (s >= 0) & (s <= length)
    return np.nonzero(sel)[0]


def _reflect(position, velocity, p0, n):
    dist = (position - p0) @ n
    gp = position - 2.0 * dist[:, None] * n
    vn = velocity @ n
    gv = velocity - 2.0 * vn[:, None] * n
    return gp, gv


def _point_segment_distance(p, a, b):
    ab = b - a
    t = np.clip(np.dot(p - a, ab) / np.dot(ab, ab), 0.0, 1.0)
    return float(np.linalg.norm(p - (a + t * ab)))


# --------------------------------------------------------------------------- seeding
@dataclass
class Seeding:
    position: np.ndarray   # (N, 2) particle positions (cell centroids)
    area: np.ndarray       # (N,) area (length in 1D) of each particle's seeding cell
    spacing: float


def seed_particles(domain: Domain, spacing: float, layout: str = "square",
                   center: np.ndarray | None = None, count: int | None = None) -> Seeding:
    """Seed particles on a lattice; each carries the area of its lattice cell clipped to the domain.

    The cells tile the domain, so the areas sum to the domain area to round-off and
    the water volume is the midpoint rule of the initial depth on them. Cells cut to
    less than a third of a full cell are merged into their nearest neighbour so no
    particle is much smaller than the others. With `count`, a square lattice picks its
    rows and columns so that a rectangle gets as close to `count` particles as it can.
    """
    if domain.dim == 1:
        a, b = domain.vertices[0, 0], domain.vertices[1, 0]
        n = max(1, int(round((b - a) / spacing)))
        dx = (b - a) / n
        x = a + (np.arange(n) + 0.5) * dx
        return Seeding(np.column_stack([x, np.zeros(n)]), np.full(n, dx), dx)
    if layout == "polar":
        cells = _polar_cells(domain, spacing, center)
        nominal = spacing * spacing
    else:
        cells, nominal = _lattice_cells(domain, spacing, layout, count if domain.is_rectangle else None)
    positions, areas = _clip_cells(domain, cells)
    positions, areas = _merge_slivers(positions, areas, nominal / 3.0)
    positions = _pull_inside(domain, positions, 0.01 * spacing)
    return Seeding(positions, areas, spacing)


def _pull_inside(domain: Domain, positions: np.ndarray, margin: float) -> np.ndarray:
    """Move centroids that fell outside the domain just inside it.

    The centroid of a cell clipped at a re-entrant corner (or of a merged sliver) can lie
    outside a non-convex domain; such a particle goes to the nearest boundary point,
    `margin` inside along the inward normal (the bisector at a corner). Areas are unchanged.
    """
    outside = np.nonzero(~domain.contains(positions))[0]
    if len(outside) == 0:
        return positions
    positions = positions.copy()
    edges = domain.edges()
    for i in outside:
        p = positions[i]
        dist = [_point_segment_distance(p, p0, p1) for p0, p1, _ in edges]
        order = np.argsort(dist)
        k = int(order[0])
        p0, p1, n = edges[k]
        ab = p1 - p0
        t = np.clip(np.dot(p - p0, ab) / np.dot(ab, ab), 0.0, 1.0)
        foot = p0 + t * ab
        candidates = [foot + margin * n]
        k2 = int(order[1])
        if abs(dist[k2] - dist[k]) <= 1e-12 * max(1.0, dist[k]):  # nearest point is a shared vertex
            bis = n + edges[k2][2]
            if np.linalg.norm(bis) > 1e-12:
                candidates.append(foot + margin * bis / np.linalg.norm(bis))
        candidates.append(foot)
        for c in candidates:
            if domain.contains(c[None, :])[0]:
                positions[i] = c
                break
    return positions


def _lattice_cells(domain: Domain, spacing: float, layout: str, count: int | None = None):
    """Rectangular cells of a square or hexagonal lattice covering the bounding box."""
    lo, hi = domain.bounds
    width, height = hi - lo
    nx = max(1, int(round(width / spacing)))
    sx = width / nx
    if layout == "square":
        ny = max(1, int(round(height / spacing)))
        if count is not None:  # rows and columns whose product is closest to count, cells closest to square
            options = []
            for rows in {max(1, int(math.floor(height / spacing))), max(1, int(math.ceil(height / spacing)))}:
                cols = max(1, int(round(count / rows)))
                aspect = abs(math.log((width / cols) / (height / rows)))
                options.append((abs(rows * cols - count), aspect, rows, cols))
            _, _, ny, nx = min(options)
            sx = width / nx
        sy = height / ny
        xs = lo[0] + (np.arange(nx) + 0.5) * sx
        ys = lo[1] + (np.arange(ny) + 0.5) * sy
        cx, cy = np.meshgrid(xs, ys)
        centres = np.column_stack([cx.ravel(), cy.ravel()])
        half = np.tile([0.5 * sx, 0.5 * sy], (len(centres), 1))
    elif layout == "hex":
        ny = max(1, int(round(height / (spacing * math.sqrt(3) / 2))))
        sy = height / ny
        rows = []
        for j in range(ny):
            y = lo[1] + (j + 0.5) * sy
            if j % 2 == 0:
                xs = lo[0] + (np.arange(nx) + 0.5) * sx
            else:  # offset row: half cells at both ends keep the row covered
                xs = lo[0] + np.arange(nx + 1) * sx
            rows.append(np.column_stack([xs, np.full(len(xs), y)]))
        centres = np.concatenate(rows)
        half = np.tile([0.5 * sx, 0.5 * sy], (len(centres), 1))
    else:
        raise ValueError(f"unknown layout {layout!r}")
    corners = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], dtype=float)
    cells = centres[:, None, :] + corners[None, :, :] * half[:, None, :]
    return list(cells), sx * sy


def _polar_cells(domain: Domain, spacing: float, center):
    """Annular sectors of width `spacing` around `center`, polygonised on shared arc vertices."""
    lo, hi = domain.bounds
    c = np.asarray(center if center is not None else 0.5 * (lo + hi), dtype=float)
    rmax = np.max(np.linalg.norm(domain.vertices - c, axis=1))
    nrings = int(math.ceil(rmax / spacing + 0.5)) + 1
    counts = [1] + [max(3, int(round(2 * math.pi * k))) for k in range(1, nrings + 1)]
    # sector edges of ring k, offset by half a sector on odd rings to avoid radial alignment
    edges = [np.zeros(1)] + [((np.arange(counts[k]) + 0.5 * (k % 2)) / counts[k]) * 2 * math.pi
                             for k in range(1, nrings + 1)]

    def arc(radius, theta_a, theta_b, extra):
        t = np.sort(np.mod(extra - theta_a, 2 * math.pi))
        inner = t[(t > 1e-12) & (t < theta_b - theta_a - 1e-12)]
        thetas = np.concatenate([[0.0], inner, [theta_b - theta_a]]) + theta_a
        return c + radius * np.column_stack([np.cos(thetas), np.sin(thetas)])

    cells = []
    full = 2 * math.pi
    # centre disc, polygonised on the inner arc vertices of ring 1
    t1 = np.sort(np.mod(edges[1], full))
    cells.append(c + 0.5 * spacing * np.column_stack([np.cos(t1), np.sin(t1)]))
    d_near = float(np.linalg.norm(c - np.clip(c, lo, hi)))   # distance from the centre to the bounding box
    for k in range(1, nrings):
        r_in, r_out = (k - 0.5) * spacing, (k + 0.5) * spacing
        if r_out < d_near:   # the whole ring misses the bounding box
            continue
        inner_extra = np.concatenate([edges[k - 1] if k > 1 else t1, edges[k]])
        outer_extra = np.concatenate([edges[k + 1], edges[k]])
        width = full / counts[k]
        for s in range(counts[k]):
            ta = edges[k][s]
            tb = ta + width
            # skip sectors clear of the bounding box (corners and outer mid-arc, padded by the arc's bulge)
            xs = [c[0] + r * math.cos(t) for r, t in ((r_in, ta), (r_in, tb), (r_out, ta), (r_out, tb),
                                                       (r_out, 0.5 * (ta + tb)))]
            ys = [c[1] + r * math.sin(t) for r, t in ((r_in, ta), (r_in, tb), (r_out, ta), (r_out, tb),
                                                       (r_out, 0.5 * (ta + tb)))]
            pad = spacing
            if min(xs) - pad > hi[0] or max(xs) + pad < lo[0] or min(ys) - pad > hi[1] or max(ys) + pad < lo[1]:
                continue
            inner = arc(r_in, ta, tb, inner_extra)
            outer = arc(r_out, ta, tb, outer_extra)
            cells.append(np.concatenate([outer, inner[::-1]]))  # counter-clockwise, like every cell
    return cells


def _clip_cells(domain: Domain, cells):
    """Clip each cell to the domain; return centroids and areas of the non-empty pieces."""
    verts = domain.vertices
    all_vertices = np.concatenate(cells)
    counts = np.array([len(cell) for cell in cells])
    inside = points_in_polygon(all_vertices, verts)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    corner_inside = np.logical_and.reduceat(inside, starts)
    positions, areas = [], []
    lo_d, hi_d = domain.bounds
    tiny = 1e-14 * max(domain.area, 1.0)
    for cell, all_in in zip(cells, corner_inside):
        if all_in and not _has_vertex_inside(verts, cell):
            a, ctr = polygon_centroid(cell)
        else:
            clo, chi = cell.min(axis=0), cell.max(axis=0)
            if np.any(chi < lo_d) or np.any(clo > hi_d):
                continue
            a, ctr = _clipped_area(verts, cell)
        if a > tiny:
            positions.append(ctr)
            areas.append(a)
    return np.array(positions), np.array(areas)


def _has_vertex_inside(polygon_vertices, cell):
    lo, hi = cell.min(axis=0), cell.max(axis=0)
    cand = polygon_vertices[np.all((polygon_vertices > lo) & (polygon_vertices < hi), axis=1)]
    if len(cand) == 0:
        return False
    return bool(np.any(points_in_polygon(np.ascontiguousarray(cand), np.ascontiguousarray(cell))))


def _clipped_area(domain_vertices, cell):
    """Area and centroid of cell ∩ domain: fan-triangulate the (star-shaped) cell, clip the domain to each triangle."""
    if signed_area(cell) < 0:  # the fan below keeps the positive (CCW) triangles only
        cell = cell[::-1]
    _, ctr = polygon_centroid(cell)
    total, moment = 0.0, np.zeros(2)
    m = len(cell)
    for i in range(m):
        tri = np.array([ctr, cell[i], cell[(i + 1) % m]])
        if signed_area(tri) <= 0:
            continue
        piece = clip_to_convex(domain_vertices, tri)
        if len(piece) < 3:
            continue
        a, c = polygon_centroid(piece)
        total += a
        moment += a * c
    if total <= 0:
        return 0.0, ctr
    return total, moment / total


def _merge_slivers(positions, areas, min_area):
    """Merge cells smaller than `min_area` into their nearest larger neighbour (area-weighted centroid)."""
    small = areas < min_area
    if not np.any(small) or np.all(small):
        return positions, areas
    keep = np.nonzero(~small)[0]
    tree = cKDTree(positions[keep])
    _, nearest = tree.query(positions[small])
    target = keep[nearest]
    moment = positions * areas[:, None]
    np.add.at(moment, target, positions[small] * areas[small, None])
    new_areas = areas.copy()
    np.add.at(new_areas, target, areas[small])
    pos = moment[keep] / new_areas[keep, None]
    return pos, new_areas[keep]
