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
conservatively onto the current Voronoi cells: each old cell hands its volume to
the new cells in proportion to the area they share with it (polygon overlay), so
the total is unchanged to round-off.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit, prange
from scipy.spatial import cKDTree

from ..geometry import distance_to_edges
from .geometry import MAXV, VoronoiCells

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
        poly_owner, poly_vert, vert_index = [], [0], []
        for p in range(len(cells.poly_owner)):
            ids = index[cells.poly_vert[p]:cells.poly_vert[p + 1]]
            keep = ids != np.roll(ids, 1)            # drop zero-length edges
            ids = ids[keep] if keep.any() else ids[:1]
            if len(ids) < 3:
                continue
            poly_owner.append(cells.poly_owner[p])
            vert_index.extend(ids.tolist())
            poly_vert.append(len(vert_index))
        poly_owner = np.array(poly_owner, dtype=np.int64)
        poly_vert = np.array(poly_vert, dtype=np.int64)
        vert_index = np.array(vert_index, dtype=np.int64)
        kind = _vertex_kinds(vertices, domain_vertices, tol)
        hint = np.zeros(n_unique, dtype=np.int64)
        for p in range(len(poly_owner)):
            hint[vert_index[poly_vert[p]:poly_vert[p + 1]]] = poly_owner[p]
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
        corners = self.vertices[self.vert_index]
        starts = self.poly_vert[:-1]
        lo = np.minimum.reduceat(corners, starts, axis=0)
        hi = np.maximum.reduceat(corners, starts, axis=0)
        size = max(float(np.median(np.max(hi - lo, axis=1))), 1e-300)
        origin = np.min(lo, axis=0)
        i0 = np.floor((lo - origin) / size).astype(np.int64)
        i1 = np.floor((hi - origin) / size).astype(np.int64)
        n_bucket = i1.max(axis=0) + 1
        span = i1 - i0 + 1
        count = span[:, 0] * span[:, 1]
        poly = np.repeat(np.arange(len(lo)), count)
        local = np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count)
        bx = i0[poly, 0] + local % span[poly, 0]
        by = i0[poly, 1] + local // span[poly, 0]
        bucket = bx * n_bucket[1] + by
        order = np.argsort(bucket, kind="stable")
        first = np.searchsorted(bucket[order], np.arange(n_bucket[0] * n_bucket[1] + 1))
        return _owner_at(points, origin, size, n_bucket, first, poly[order], self.poly_vert, self.vert_index,
                         self.vertices, self.poly_owner)

    def polygon_areas(self) -> np.ndarray:
        return _polygon_areas(self.poly_vert, self.vert_index, self.vertices)

    def node_areas(self, n_nodes: int) -> np.ndarray:
        return np.bincount(self.poly_owner, weights=self.polygon_areas(), minlength=n_nodes)

    def move(self, displacement: np.ndarray, domain_vertices: np.ndarray) -> None:
        """Move the vertices by `displacement` (V, 2): walls slide (tangential part only), corners stay."""
        _move(self.vertices, self.kind, np.ascontiguousarray(displacement), domain_vertices)

    def distorted(self) -> int:
        """Number of polygons that are inverted, self-intersecting or collapsed (< 5 % of their built area)."""
        return int(_count_bad(self.poly_vert, self.vert_index, self.vertices, self.reference_area))


def _merge_points(xy: np.ndarray, tol: float) -> np.ndarray:
    """Index of each point's cluster (points closer than tol are one vertex)."""
    tree = cKDTree(xy)
    pairs = tree.query_pairs(tol, output_type="ndarray")
    parent = np.arange(len(xy))

    def find(a):
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for a, b in pairs:
        ra, rb = find(a), find(b)
        if ra != rb:
            parent[max(ra, rb)] = min(ra, rb)
    roots = np.array([find(a) for a in range(len(xy))])
    _, index = np.unique(roots, return_inverse=True)
    return index


def _vertex_kinds(vertices, domain_vertices, tol):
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


