"""Mass cells (SPEC §3.1, remark 6.1): polygons that carry the water volumes and deform with the flow.

Built from the clipped Voronoi cells at t = 0 (or at a remap). Their vertices are
shared between neighbouring cells, so the cells keep tiling the domain; each step
every vertex moves by the natural-neighbour interpolation of the nodes'
displacement, vertices on a wall slide along it and domain corners stay put.
The depth of node I is V_I / A_I with V_I fixed: no continuity equation is
discretised and the volume is conserved exactly.

Dry land has no cells: the cells of dry nodes are dropped at t = 0 (`restrict`), and the
vertices they shared with wet cells form the wet edge (`free`). A wet-edge vertex moves with
the mean displacement of the nodes whose cells it bounds, so the edge travels with the water
at the front.

When a cell inverts, self-intersects or degenerates, the volumes are remapped
conservatively onto new cells (remap.py, wetedge.py).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from ..compiled import njit, prange
from scipy.spatial import ConvexHull, cKDTree

from ..geometry import distance_to_edges
from .geometry import VoronoiCells

INTERIOR = -1
CORNER = -2


@dataclass
class MassCells:
    vertices: np.ndarray      # (V, 2)
    kind: np.ndarray          # (V,) INTERIOR, CORNER, or k >= 0: slides along domain edge k
    poly_owner: np.ndarray    # (P,) node owning each polygon
    poly_vert: np.ndarray     # (P + 1,) polygon p uses vert_index[poly_vert[p]:poly_vert[p + 1]]
    vert_index: np.ndarray
    hint_node: np.ndarray     # (V,) a node near each vertex (start of the interpolation walk)
    reference_area: np.ndarray  # (P,) polygon areas when the cells were (re)built
    free: np.ndarray | None = None  # (V,) True on the wet edge (vertices bounding dry land)
    free_weights: tuple | None = None  # (free vertices, offsets, nodes, weights): the mean of the nodes
    #                                    whose cells each bounds; fixed, the cells keep their topology

    @classmethod
    def from_voronoi(cls, cells: VoronoiCells, domain_vertices: np.ndarray, spacing: float) -> "MassCells":
        """Shared-vertex polygons from the clipped Voronoi cells (coincident vertices merged)."""
        xy = np.column_stack([cells.x, cells.y])
        tol = 1e-9 * spacing
        index = _merge_points(xy, tol)
        n_unique = int(index.max()) + 1
        vertices = np.zeros((n_unique, 2))
        vertices[index] = xy
        poly_owner, poly_vert, vert_index, hint = _shared_polygons(cells.poly_owner, cells.poly_vert, index,
                                                                   n_unique)
        kind = vertex_kinds(vertices, domain_vertices, tol)
        mc = cls(vertices, kind, poly_owner, poly_vert, vert_index, hint, np.zeros(len(poly_owner)))
        mc.reference_area = mc.polygon_areas()
        return mc

    def restrict(self, wet: np.ndarray, domain_vertices: np.ndarray) -> "MassCells":
        """The cells of the `wet` nodes only, owners renumbered; vertices they shared with dropped cells
        become free."""
        keep = wet[self.poly_owner]
        sizes = np.diff(self.poly_vert)
        new_node = np.cumsum(wet) - 1
        return MassCells.with_topology(self.vertices, self.kind, new_node[self.poly_owner[keep]],
                                       np.concatenate([[0], np.cumsum(sizes[keep])]),
                                       self.vert_index[np.repeat(keep, sizes)], self.reference_area[keep],
                                       domain_vertices)

    def extended(self, vertices: np.ndarray, kind: np.ndarray, polygons: list, owners: np.ndarray,
                 domain_vertices: np.ndarray) -> "MassCells":
        """These cells plus new ones: `vertices` (with their `kind`) are appended and each polygon of
        `polygons` (counter-clockwise lists of vertex numbers, new vertices numbered after the old)
        belongs to the node in `owners`."""
        all_vertices = np.concatenate([self.vertices, vertices])
        sizes = [len(poly) for poly in polygons]
        index = np.concatenate([self.vert_index, np.concatenate(polygons).astype(np.int64)])
        poly_vert = np.concatenate([self.poly_vert, self.poly_vert[-1] + np.cumsum(sizes)])
        new_areas = _polygon_areas(poly_vert, index, all_vertices)[len(self.poly_owner):]
        return MassCells.with_topology(all_vertices, np.concatenate([self.kind, kind]),
                                       np.concatenate([self.poly_owner, owners]), poly_vert, index,
                                       np.concatenate([self.reference_area, new_areas]), domain_vertices)

    @classmethod
    def with_topology(cls, vertices, kind, poly_owner, poly_vert, vert_index, reference_area,
                      domain_vertices) -> "MassCells":
        """Cells from their polygons, unused vertices dropped. The free vertices (the ends of polygon
        edges that no other polygon shares and that do not lie on a wall) and their weights (the
        mean of the nodes whose cells each bounds) are found from the topology."""
        used = np.zeros(len(vertices), dtype=bool)
        used[vert_index] = True
        renumber = np.cumsum(used) - 1
        vertices, kind, vert_index = vertices[used].copy(), kind[used].copy(), renumber[vert_index]
        owner_of = np.repeat(poly_owner, np.diff(poly_vert))
        hint = np.zeros(len(vertices), dtype=np.int64)
        hint[vert_index] = owner_of                  # a node whose cell has the vertex
        free = _free_vertices(poly_vert, vert_index, vertices, domain_vertices)
        mc = cls(vertices, kind, poly_owner, poly_vert, vert_index, hint, np.asarray(reference_area, dtype=float),
                 free)
        if np.any(free):
            mc.free_weights = mc.owner_mean(free)
        return mc

    def owner_mean(self, which: np.ndarray, counted: np.ndarray | None = None) -> tuple:
        """(vertices, offsets, nodes, weights): each vertex in the mask `which` as the mean of the nodes
        whose cells it bounds (only those in the node mask `counted`, when given; each vertex needs one)."""
        owner_of = np.repeat(self.poly_owner, np.diff(self.poly_vert))
        take = which[self.vert_index]
        if counted is not None:
            take &= counted[owner_of]
        n_nodes = int(self.poly_owner.max()) + 1
        # (vertex, node) once each, sorted by vertex
        code = np.unique(self.vert_index[take] * n_nodes + owner_of[take])
        vertex, node = code // n_nodes, code % n_nodes
        ids = np.nonzero(which)[0]
        counts = np.bincount(vertex, minlength=len(self.vertices))[ids]
        return ids, np.concatenate([[0], np.cumsum(counts)]), node, 1.0 / np.repeat(counts, counts)

    def owner_at(self, points: np.ndarray) -> np.ndarray:
        """The node whose cell contains each point, -1 if none (a bucket grid of the cells' bounding boxes)."""
        points = np.ascontiguousarray(points, dtype=float)
        lo, hi = boxes(self.poly_vert, self.vertices[self.vert_index])
        grid = BucketGrid(lo, hi)
        poly, bucket = grid.covering(lo, hi)
        order = np.argsort(bucket, kind="stable")
        first = np.searchsorted(bucket[order], np.arange(grid.n_bucket[0] * grid.n_bucket[1] + 1))
        return _owner_at(points, grid.origin, grid.size, grid.n_bucket, first, poly[order], self.poly_vert,
                         self.vert_index, self.vertices, self.poly_owner)

    def wet_edge_mirrors(self, positions: np.ndarray, domain_vertices: np.ndarray) -> np.ndarray:
        """The owner of each wet-edge cell edge reflected across the edge's line: the dry node whose
        Voronoi cell would end the owner's cell on that line."""
        polygon, a, b = wet_edges(self.poly_vert, self.vert_index, self.vertices, domain_vertices)
        owner = self.poly_owner[polygon]
        tangent = self.vertices[b] - self.vertices[a]
        normal = np.column_stack([-tangent[:, 1], tangent[:, 0]])
        normal /= np.maximum(np.linalg.norm(normal, axis=1), 1e-300)[:, None]
        offset = np.sum((positions[owner] - self.vertices[a]) * normal, axis=1)
        return positions[owner] - 2.0 * offset[:, None] * normal

    def reaching(self, positions: np.ndarray, nodes: np.ndarray) -> "MassCells":
        """These cells with those of `nodes` each replaced by one polygon, the convex hull of its vertices
        and its node's position (for a node that has run out of its cell; the topology is not kept)."""
        mine = np.isin(self.poly_owner, nodes)
        sizes = np.diff(self.poly_vert)
        owner = [self.poly_owner[~mine]]
        index = [self.vert_index[np.repeat(~mine, sizes)]]
        hulls, n_vertices = [], len(self.vertices)
        for node in nodes:
            ids = self.vert_index[np.repeat(self.poly_owner == node, sizes)]
            corners = np.concatenate([self.vertices[ids], positions[node][None]])
            hull = corners[ConvexHull(corners).vertices]          # counter-clockwise
            hulls.append(hull)
            owner.append([node])
            index.append(n_vertices + np.arange(len(hull)))
            n_vertices += len(hull)
        all_vertices = np.concatenate([self.vertices] + hulls)
        index = np.concatenate(index).astype(np.int64)
        sizes = np.concatenate([sizes[~mine], [len(h) for h in hulls]]).astype(np.int64)
        poly_vert = np.concatenate([[0], np.cumsum(sizes)])
        grown = MassCells(all_vertices, np.full(len(all_vertices), INTERIOR), np.concatenate(owner).astype(np.int64),
                          poly_vert, index, np.zeros(len(all_vertices), dtype=np.int64), np.zeros(len(sizes)))
        grown.reference_area = grown.polygon_areas()
        return grown

    def as_cells(self, n_points: int) -> VoronoiCells:
        """The cells in the flat layout of Voronoi cells (polygons grouped by owner; points without a cell
        own none), the target form of `remap_volumes`."""
        order = np.argsort(self.poly_owner, kind="stable")
        sizes = np.diff(self.poly_vert)[order]
        starts = self.poly_vert[:-1][order]
        flat = np.repeat(starts, sizes) + rank_in_group(sizes)
        corners = self.vertices[self.vert_index[flat]]
        owner = self.poly_owner[order]
        return VoronoiCells(np.searchsorted(owner, np.arange(n_points + 1)), owner,
                            np.concatenate([[0], np.cumsum(sizes)]), corners[:, 0].copy(), corners[:, 1].copy(),
                            np.zeros(len(flat), dtype=np.int64),
                            np.bincount(owner, weights=self.polygon_areas()[order], minlength=n_points))

    def polygon_areas(self) -> np.ndarray:
        return _polygon_areas(self.poly_vert, self.vert_index, self.vertices)

    def centroids(self, n_nodes: int) -> np.ndarray:
        """The mean of each node's cell vertices (nodes without a cell: 0)."""
        owner_of = np.repeat(self.poly_owner, np.diff(self.poly_vert))
        count = np.maximum(np.bincount(owner_of, minlength=n_nodes), 1)
        corners = self.vertices[self.vert_index]
        return np.column_stack([np.bincount(owner_of, corners[:, k], n_nodes) / count for k in range(2)])

    def node_areas(self, n_nodes: int) -> np.ndarray:
        return np.bincount(self.poly_owner, weights=self.polygon_areas(), minlength=n_nodes)

    def move(self, displacement: np.ndarray, domain_vertices: np.ndarray) -> None:
        """Move the vertices by `displacement` (V, 2): walls slide (tangential part only), corners stay; a
        wet-edge vertex that would cross a wall stops on it and slides along it from then on (the front
        reaching a wall: its cells would else reach beyond it)."""
        free = self.free if self.free is not None else np.zeros(len(self.vertices), dtype=bool)
        _move(self.vertices, self.kind, np.ascontiguousarray(displacement), domain_vertices, free)

    def distorted(self) -> int:
        """Number of polygons that are inverted, self-intersecting or collapsed (< 5 % of their built area)."""
        return int(_count_bad(self.poly_vert, self.vert_index, self.vertices, self.reference_area))


def rank_in_group(count: np.ndarray) -> np.ndarray:
    """0, 1, ..., count[k] - 1 for each group k in turn (the expansion of ranges without a loop)."""
    return np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count)


