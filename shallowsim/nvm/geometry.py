"""Delaunay triangulation restricted to the domain, and Voronoi cells clipped exactly to it (SPEC §3).

The nodes include nodes on every wall, so the triangulation of the nodes covers
the domain. Triangles outside a non-convex domain (across a re-entrant corner)
are dropped: nodes only neighbour nodes they see through the fluid, which is the
visibility rule of the constrained Voronoi diagram. The cell of node I is the
domain's convex pieces clipped by the half-planes {x : |x - x_I| <= |x - x_J|}
of I's neighbours J; every cell edge carries a label saying what lies across it:

    label >= 0      the neighbour node J
    label = -1 - k  domain edge k (a wall)
    INTERNAL        a cut between two convex pieces of the domain (not an edge of the cell)
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit, prange
from scipy.spatial import Delaunay

from ..geometry import Domain, points_in_polygon, signed_area

INTERNAL = -(1 << 40)
MAXV = 96      # vertices of one clipped polygon
MAXSUB = 8     # convex pieces one cell may span


# --------------------------------------------------------------------------- domain pieces
def convex_pieces(domain: Domain) -> list[tuple[np.ndarray, np.ndarray]]:
    """The domain as convex polygons (vertices CCW, edge labels as above).

    A convex domain is one piece. Otherwise the polygon is ear-clipped and the
    triangles are merged greedily while their union stays convex (Hertel–Mehlhorn).
    """
    v = domain.vertices
    m = len(v)
    labels = np.array([-1 - k for k in range(m)], dtype=np.int64)
    if _is_convex(v):
        return [(v.copy(), labels)]
    polys = [[(int(a), int(b), int(c))] for a, b, c in _ear_clip(v)]
    # each piece as a vertex-index cycle; merge two pieces sharing an edge when the union is convex
    cycles = [list(t[0]) for t in polys]
    merged = True
    while merged:
        merged = False
        for i in range(len(cycles)):
            for j in range(i + 1, len(cycles)):
                union = _merge_cycles(cycles[i], cycles[j])
                if union is not None and _is_convex(v[union]):
                    cycles[i] = union
                    del cycles[j]
                    merged = True
                    break
            if merged:
                break
    pieces = []
    for cyc in cycles:
        pts = v[cyc]
        labs = []
        for k in range(len(cyc)):
            a, b = cyc[k], cyc[(k + 1) % len(cyc)]
            labs.append(-1 - a if b == (a + 1) % m else INTERNAL)
        pieces.append((pts, np.array(labs, dtype=np.int64)))
    return pieces


def _is_convex(v: np.ndarray) -> bool:
    m = len(v)
    for k in range(m):
        a, b, c = v[k], v[(k + 1) % m], v[(k + 2) % m]
        if (b[0] - a[0]) * (c[1] - b[1]) - (b[1] - a[1]) * (c[0] - b[0]) < -1e-12 * np.ptp(v) ** 2:
            return False
    return True


def _ear_clip(v: np.ndarray):
    idx = list(range(len(v)))
    tris = []
    while len(idx) > 3:
        for k in range(len(idx)):
            a, b, c = idx[k - 1], idx[k], idx[(k + 1) % len(idx)]
            if signed_area(v[[a, b, c]]) <= 0:
                continue
            others = [i for i in idx if i not in (a, b, c)]
            if others and np.any(points_in_polygon(np.ascontiguousarray(v[others]), v[[a, b, c]])):
                continue
            tris.append((a, b, c))
            idx.pop(k)
            break
        else:  # pragma: no cover - a simple polygon always has an ear
            raise ValueError("could not triangulate the domain polygon")
    tris.append(tuple(idx))
    return tris


def _merge_cycles(c1, c2):
    """Union of two vertex cycles sharing exactly one edge, or None."""
    for k in range(len(c1)):
        a, b = c1[k], c1[(k + 1) % len(c1)]
        for j in range(len(c2)):
            if c2[j] == b and c2[(j + 1) % len(c2)] == a:
                rest = [c2[(j + 2 + t) % len(c2)] for t in range(len(c2) - 2)]
                return c1[:k + 1] + rest + c1[k + 1:]
    return None


# --------------------------------------------------------------------------- triangulation
@dataclass
class Triangulation:
    points: np.ndarray           # (N, 2) nodes
    simplices: np.ndarray        # (T, 3) kept triangles, counter-clockwise
    neighbors: np.ndarray        # (T, 3) triangle across the edge opposite vertex k, -1 at the boundary
    circumcentre: np.ndarray     # (T, 2)
    radius2: np.ndarray          # (T,) squared circumradius
    node_tri: np.ndarray         # one kept triangle incident to each node (-1 if none)
    nbr_offsets: np.ndarray      # CSR of the Delaunay neighbours of each node
    nbrs: np.ndarray

    @property
    def n(self) -> int:
        return len(self.points)


def triangulate(points: np.ndarray, domain: Domain, convex: bool) -> Triangulation:
    """Qhull Delaunay of the nodes, restricted to the domain when it is not convex."""
    points = np.ascontiguousarray(points, dtype=float)
    tri = Delaunay(points, qhull_options="Qbb Qc Qz Qt")
    simp = tri.simplices.astype(np.int64)
    nbr = tri.neighbors.astype(np.int64)
    p0, p1, p2 = points[simp[:, 0]], points[simp[:, 1]], points[simp[:, 2]]
    area2 = (p1[:, 0] - p0[:, 0]) * (p2[:, 1] - p0[:, 1]) - (p1[:, 1] - p0[:, 1]) * (p2[:, 0] - p0[:, 0])
    scale = float(np.max(np.ptp(points, axis=0))) ** 2
    keep = np.abs(area2) > 1e-13 * scale / max(len(points), 1)
    if not convex:
        centroid = (p0 + p1 + p2) / 3.0
        keep &= points_in_polygon(np.ascontiguousarray(centroid), domain.vertices)
    simp, nbr = _restrict(simp, nbr, area2, keep)
    return _finish(points, simp, nbr)


def _finish(points, simp, nbr) -> Triangulation:
    centre, r2 = _circumcircles(points, simp)
    node_tri, offsets, nbrs = _node_neighbours(len(points), simp)
    return Triangulation(points, simp, nbr, centre, r2, node_tri, offsets, nbrs)


def update(tri: Triangulation, points: np.ndarray, domain: Domain, convex: bool) -> tuple[Triangulation, bool]:
    """The Delaunay triangulation of moved nodes: the old one repaired by edge flips when no triangle
    inverted, else rebuilt by Qhull. Returns (triangulation, rebuilt)."""
    points = np.ascontiguousarray(points, dtype=float)
    simp = tri.simplices.copy()
    nbr = tri.neighbors.copy()
    if _flip_to_delaunay(points, simp, nbr) == 0:
        return _finish(points, simp, nbr), False
    return triangulate(points, domain, convex), True


@njit(cache=True)
def _incircle(points, a, b, c, d):
    """> 0 when d lies inside the circumcircle of the counter-clockwise triangle (a, b, c)."""
    adx, ady = points[a, 0] - points[d, 0], points[a, 1] - points[d, 1]
    bdx, bdy = points[b, 0] - points[d, 0], points[b, 1] - points[d, 1]
    cdx, cdy = points[c, 0] - points[d, 0], points[c, 1] - points[d, 1]
    ad = adx * adx + ady * ady
    bd = bdx * bdx + bdy * bdy
    cd = cdx * cdx + cdy * cdy
    det = adx * (bdy * cd - bd * cdy) - ady * (bdx * cd - bd * cdx) + ad * (bdx * cdy - bdy * cdx)
    scale = max(ad, bd, cd)
    return det - 1e-12 * scale * scale


@njit(cache=True)
def _flip_to_delaunay(points, simp, nbr):
    """Lawson flips until every interior edge is locally Delaunay; walls (-1 neighbours) never flip.

    Returns 0 on success, 1 when a triangle is inverted (the caller rebuilds).
    """
    nt = simp.shape[0]
    for t in range(nt):
        a, b, c = simp[t, 0], simp[t, 1], simp[t, 2]
        if (points[b, 0] - points[a, 0]) * (points[c, 1] - points[a, 1]) - \
                (points[b, 1] - points[a, 1]) * (points[c, 0] - points[a, 0]) <= 0.0:
            return 1
    cap = 6 * nt + 16
    st_t = np.empty(cap, dtype=np.int64)
    st_k = np.empty(cap, dtype=np.int64)
    top = 0
    for t in range(nt):
        for k in range(3):
            if nbr[t, k] > t:
                st_t[top] = t
                st_k[top] = k
                top += 1
    flips = 0
    while top > 0:
        top -= 1
        t, k = st_t[top], st_k[top]
        u = nbr[t, k]
        if u < 0:
            continue
        a = simp[t, k]
        b = simp[t, (k + 1) % 3]
        c = simp[t, (k + 2) % 3]
        m = -1
        for q in range(3):
            if simp[u, q] != b and simp[u, q] != c:
                m = q
        if m < 0 or simp[u, (m + 1) % 3] != c:   # the two triangles do not share edge (b, c) as expected
            return 1
        d = simp[u, m]
        if _incircle(points, a, b, c, d) <= 0.0:
            continue
        n_ca = nbr[t, (k + 1) % 3]
        n_ab = nbr[t, (k + 2) % 3]
        n_bd = nbr[u, (m + 1) % 3]
        n_dc = nbr[u, (m + 2) % 3]
        simp[t, 0], simp[t, 1], simp[t, 2] = a, b, d
        nbr[t, 0], nbr[t, 1], nbr[t, 2] = n_bd, u, n_ab
        simp[u, 0], simp[u, 1], simp[u, 2] = a, d, c
        nbr[u, 0], nbr[u, 1], nbr[u, 2] = n_dc, n_ca, t
        if n_bd >= 0:
            for q in range(3):
                if nbr[n_bd, q] == u:
                    nbr[n_bd, q] = t
        if n_ca >= 0:
            for q in range(3):
                if nbr[n_ca, q] == t:
                    nbr[n_ca, q] = u
        flips += 1
        if flips > 50 * nt + 1000 or top + 4 > cap:
            return 1
        st_t[top], st_k[top] = t, 0
        st_t[top + 1], st_k[top + 1] = t, 2
        st_t[top + 2], st_k[top + 2] = u, 0
        st_t[top + 3], st_k[top + 3] = u, 1
        top += 4
    return 0


def _restrict(simp, nbr, area2, keep):
    """Keep the selected triangles (made CCW) and renumber their neighbours; dropped ones become -1."""
    new_index = np.full(len(simp), -1, dtype=np.int64)
    new_index[keep] = np.arange(int(keep.sum()))
    simp = simp[keep].copy()
    nbr = nbr[keep]
    nbr = np.where(nbr >= 0, new_index[np.maximum(nbr, 0)], -1)
    flip = area2[keep] < 0
    simp[flip] = simp[flip][:, [0, 2, 1]]
    nbr[flip] = nbr[flip][:, [0, 2, 1]]
    return np.ascontiguousarray(simp), np.ascontiguousarray(nbr)


def _circumcircles(points, simp):
    a, b, c = points[simp[:, 0]], points[simp[:, 1]], points[simp[:, 2]]
    bx, by = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]
    cx, cy = c[:, 0] - a[:, 0], c[:, 1] - a[:, 1]
    d = 2.0 * (bx * cy - by * cx)
    b2, c2 = bx * bx + by * by, cx * cx + cy * cy
    ux = (cy * b2 - by * c2) / d
    uy = (bx * c2 - cx * b2) / d
    centre = np.column_stack([a[:, 0] + ux, a[:, 1] + uy])
    return np.ascontiguousarray(centre), ux * ux + uy * uy


@njit(cache=True)
def _node_neighbours(n, simp):
    """One incident triangle per node, and the CSR list of each node's Delaunay neighbours."""
    node_tri = np.full(n, -1, dtype=np.int64)
    count = np.zeros(n + 1, dtype=np.int64)
    for t in range(simp.shape[0]):
        for k in range(3):
            node_tri[simp[t, k]] = t
            count[simp[t, k] + 1] += 2
    for i in range(n):
        count[i + 1] += count[i]
    cand = np.empty(count[n], dtype=np.int64)
    fill = count[:-1].copy()
    for t in range(simp.shape[0]):
        for k in range(3):
            v = simp[t, k]
            cand[fill[v]] = simp[t, (k + 1) % 3]
            cand[fill[v] + 1] = simp[t, (k + 2) % 3]
            fill[v] += 2
    offsets = np.zeros(n + 1, dtype=np.int64)
    out = np.empty(count[n], dtype=np.int64)
    m = 0
    for i in range(n):
        start = m
        for q in range(count[i], count[i + 1]):
            c = cand[q]
            dup = False
            for r in range(start, m):
                if out[r] == c:
                    dup = True
                    break
            if not dup:
                out[m] = c
                m += 1
        offsets[i + 1] = m
    return node_tri, offsets, out[:m].copy()