def _free_vertices(poly_vert, vert_index, vertices, domain_vertices) -> np.ndarray:
    """Vertices on the boundary of the cells' union away from the walls: ends of polygon edges used
    once whose midpoint is not on a domain edge."""
    nxt = np.arange(1, len(vert_index) + 1)
    nxt[poly_vert[1:] - 1] = poly_vert[:-1]           # each polygon closes on its first vertex
    a, b = vert_index, vert_index[nxt]
    code = np.minimum(a, b) * len(vertices) + np.maximum(a, b)    # the undirected edge
    _, inverse, counts = np.unique(code, return_inverse=True, return_counts=True)
    lone = counts[inverse] == 1
    free = np.zeros(len(vertices), dtype=bool)
    if not np.any(lone):
        return free
    mid = 0.5 * (vertices[a[lone]] + vertices[b[lone]])
    span = float(np.max(np.ptp(domain_vertices, axis=0)))
    on_wall = distance_to_edges(mid, domain_vertices) <= 1e-9 * span
    free[a[lone][~on_wall]] = True
    free[b[lone][~on_wall]] = True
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
def _move(vertices, kind, displacement, domain_vertices):
    m = domain_vertices.shape[0]
    for v in range(vertices.shape[0]):
        k = kind[v]
        if k == CORNER:
            continue
        dx, dy = displacement[v, 0], displacement[v, 1]
        if k >= 0:   # slide: keep the tangential part and stay on the edge segment
            ax, ay = domain_vertices[k, 0], domain_vertices[k, 1]
            ex = domain_vertices[(k + 1) % m, 0] - ax
            ey = domain_vertices[(k + 1) % m, 1] - ay
            e2 = ex * ex + ey * ey
            t = ((vertices[v, 0] + dx - ax) * ex + (vertices[v, 1] + dy - ay) * ey) / e2
            t = min(max(t, 1e-9), 1.0 - 1e-9)
            vertices[v, 0] = ax + t * ex
            vertices[v, 1] = ay + t * ey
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
        if a <= 0.05 * reference_area[p] or _self_intersecting(vert_index[s:e], vertices):
            bad += 1
    return bad


@njit(cache=True)
def _self_intersecting(ids, vertices):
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


# --------------------------------------------------------------------------- conservative remap
@njit(cache=True)
def _clip_convex(sx, sy, n, cx, cy, m, ox, oy, tx, ty):
    """Sutherland–Hodgman: polygon s (any simple shape) inside convex CCW polygon c; returns its area.

    Clip edges of round-off length (the duplicate vertices a clipped Voronoi cell has at degenerate,
    cocircular vertices) are skipped: their direction is noise and would cut the subject anywhere.
    """
    for k in range(n):
        ox[k], oy[k] = sx[k], sy[k]
    cnt = n
    extent2 = 0.0
    for e in range(1, m):
        extent2 = max(extent2, (cx[e] - cx[0]) ** 2 + (cy[e] - cy[0]) ** 2)
    for e in range(m):
        if cnt == 0:
            break
        ax, ay = cx[e], cy[e]
        bx, by = cx[(e + 1) % m], cy[(e + 1) % m]
        ex, ey = bx - ax, by - ay
        if ex * ex + ey * ey <= 1e-18 * extent2:
            continue
        out = 0
        for k in range(cnt):
            k0 = k - 1 if k > 0 else cnt - 1
            px, py = ox[k], oy[k]
            qx, qy = ox[k0], oy[k0]
            sp = ex * (py - ay) - ey * (px - ax)
            sq = ex * (qy - ay) - ey * (qx - ax)
            if sp >= 0:
                if sq < 0 and out < tx.shape[0]:
                    t = sq / (sq - sp)
                    tx[out], ty[out] = qx + t * (px - qx), qy + t * (py - qy)
                    out += 1
                if out < tx.shape[0]:
                    tx[out], ty[out] = px, py
                    out += 1
            elif sq >= 0 and out < tx.shape[0]:
                t = sq / (sq - sp)
                tx[out], ty[out] = qx + t * (px - qx), qy + t * (py - qy)
                out += 1
        for k in range(out):
            ox[k], oy[k] = tx[k], ty[k]
        cnt = out
    area = 0.0
    for k in range(cnt):
        k1 = k + 1 if k + 1 < cnt else 0
        area += ox[k] * oy[k1] - ox[k1] * oy[k]
    return 0.5 * area