def boxes(poly_vert: np.ndarray, corners: np.ndarray) -> tuple:
    """Bounding boxes (lo, hi) of flat polygons whose corners are listed polygon after polygon."""
    starts = poly_vert[:-1]
    return np.minimum.reduceat(corners, starts, axis=0), np.maximum.reduceat(corners, starts, axis=0)


class BucketGrid:
    """A uniform grid over boxes, buckets the size of the median box."""

    def __init__(self, lo: np.ndarray, hi: np.ndarray):
        self.size = max(float(np.median(np.max(hi - lo, axis=1))), 1e-300)
        self.origin = np.min(lo, axis=0)
        self.n_bucket = np.floor((np.max(hi, axis=0) - self.origin) / self.size).astype(np.int64) + 1

    def covering(self, lo: np.ndarray, hi: np.ndarray) -> tuple:
        """(box, bucket) pairs: each box with every bucket its extent touches (boxes inside the grid)."""
        i0 = np.clip(np.floor((lo - self.origin) / self.size).astype(np.int64), 0, self.n_bucket - 1)
        i1 = np.clip(np.floor((hi - self.origin) / self.size).astype(np.int64), 0, self.n_bucket - 1)
        span = i1 - i0 + 1
        count = span[:, 0] * span[:, 1]
        box = np.repeat(np.arange(len(lo)), count)
        local = rank_in_group(count)
        bx = i0[box, 0] + local % span[box, 0]
        by = i0[box, 1] + local // span[box, 0]
        return box, bx * self.n_bucket[1] + by