# --------------------------------------------------------------------------- Voronoi cells
@njit(cache=True, inline="always")
def _clip(ax, ay, al, n, nx, ny, c, label, bx, by, bl):
    """Keep the part of polygon a (edge k runs from vertex k to k + 1, label al[k]) with nx x + ny y <= c.

    A cut between convex pieces (INTERNAL) that lies on the clip line becomes an edge with the clip
    label: the bisector runs along the cut, and the neighbour is what lies across it.
    """
    m = 0
    on_line = 1e-10 * (nx * nx + ny * ny) + 1e-13 * abs(c)
    for k in range(n):
        k1 = k + 1 if k + 1 < n else 0
        x0, y0, x1, y1 = ax[k], ay[k], ax[k1], ay[k1]
        s0 = nx * x0 + ny * y0 - c
        s1 = nx * x1 + ny * y1 - c
        lk = al[k]
        if lk == INTERNAL and abs(s0) <= on_line and abs(s1) <= on_line:
            lk = label
        if s0 <= 0.0:
            bx[m], by[m], bl[m] = x0, y0, lk
            m += 1
            if s1 > 0.0:  # leaving: the rest of the way runs along the clip line
                t = s0 / (s0 - s1)
                bx[m], by[m], bl[m] = x0 + t * (x1 - x0), y0 + t * (y1 - y0), label
                m += 1
        elif s1 <= 0.0:   # entering: from the entry point the edge continues as edge k
            t = s0 / (s0 - s1)
            bx[m], by[m], bl[m] = x0 + t * (x1 - x0), y0 + t * (y1 - y0), lk
            m += 1
    return m