@njit(cache=True, parallel=True)
def _overlaps(old_owner, old_vert, old_index, old_xy, cand_start, cand, new_poly_vert, new_x, new_y,
              new_poly_owner, out_node, out_area):
    """For each old polygon, its overlap area with each candidate new polygon (flat, cand order)."""
    n_old = old_owner.shape[0]
    for p in prange(n_old):
        s, e = old_vert[p], old_vert[p + 1]
        n = e - s
        sx = np.empty(4 * MAXV)
        sy = np.empty(4 * MAXV)
        ox = np.empty(4 * MAXV)
        oy = np.empty(4 * MAXV)
        tx = np.empty(4 * MAXV)
        ty = np.empty(4 * MAXV)
        for k in range(n):
            sx[k] = old_xy[old_index[s + k], 0]
            sy[k] = old_xy[old_index[s + k], 1]
        for q in range(cand_start[p], cand_start[p + 1]):
            newp = cand[q]
            cs, ce = new_poly_vert[newp], new_poly_vert[newp + 1]
            out_node[q] = new_poly_owner[newp]
            out_area[q] = _clip_convex(sx, sy, n, new_x[cs:ce], new_y[cs:ce], ce - cs, ox, oy, tx, ty)


def remap_volumes(mass: MassCells, volume: np.ndarray, cells: VoronoiCells, nbr_offsets, nbrs) -> np.ndarray:
    """Hand each old mass cell's volume to the new Voronoi cells it overlaps, in proportion to the overlap.

    Candidates are the new cells of the owner and of its neighbours two rings out;
    the shares are normalised by the area actually found, so every old volume is
    passed on whole and the total is conserved to round-off.
    """
    n_nodes = len(volume)
    old_area = np.bincount(mass.poly_owner, weights=np.maximum(mass.polygon_areas(), 0.0), minlength=n_nodes)
    # candidate new polygons of each old polygon: the owner's two-ring neighbourhood
    cand_start = [0]
    cand = []
    for owner in mass.poly_owner:
        ring = set([int(owner)])
        for a in list(ring):
            ring.update(nbrs[nbr_offsets[a]:nbr_offsets[a + 1]].tolist())
        for a in list(ring):
            ring.update(nbrs[nbr_offsets[a]:nbr_offsets[a + 1]].tolist())
        for node in ring:
            cand.extend(range(cells.poly_start[node], cells.poly_start[node + 1]))
        cand_start.append(len(cand))
    cand_start = np.array(cand_start, dtype=np.int64)
    cand = np.array(cand, dtype=np.int64)
    out_node = np.empty(len(cand), dtype=np.int64)
    out_area = np.empty(len(cand))
    _overlaps(mass.poly_owner, mass.poly_vert, mass.vert_index, mass.vertices, cand_start, cand,
              cells.poly_vert, cells.x, cells.y, cells.poly_owner, out_node, out_area)
    out_area = np.maximum(out_area, 0.0)
    poly_of_entry = np.repeat(np.arange(len(mass.poly_owner)), np.diff(cand_start))
    poly_total = np.bincount(poly_of_entry, weights=out_area, minlength=len(mass.poly_owner))
    # the volume an old polygon carries: its share of the owner's volume, by area
    poly_area = np.maximum(mass.polygon_areas(), 0.0)
    poly_volume = volume[mass.poly_owner] * poly_area / np.maximum(old_area[mass.poly_owner], 1e-300)
    given = poly_total > 0
    share = out_area / np.maximum(poly_total[poly_of_entry], 1e-300)
    new_volume = np.zeros(n_nodes)
    np.add.at(new_volume, out_node, poly_volume[poly_of_entry] * share)
    # whatever an owner could not hand on (collapsed polygons, no overlap found) stays with it
    handed = np.bincount(mass.poly_owner[given], weights=poly_volume[given], minlength=n_nodes)
    new_volume += volume - handed
    return new_volume