def _merge_points(xy: np.ndarray, tol: float) -> np.ndarray:
    """Index of each point's cluster (points closer than tol are one vertex), clusters numbered in the
    order of their lowest point."""
    pairs = cKDTree(xy).query_pairs(tol, output_type="ndarray")
    roots = _cluster_roots(len(xy), pairs.reshape(-1, 2).astype(np.int64))
    _, index = np.unique(roots, return_inverse=True)
    return index


@njit(cache=True)
def _cluster_roots(n, pairs):
    """Union-find over the close pairs; each point's root is the lowest point of its cluster."""
    parent = np.arange(n)
    for k in range(pairs.shape[0]):
        ra, rb = pairs[k, 0], pairs[k, 1]
        while parent[ra] != ra:
            parent[ra] = parent[parent[ra]]
            ra = parent[ra]
        while parent[rb] != rb:
            parent[rb] = parent[parent[rb]]
            rb = parent[rb]
        if ra != rb:
            parent[max(ra, rb)] = min(ra, rb)
    for a in range(n):
        r = a
        while parent[r] != r:
            r = parent[r]
        parent[a] = r
    return parent


@njit(cache=True)
def _shared_polygons(owner, poly_vert, index, n_vertices):
    """The clipped cells' polygons on the merged vertices: zero-length edges dropped, polygons left with
    fewer than three vertices dropped; and a node whose cell has each vertex (the last one listed)."""
    out_owner = np.empty(owner.shape[0], dtype=np.int64)
    out_start = np.zeros(owner.shape[0] + 1, dtype=np.int64)
    out_index = np.empty(index.shape[0], dtype=np.int64)
    hint = np.zeros(n_vertices, dtype=np.int64)
    n_poly = 0
    used = 0
    for p in range(owner.shape[0]):
        s, e = poly_vert[p], poly_vert[p + 1]
        kept = 0
        for k in range(s, e):
            previous = index[k - 1] if k > s else index[e - 1]
            if index[k] != previous:
                out_index[used + kept] = index[k]
                kept += 1
        if kept < 3:   # collapsed to an edge or a point
            continue
        for k in range(used, used + kept):
            hint[out_index[k]] = owner[p]
        used += kept
        out_owner[n_poly] = owner[p]
        n_poly += 1
        out_start[n_poly] = used
    return out_owner[:n_poly].copy(), out_start[:n_poly + 1].copy(), out_index[:used].copy(), hint