@njit(cache=True)
def _cell(i, points, nbr_offsets, nbrs, piece_xy, piece_lab, piece_nv, out_x, out_y, out_l, out_nv, tol_area,
          ax, ay, al, bx, by, bl):
    """The clipped Voronoi cell of node i: one convex polygon per domain piece it meets (a*, b* are scratch)."""
    xi, yi = points[i, 0], points[i, 1]
    npoly = 0
    for p in range(piece_nv.shape[0]):
        n = piece_nv[p]
        for k in range(n):
            ax[k], ay[k], al[k] = piece_xy[p, k, 0], piece_xy[p, k, 1], piece_lab[p, k]
        for q in range(nbr_offsets[i], nbr_offsets[i + 1]):
            j = nbrs[q]
            nx = points[j, 0] - xi
            ny = points[j, 1] - yi
            c = nx * 0.5 * (xi + points[j, 0]) + ny * 0.5 * (yi + points[j, 1])
            n = _clip(ax, ay, al, n, nx, ny, c, j, bx, by, bl)
            ax, bx = bx, ax
            ay, by = by, ay
            al, bl = bl, al
            if n < 3 or n > MAXV - 2:
                break
        if n < 3 or n > MAXV - 2:
            continue
        area = 0.0
        for k in range(n):
            k1 = k + 1 if k + 1 < n else 0
            area += ax[k] * ay[k1] - ax[k1] * ay[k]
        if 0.5 * area <= tol_area or npoly >= MAXSUB:
            continue
        for k in range(n):
            out_x[npoly, k], out_y[npoly, k], out_l[npoly, k] = ax[k], ay[k], al[k]
        out_nv[npoly] = n
        npoly += 1
    return npoly