def vertex_kinds(vertices, domain_vertices, tol):
    kind = np.full(len(vertices), INTERIOR, dtype=np.int64)
    m = len(domain_vertices)
    for k in range(m):
        a, b = domain_vertices[k], domain_vertices[(k + 1) % m]
        e = b - a
        t = (vertices - a) @ e / (e @ e)
        d = np.linalg.norm(vertices - (a + np.clip(t, 0, 1)[:, None] * e), axis=1)
        kind[(d <= tol * 10) & (kind == INTERIOR)] = k
    for c in domain_vertices:
        kind[np.linalg.norm(vertices - c, axis=1) <= tol * 10] = CORNER
    return kind


def wet_edges(poly_vert, vert_index, vertices, domain_vertices) -> tuple:
    """The cells' edges on the boundary of their union away from the walls: (polygon, first vertex,
    second vertex) of each polygon edge used once whose midpoint is not on a domain edge."""
    nxt = np.arange(1, len(vert_index) + 1)
    nxt[poly_vert[1:] - 1] = poly_vert[:-1]           # each polygon closes on its first vertex
    a, b = vert_index, vert_index[nxt]
    code = np.minimum(a, b) * len(vertices) + np.maximum(a, b)    # the undirected edge
    _, inverse, counts = np.unique(code, return_inverse=True, return_counts=True)
    lone = np.nonzero(counts[inverse] == 1)[0]
    if len(lone):
        mid = 0.5 * (vertices[a[lone]] + vertices[b[lone]])
        span = float(np.max(np.ptp(domain_vertices, axis=0)))
        lone = lone[distance_to_edges(mid, domain_vertices) > 1e-9 * span]
    polygon = np.repeat(np.arange(len(poly_vert) - 1), np.diff(poly_vert))
    return polygon[lone], a[lone], b[lone]


def _free_vertices(poly_vert, vert_index, vertices, domain_vertices) -> np.ndarray:
    """Vertices on the wet edge: the ends of the cells' wet edges."""
    _, a, b = wet_edges(poly_vert, vert_index, vertices, domain_vertices)
    free = np.zeros(len(vertices), dtype=bool)
    free[a] = True
    free[b] = True
    return free


@njit(cache=True)
def _polygon_area(p, poly_vert, vert_index, vertices):
    """Signed (shoelace) area of mass-cell polygon p."""
    s, e = poly_vert[p], poly_vert[p + 1]
    a = 0.0
    for k in range(s, e):
        k1 = k + 1 if k + 1 < e else s
        i, j = vert_index[k], vert_index[k1]
        a += vertices[i, 0] * vertices[j, 1] - vertices[j, 0] * vertices[i, 1]
    return 0.5 * a


@njit(cache=True)
def _polygon_areas(poly_vert, vert_index, vertices):
    n = poly_vert.shape[0] - 1
    out = np.empty(n)
    for p in range(n):
        out[p] = _polygon_area(p, poly_vert, vert_index, vertices)
    return out


@njit(cache=True, parallel=True)
def _owner_at(points, origin, size, n_bucket, first, bucket_poly, poly_vert, vert_index, vertices, poly_owner):
    out = np.full(points.shape[0], -1, dtype=np.int64)
    for q in prange(points.shape[0]):
        px, py = points[q, 0], points[q, 1]
        bx = int(np.floor((px - origin[0]) / size))
        by = int(np.floor((py - origin[1]) / size))
        if bx < 0 or by < 0 or bx >= n_bucket[0] or by >= n_bucket[1]:
            continue
        b = bx * n_bucket[1] + by
        for a in range(first[b], first[b + 1]):
            p = bucket_poly[a]
            inside = False      # even-odd crossing rule
            s, e = poly_vert[p], poly_vert[p + 1]
            for k in range(s, e):
                k1 = k + 1 if k + 1 < e else s
                ax, ay = vertices[vert_index[k], 0], vertices[vert_index[k], 1]
                bx_, by_ = vertices[vert_index[k1], 0], vertices[vert_index[k1], 1]
                if (ay > py) != (by_ > py) and px < ax + (py - ay) * (bx_ - ax) / (by_ - ay):
                    inside = not inside
            if inside:
                out[q] = poly_owner[p]
                break
    return out