@njit(cache=True, parallel=True)
def _cells_pass(points, nbr_offsets, nbrs, piece_xy, piece_lab, piece_nv, tol_area, fill, npoly, nvert,
                poly_start, vert_start, poly_owner, poly_vert, vx, vy, vl):
    """Count (fill False) or store (fill True) every cell; scratch arrays are allocated once per chunk."""
    n = points.shape[0]
    chunk = 64
    for c in prange((n + chunk - 1) // chunk):
        out_x = np.empty((MAXSUB, MAXV))
        out_y = np.empty((MAXSUB, MAXV))
        out_l = np.empty((MAXSUB, MAXV), dtype=np.int64)
        out_nv = np.empty(MAXSUB, dtype=np.int64)
        ax = np.empty(MAXV)
        ay = np.empty(MAXV)
        al = np.empty(MAXV, dtype=np.int64)
        bx = np.empty(MAXV)
        by = np.empty(MAXV)
        bl = np.empty(MAXV, dtype=np.int64)
        for i in range(c * chunk, min(n, (c + 1) * chunk)):
            k = _cell(i, points, nbr_offsets, nbrs, piece_xy, piece_lab, piece_nv, out_x, out_y, out_l, out_nv,
                      tol_area, ax, ay, al, bx, by, bl)
            if not fill:
                npoly[i] = k
                nvert[i] = out_nv[:k].sum()
                continue
            v = vert_start[i]
            for p in range(k):
                poly = poly_start[i] + p
                poly_owner[poly] = i
                poly_vert[poly] = v
                for q in range(out_nv[p]):
                    vx[v], vy[v], vl[v] = out_x[p, q], out_y[p, q], out_l[p, q]
                    v += 1


@njit(cache=True)
def _cells(points, nbr_offsets, nbrs, piece_xy, piece_lab, piece_nv, tol_area):
    """All cells in two passes (count, fill): flat polygons with their owner node."""
    n = points.shape[0]
    npoly = np.zeros(n, dtype=np.int64)
    nvert = np.zeros(n, dtype=np.int64)
    empty_i = np.empty(0, dtype=np.int64)
    empty_f = np.empty(0)
    _cells_pass(points, nbr_offsets, nbrs, piece_xy, piece_lab, piece_nv, tol_area, False, npoly, nvert,
                empty_i, empty_i, empty_i, empty_i, empty_f, empty_f, empty_i)
    poly_start = np.zeros(n + 1, dtype=np.int64)   # node -> its polygons
    vert_start = np.zeros(n + 1, dtype=np.int64)   # node -> its vertices
    for i in range(n):
        poly_start[i + 1] = poly_start[i] + npoly[i]
        vert_start[i + 1] = vert_start[i] + nvert[i]
    n_poly = poly_start[n]
    poly_owner = np.empty(n_poly, dtype=np.int64)
    poly_vert = np.empty(n_poly + 1, dtype=np.int64)   # polygon -> its vertices
    vx = np.empty(vert_start[n])
    vy = np.empty(vert_start[n])
    vl = np.empty(vert_start[n], dtype=np.int64)
    poly_vert[n_poly] = vert_start[n]
    _cells_pass(points, nbr_offsets, nbrs, piece_xy, piece_lab, piece_nv, tol_area, True, npoly, nvert,
                poly_start, vert_start, poly_owner, poly_vert, vx, vy, vl)
    return poly_start, poly_owner, poly_vert, vx, vy, vl


@dataclass
class VoronoiCells:
    """Clipped Voronoi cells as flat polygons; vertex k's label describes the edge from vertex k to k + 1."""
    poly_start: np.ndarray   # node i owns polygons poly_start[i] .. poly_start[i + 1] - 1
    poly_owner: np.ndarray
    poly_vert: np.ndarray    # polygon p has vertices poly_vert[p] .. poly_vert[p + 1] - 1
    x: np.ndarray
    y: np.ndarray
    label: np.ndarray
    area: np.ndarray         # (N,) cell areas

    def polygons(self, node: int):
        out = []
        for p in range(self.poly_start[node], self.poly_start[node + 1]):
            s, e = self.poly_vert[p], self.poly_vert[p + 1]
            out.append((np.column_stack([self.x[s:e], self.y[s:e]]), self.label[s:e]))
        return out


def pieces_arrays(pieces):
    """Convex pieces packed for the compiled clipper."""
    nv = np.array([len(p) for p, _ in pieces], dtype=np.int64)
    xy = np.zeros((len(pieces), MAXV, 2))
    lab = np.zeros((len(pieces), MAXV), dtype=np.int64)
    for k, (pts, labels) in enumerate(pieces):
        xy[k, :len(pts)] = pts
        lab[k, :len(pts)] = labels
    return xy, lab, nv


def voronoi_cells(tri: Triangulation, pieces_packed, spacing: float) -> VoronoiCells:
    xy, lab, nv = pieces_packed
    poly_start, owner, poly_vert, vx, vy, vl = _cells(tri.points, tri.nbr_offsets, tri.nbrs, xy, lab, nv,
                                                      1e-14 * spacing * spacing)
    area = _areas(poly_start, poly_vert, vx, vy)
    return VoronoiCells(poly_start, owner, poly_vert, vx, vy, vl, area)


@njit(cache=True)
def _areas(poly_start, poly_vert, x, y):
    n = poly_start.shape[0] - 1
    area = np.zeros(n)
    for i in range(n):
        a = 0.0
        for p in range(poly_start[i], poly_start[i + 1]):
            s, e = poly_vert[p], poly_vert[p + 1]
            for k in range(s, e):
                k1 = k + 1 if k + 1 < e else s
                a += x[k] * y[k1] - x[k1] * y[k]
        area[i] = 0.5 * a
    return area