@njit(cache=True)
def onto_edge(x, y, domain_vertices, k, margin):
    """The point of domain edge k nearest (x, y), kept `margin` (a fraction of the edge) off its ends."""
    m = domain_vertices.shape[0]
    ax, ay = domain_vertices[k, 0], domain_vertices[k, 1]
    ex, ey = domain_vertices[(k + 1) % m, 0] - ax, domain_vertices[(k + 1) % m, 1] - ay
    t = ((x - ax) * ex + (y - ay) * ey) / (ex * ex + ey * ey)
    t = min(max(t, margin), 1.0 - margin)
    return ax + t * ex, ay + t * ey


@njit(cache=True)
def reentrant(domain_vertices, v):
    """Whether domain vertex v (counter-clockwise polygon) is a re-entrant corner."""
    m = domain_vertices.shape[0]
    a, b, c = domain_vertices[(v - 1) % m], domain_vertices[v], domain_vertices[(v + 1) % m]
    return (b[0] - a[0]) * (c[1] - b[1]) - (b[1] - a[1]) * (c[0] - b[0]) < 0.0


@njit(cache=True)
def _first_crossing(x, y, dx, dy, domain_vertices):
    """(fraction of the move (dx, dy) from (x, y) at which it first meets a domain edge, that edge), or
    (2, -1) when it meets none."""
    m = domain_vertices.shape[0]
    best, edge = 2.0, -1
    for k in range(m):
        ax, ay = domain_vertices[k, 0], domain_vertices[k, 1]
        ex, ey = domain_vertices[(k + 1) % m, 0] - ax, domain_vertices[(k + 1) % m, 1] - ay
        den = dx * ey - dy * ex
        if den == 0.0:
            continue
        s = ((ax - x) * ey - (ay - y) * ex) / den      # along the move
        t = ((ax - x) * dy - (ay - y) * dx) / den      # along the edge
        if 0.0 <= s <= 1.0 and 0.0 <= t <= 1.0 and s < best:
            best, edge = s, k
    return best, edge


@njit(cache=True)
def _move(vertices, kind, displacement, domain_vertices, free):
    for v in range(vertices.shape[0]):
        k = kind[v]
        if k == CORNER:
            continue
        dx, dy = displacement[v, 0], displacement[v, 1]
        if k == INTERIOR and free[v]:
            s, edge = _first_crossing(vertices[v, 0], vertices[v, 1], dx, dy, domain_vertices)
            if edge >= 0:   # caught by the wall it meets: from here on it slides along it
                kind[v] = edge
                vertices[v, 0], vertices[v, 1] = onto_edge(vertices[v, 0] + s * dx, vertices[v, 1] + s * dy,
                                                           domain_vertices, edge, 1e-9)
                continue
        if k >= 0:   # slide: keep the tangential part and stay on the edge segment
            m = domain_vertices.shape[0]
            ax, ay = domain_vertices[k, 0], domain_vertices[k, 1]
            ex, ey = domain_vertices[(k + 1) % m, 0] - ax, domain_vertices[(k + 1) % m, 1] - ay
            t = ((vertices[v, 0] + dx - ax) * ex + (vertices[v, 1] + dy - ay) * ey) / (ex * ex + ey * ey)
            if (t < 0.0 and reentrant(domain_vertices, k)) or (t > 1.0 and reentrant(domain_vertices, (k + 1) % m)):
                # slid past a re-entrant corner: on along the wall's line, which runs into the water there,
                # and free from the wall (held at the corner, its cells would stay behind the flow)
                kind[v] = INTERIOR
            else:   # onto the segment, as onto_edge does, from the projection already at hand
                t = min(max(t, 1e-9), 1.0 - 1e-9)
            vertices[v, 0], vertices[v, 1] = ax + t * ex, ay + t * ey
        else:
            vertices[v, 0] += dx
            vertices[v, 1] += dy


@njit(cache=True, parallel=True)
def _count_bad(poly_vert, vert_index, vertices, reference_area):
    n = poly_vert.shape[0] - 1
    bad = 0
    for p in prange(n):
        s, e = poly_vert[p], poly_vert[p + 1]
        a = _polygon_area(p, poly_vert, vert_index, vertices)
        if a <= 0.05 * reference_area[p] or (not convex_polygon(vert_index[s:e], vertices)
                                             and self_intersecting(vert_index[s:e], vertices)):
            bad += 1
    return bad


@njit(cache=True)
def convex_polygon(ids, vertices):
    """Whether the polygon is convex: no right turn, and x turns back at most twice (which rules out a
    star that turns left all the way round twice). Most cells are: their O(k^2) test is skipped."""
    n = ids.shape[0]
    reversals = 0
    first = 0.0
    last = 0.0
    for a in range(n):
        p0, p1, p2 = vertices[ids[a]], vertices[ids[(a + 1) % n]], vertices[ids[(a + 2) % n]]
        if (p1[0] - p0[0]) * (p2[1] - p1[1]) - (p1[1] - p0[1]) * (p2[0] - p1[0]) < 0.0:
            return False
        dx = p1[0] - p0[0]
        if dx != 0.0:
            if first == 0.0:
                first = dx
            elif (dx > 0.0) != (last > 0.0):
                reversals += 1
            last = dx
    # the x directions run round the polygon: the last edge's turns into the first one's
    if first != 0.0 and (first > 0.0) != (last > 0.0):
        reversals += 1
    return reversals <= 2


@njit(cache=True)
def self_intersecting(ids, vertices):
    n = ids.shape[0]
    for a in range(n):
        p1 = vertices[ids[a]]
        p2 = vertices[ids[(a + 1) % n]]
        for b in range(a + 2, n):
            if a == 0 and b == n - 1:
                continue
            p3 = vertices[ids[b]]
            p4 = vertices[ids[(b + 1) % n]]
            d1 = (p2[0] - p1[0]) * (p3[1] - p1[1]) - (p2[1] - p1[1]) * (p3[0] - p1[0])
            d2 = (p2[0] - p1[0]) * (p4[1] - p1[1]) - (p2[1] - p1[1]) * (p4[0] - p1[0])
            d3 = (p4[0] - p3[0]) * (p1[1] - p3[1]) - (p4[1] - p3[1]) * (p1[0] - p3[0])
            d4 = (p4[0] - p3[0]) * (p2[1] - p3[1]) - (p4[1] - p3[1]) * (p2[0] - p3[0])
            if d1 * d2 < 0 and d3 * d4 < 0:
                return True
    return False
