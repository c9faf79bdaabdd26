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

import math
from dataclasses import dataclass

import numpy as np
from ..compiled import njit, prange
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
    points: np.ndarray           # (N, 2) nodes (the triangulation's own copy)
    simplices: np.ndarray        # (T, 3) kept triangles, counter-clockwise
    neighbors: np.ndarray        # (T, 3) triangle across the edge opposite vertex k, -1 at the boundary
    circumcentre: np.ndarray     # (T, 2)
    radius2: np.ndarray          # (T,) squared circumradius
    node_tri: np.ndarray         # one kept triangle incident to each node (-1 if none)
    nbr_offsets: np.ndarray      # CSR of the Delaunay neighbours of each node
    nbrs: np.ndarray
    hull_simplices: np.ndarray   # the whole Delaunay triangulation of the nodes' convex hull (the kept
    hull_neighbors: np.ndarray   # triangles themselves in a convex domain): what the next repair moves

    @property
    def n(self) -> int:
        return len(self.points)


def triangulate(points: np.ndarray, domain: Domain, convex: bool) -> Triangulation:
    """Qhull Delaunay of the nodes, restricted to the domain when it is not convex."""
    points = np.array(points, dtype=float, order="C")   # its own copy: the next repair starts from these
    tri = Delaunay(points, qhull_options="Qbb Qc Qz Qt")
    simp = tri.simplices.astype(np.int64)
    nbr = tri.neighbors.astype(np.int64)
    p0, p1, p2 = points[simp[:, 0]], points[simp[:, 1]], points[simp[:, 2]]
    area2 = (p1[:, 0] - p0[:, 0]) * (p2[:, 1] - p0[:, 1]) - (p1[:, 1] - p0[:, 1]) * (p2[:, 0] - p0[:, 0])
    scale = float(np.max(np.ptp(points, axis=0))) ** 2
    keep = np.abs(area2) > 1e-13 * scale / max(len(points), 1)
    simp, nbr = _restrict(simp, nbr, area2, keep)
    return restricted_triangulation(points, simp, nbr, domain, convex)


def restricted_triangulation(points, hull_simp, hull_nbr, domain: Domain,
                             convex: bool) -> Triangulation:
    """The triangulation of the hull restricted to the domain: in a non-convex domain the triangles whose
    centroid lies outside are dropped (nodes do not neighbour across a re-entrant corner)."""
    simp, nbr = hull_simp, hull_nbr
    if not convex:
        centroid = (points[simp[:, 0]] + points[simp[:, 1]] + points[simp[:, 2]]) / 3.0
        inside = points_in_polygon(np.ascontiguousarray(centroid), domain.vertices)
        simp, nbr = _restrict(simp, nbr, np.ones(len(simp)), inside)
    centre, r2 = circumcircles(points, simp)
    node_tri, offsets, nbrs = _node_neighbours(len(points), simp)
    return Triangulation(points, simp, nbr, centre, r2, node_tri, offsets, nbrs, hull_simp, hull_nbr)


def update(tri: Triangulation, points: np.ndarray, domain: Domain, convex: bool) -> tuple[Triangulation, bool]:
    """The Delaunay triangulation of the moved nodes, repaired from `tri` (Delaunay at tri.points).

    The repair is kinetic: the nodes travel from tri.points to `points` along straight lines and the
    events on the way are handled in the order they happen, so the triangulation of the nodes' convex
    hull stays valid all the way (a triangle about to invert is flipped away at that instant, a node
    crossing the hull or moving inside it changes the hull, two nodes meeting on a wall pass each
    other); Lawson flips then make it Delaunay at the end, and it is restricted to the domain as
    Qhull's would be. Qhull rebuilds only when that fails (round-off at a degenerate event: more
    than three nodes in line at one instant). Returns (triangulation, rebuilt).
    """
    points = np.array(points, dtype=float, order="C")   # its own copy: the next repair starts from these
    status, simp, nbr = _kinetic_repair(tri.points, points, tri.hull_simplices, tri.hull_neighbors)
    if status == 0:
        return restricted_triangulation(points, simp, nbr, domain, convex), False
    return triangulate(points, domain, convex), True


def change_nodes(tri: Triangulation, keep: np.ndarray, new_points: np.ndarray, domain: Domain,
                 convex: bool) -> tuple[Triangulation, bool]:
    """The Delaunay triangulation after the nodes outside the mask `keep` are dropped and `new_points`
    appended (they come after the kept ones, which keep their order): open edges' buffer rows.

    Each dropped node is taken out and the hole it leaves re-triangulated (ear clipping; on the hull,
    the pockets between its neighbours and the new hull), each new node is joined to the hull edges
    it sees (or splits the triangle it falls in), and Lawson flips restore the Delaunay property.
    Qhull rebuilds only when a step fails. Returns (triangulation, rebuilt).
    """
    keep = np.asarray(keep, dtype=bool)
    new_points = np.ascontiguousarray(new_points, dtype=float).reshape(-1, 2)
    points = np.ascontiguousarray(np.concatenate([tri.points[keep], new_points]))
    if len(keep) == 0 or not np.any(keep):
        return triangulate(points, domain, convex), True
    work = np.ascontiguousarray(np.concatenate([tri.points, new_points]))   # old numbering, new nodes after
    renumber = np.concatenate([np.cumsum(keep) - 1, np.count_nonzero(keep) + np.arange(len(new_points))])
    status, simp, nbr = _change_nodes(work, tri.hull_simplices, tri.hull_neighbors,
                                      np.nonzero(~keep)[0], len(keep), renumber)
    if status == 0 and _flip_to_delaunay(points, simp, nbr) == 0:
        return restricted_triangulation(points, simp, nbr, domain, convex), False
    return triangulate(points, domain, convex), True


@njit(cache=True)
def _change_nodes(points, hull_simp, hull_nbr, dropped, n_old, renumber):
    """change_nodes' work on the hull triangulation: (status, simplices, neighbours), status 0 on success."""
    cap = hull_simp.shape[0] + 4 * (points.shape[0] - n_old) + 8 * int(np.sqrt(points.shape[0])) + 64
    simp = np.full((cap, 3), -1, dtype=np.int64)
    nbr = np.full((cap, 3), -1, dtype=np.int64)
    simp[:hull_simp.shape[0]] = hull_simp
    nbr[:hull_simp.shape[0]] = hull_nbr
    nt = hull_simp.shape[0]
    alive = np.zeros(cap, dtype=np.bool_)
    alive[:nt] = True
    node_tri = np.full(points.shape[0], -1, dtype=np.int64)
    for t in range(nt):
        for k in range(3):
            node_tri[simp[t, k]] = t
    fail = np.empty((0, 3), dtype=np.int64)
    for v in dropped:
        nt = _remove_node(points, simp, nbr, alive, node_tri, nt, v)
        if nt < 0:
            return 1, fail, fail
    for v in range(n_old, points.shape[0]):
        nt = _insert_node(points, simp, nbr, alive, node_tri, nt, v)
        if nt < 0:
            return 1, fail, fail
    out_simp, out_nbr = _compact_triangles(simp, nbr, alive, nt, renumber)   # and their nodes renumbered
    return 0, out_simp, out_nbr


@njit(cache=True)
def _compact_triangles(simp, nbr, alive, nt, renumber):
    """The live triangles among the first `nt`, numbered anew, their nodes mapped through `renumber`."""
    new_index = np.full(nt, -1, dtype=np.int64)
    m = 0
    for t in range(nt):
        if alive[t]:
            new_index[t] = m
            m += 1
    out_simp = np.empty((m, 3), dtype=np.int64)
    out_nbr = np.empty((m, 3), dtype=np.int64)
    for t in range(nt):
        if alive[t]:
            for k in range(3):
                out_simp[new_index[t], k] = renumber[simp[t, k]]
                out_nbr[new_index[t], k] = new_index[nbr[t, k]] if nbr[t, k] >= 0 else -1
    return out_simp, out_nbr


@njit(cache=True, inline="always")
def _orient(points, a, b, c):
    return (points[b, 0] - points[a, 0]) * (points[c, 1] - points[a, 1]) - \
        (points[b, 1] - points[a, 1]) * (points[c, 0] - points[a, 0])


@njit(cache=True, inline="always")
def _point_back(simp, nbr, outer, a, b, t):
    """Triangle `outer` (if any) sharing edge (a, b): its neighbour across that edge becomes t."""
    if outer < 0:
        return
    for q in range(3):
        if simp[outer, q] != a and simp[outer, q] != b:
            nbr[outer, q] = t


@njit(cache=True)
def _remove_node(points, simp, nbr, alive, node_tri, nt, v):
    """Take node v out of the triangulation; returns the triangle count (slots used), -1 on failure."""
    t0 = node_tri[v]
    if t0 < 0 or not alive[t0] or (simp[t0, 0] != v and simp[t0, 1] != v and simp[t0, 2] != v):
        t0 = -1
        for t in range(nt):
            if alive[t] and (simp[t, 0] == v or simp[t, 1] == v or simp[t, 2] == v):
                t0 = t
                break
        if t0 < 0:
            return -1
    # clockwise to the first triangle (on the hull: the one whose clockwise side is open)
    t, on_hull = t0, False
    for _ in range(1000):
        i = _local(simp, t, v)
        before = nbr[t, (i + 2) % 3]
        if before < 0:
            on_hull = True
            break
        t = before
        if t == t0:
            break
    # counter-clockwise round v: the star's triangles, its link (the neighbours) and what lies beyond
    star = np.empty(64, dtype=np.int64)
    link = np.empty(65, dtype=np.int64)
    beyond = np.empty(64, dtype=np.int64)
    k = 0
    start = t
    while True:
        if k >= 64:
            return -1
        i = _local(simp, t, v)
        star[k] = t
        link[k] = simp[t, (i + 1) % 3]
        link[k + 1] = simp[t, (i + 2) % 3]
        beyond[k] = nbr[t, i]
        k += 1
        t = nbr[t, (i + 1) % 3]
        if t < 0 or t == start:
            break
    for q in range(k):
        alive[star[q]] = False
    free = star[:k].copy()          # slots the new triangles reuse
    n_free = k
    if not on_hull:
        return _fill_polygon(points, simp, nbr, alive, node_tri, nt, link[:k].copy(), beyond[:k].copy(), False,
                             free, n_free)
    # on the hull: the new hull from link[0] to link[k] is the convex chain of the link (seen from v);
    # between consecutive chain nodes the link dips in, and each dip (pocket) is filled
    chain = np.empty(k + 1, dtype=np.int64)
    n_chain = 0
    for j in range(k + 1):
        while n_chain >= 2 and _orient(points, link[chain[n_chain - 2]], link[chain[n_chain - 1]], link[j]) > 0.0:
            n_chain -= 1
        chain[n_chain] = j
        n_chain += 1
    for c in range(n_chain - 1):
        a, b = chain[c], chain[c + 1]
        if b == a + 1:      # a link edge on the new hull: open beyond
            _point_back(simp, nbr, beyond[a], link[a], link[b], -1)
            continue
        nt = _fill_polygon(points, simp, nbr, alive, node_tri, nt, link[a:b + 1].copy(), beyond[a:b].copy(), True,
                           free, n_free)
        if nt < 0:
            return -1
        still = 0
        for q in range(n_free):
            if not alive[free[q]]:
                free[still] = free[q]
                still += 1
        n_free = still
    return nt


@njit(cache=True, inline="always")
def _local(simp, t, v):
    if simp[t, 0] == v:
        return 0
    if simp[t, 1] == v:
        return 1
    return 2


@njit(cache=True)
def _fill_polygon(points, simp, nbr, alive, node_tri, nt, ring, across, open_closing, free, n_free):
    """Triangulate the counter-clockwise polygon `ring` by ear clipping. Edge j runs from ring[j] to
    ring[j + 1]; across[j] is the triangle beyond it. With open_closing the last edge (back to ring[0])
    has nothing beyond (the hull) and `across` lacks it. New triangles take the slots in `free` first.
    Returns the triangle count, -1 on failure."""
    m = ring.shape[0]
    edge_across = np.empty(m, dtype=np.int64)
    for j in range(m):
        edge_across[j] = across[j] if j < across.shape[0] else -1
    if open_closing:
        edge_across[m - 1] = -1
    nxt = np.empty(m, dtype=np.int64)
    prv = np.empty(m, dtype=np.int64)
    for j in range(m):
        nxt[j] = (j + 1) % m
        prv[j] = (j - 1) % m
    left = m
    j = 0
    used_free = 0
    while left >= 3:
        found = False
        for _ in range(left):
            p, q = prv[j], nxt[j]
            a, b, c = ring[p], ring[j], ring[q]
            ok = _orient(points, a, b, c) > 0.0
            if ok and left > 3:
                r = nxt[q]
                while r != p:
                    x = ring[r]
                    if _orient(points, a, b, x) >= 0.0 and _orient(points, b, c, x) >= 0.0 and \
                            _orient(points, c, a, x) >= 0.0:
                        ok = False     # another corner inside or on the ear
                        break
                    r = nxt[r]
            if ok:
                found = True
                break
            j = nxt[j]
        if not found:
            return -1
        if used_free < n_free:
            t = free[used_free]
            used_free += 1
        else:
            if nt >= simp.shape[0]:
                return -1
            t = nt
            nt += 1
        alive[t] = True
        simp[t, 0], simp[t, 1], simp[t, 2] = a, b, c
        nbr[t, 0] = edge_across[j]       # opposite a: edge (b, c)
        nbr[t, 2] = edge_across[p]       # opposite c: edge (a, b)
        nbr[t, 1] = edge_across[q] if left == 3 else -1   # opposite b: edge (c, a), the new diagonal
        _point_back(simp, nbr, edge_across[j], b, c, t)
        _point_back(simp, nbr, edge_across[p], a, b, t)
        if left == 3:
            _point_back(simp, nbr, edge_across[q], c, a, t)
        for v in (a, b, c):
            node_tri[v] = t
        edge_across[p] = t               # the polygon edge (a, c) now has t beyond it
        nxt[p] = q
        prv[q] = p
        left -= 1
        j = q
        if left == 2:
            break
    return nt


@njit(cache=True)
def _split_edge(points, simp, nbr, alive, node_tri, nt, v, t, k):
    """Node v on the edge of triangle t opposite its vertex k: t and the triangle beyond (if any) each
    become two. Returns the triangle count, -1 when out of room."""
    if nt + 2 > simp.shape[0]:
        return -1
    a, b, c = simp[t, k], simp[t, (k + 1) % 3], simp[t, (k + 2) % 3]
    n_ca, n_ab = nbr[t, (k + 1) % 3], nbr[t, (k + 2) % 3]
    u = nbr[t, k]
    t2 = nt
    nt += 1
    alive[t2] = True
    simp[t, 0], simp[t, 1], simp[t, 2] = a, b, v          # opposite a: (b, v); b: (v, a); v: (a, b)
    simp[t2, 0], simp[t2, 1], simp[t2, 2] = a, v, c       # opposite a: (v, c); v: (c, a); c: (a, v)
    nbr[t, 1], nbr[t, 2] = t2, n_ab
    nbr[t2, 1], nbr[t2, 2] = n_ca, t
    _point_back(simp, nbr, n_ca, c, a, t2)
    if u < 0:
        nbr[t, 0], nbr[t2, 0] = -1, -1
    else:
        m = 0
        for q in range(3):
            if simp[u, q] != b and simp[u, q] != c:
                m = q
        d = simp[u, m]
        n_bd, n_dc = nbr[u, (m + 1) % 3], nbr[u, (m + 2) % 3]   # u = (d, c, b)
        u2 = nt
        nt += 1
        alive[u2] = True
        simp[u, 0], simp[u, 1], simp[u, 2] = d, c, v      # opposite d: (c, v); c: (v, d); v: (d, c)
        simp[u2, 0], simp[u2, 1], simp[u2, 2] = d, v, b   # opposite d: (v, b); v: (b, d); b: (d, v)
        nbr[u, 0], nbr[u, 1], nbr[u, 2] = t2, u2, n_dc
        nbr[u2, 0], nbr[u2, 1], nbr[u2, 2] = t, n_bd, u
        nbr[t, 0], nbr[t2, 0] = u2, u
        _point_back(simp, nbr, n_bd, b, d, u2)
    node_tri[v] = t
    return nt


@njit(cache=True)
def _insert_node(points, simp, nbr, alive, node_tri, nt, v):
    """Put node v into the triangulation: joined to the hull edges it sees when outside, else splitting the
    triangle it falls in (or, on an edge, the two beside it: a split node halfway along a Delaunay edge);
    returns the triangle count, -1 on failure (on a node, or round-off at the hull: Qhull decides)."""
    px, py = points[v, 0], points[v, 1]
    inside, on_edge = -1, -1
    for t in range(nt):
        if not alive[t]:
            continue
        n_near, n_in, near_k = 0, 0, -1
        for k in range(3):
            b, c = simp[t, (k + 1) % 3], simp[t, (k + 2) % 3]
            o = _orient(points, b, c, v)
            tol = 1e-10 * ((points[c, 0] - points[b, 0]) ** 2 + (points[c, 1] - points[b, 1]) ** 2)
            if o > tol:
                n_in += 1
            elif o >= -tol:
                n_near += 1
                near_k = k
        if n_in == 3:
            inside = t
            break
        if n_in == 2 and n_near == 1 and on_edge < 0:
            on_edge, edge_k = t, near_k
    if inside < 0 and on_edge >= 0:
        return _split_edge(points, simp, nbr, alive, node_tri, nt, v, on_edge, edge_k)
    if inside >= 0:
        if nt + 2 > simp.shape[0]:
            return -1
        t = inside
        a, b, c = simp[t, 0], simp[t, 1], simp[t, 2]
        n_bc, n_ca, n_ab = nbr[t, 0], nbr[t, 1], nbr[t, 2]
        t1, t2 = nt, nt + 1
        simp[t, 0], simp[t, 1], simp[t, 2] = a, b, v
        nbr[t, 0], nbr[t, 1], nbr[t, 2] = t1, t2, n_ab
        simp[t1, 0], simp[t1, 1], simp[t1, 2] = b, c, v
        nbr[t1, 0], nbr[t1, 1], nbr[t1, 2] = t2, t, n_bc
        simp[t2, 0], simp[t2, 1], simp[t2, 2] = c, a, v
        nbr[t2, 0], nbr[t2, 1], nbr[t2, 2] = t, t1, n_ca
        alive[t1] = alive[t2] = True
        _point_back(simp, nbr, n_bc, b, c, t1)
        _point_back(simp, nbr, n_ca, c, a, t2)
        node_tri[v] = t
        return nt + 2
    # outside: a triangle (c, b, v) on every hull edge (b, c) that v sees
    first = nt
    for t in range(first):
        if not alive[t]:
            continue
        for k in range(3):
            if nbr[t, k] >= 0:
                continue
            b, c = simp[t, (k + 1) % 3], simp[t, (k + 2) % 3]
            if _orient(points, b, c, v) < 0.0:
                if nt >= simp.shape[0]:
                    return -1
                simp[nt, 0], simp[nt, 1], simp[nt, 2] = c, b, v
                nbr[nt, 0], nbr[nt, 1], nbr[nt, 2] = -1, -1, t   # opposite c: (b, v); opposite b: (v, c)
                nbr[t, k] = nt
                alive[nt] = True
                nt += 1
    if nt == first:
        return -1
    # the new triangles share their edges to v pairwise; the two ends stay open (the new hull)
    for s in range(first, nt):
        for r in range(s + 1, nt):
            if simp[s, 0] == simp[r, 1]:      # s = (c, b, v), r = (c', b', v) with b' = c: edge (c, v)
                nbr[s, 1], nbr[r, 0] = r, s
            elif simp[s, 1] == simp[r, 0]:    # b = c': edge (b, v)
                nbr[s, 0], nbr[r, 1] = r, s
    open_ends = 0
    for s in range(first, nt):
        open_ends += (nbr[s, 0] < 0) + (nbr[s, 1] < 0)
    if open_ends != 2:         # the hull edges v sees are not one chain: round-off, let Qhull decide
        return -1
    node_tri[v] = first
    return nt


MAX_EVENTS = 1000        # events handled in one repair (plus four per triangle) before Qhull takes over


@njit(cache=True)
def _kinetic_repair(start, end, hull_simp, hull_nbr):
    """Make the triangulation of the nodes' convex hull hull_simp/hull_nbr (valid and Delaunay at `start`)
    the Delaunay triangulation of `end`: (status, simplices, neighbours), status 0 on success, else the
    reason it failed (the caller rebuilds): 2 the hull would close up, 3 two nodes meeting again at once,
    4 a node leaving the hull from a corner, 5 inconsistent neighbours, 6 more than three nodes in line
    at one instant, 7 too many events, 8 inverted at the end, 9 the hull not convex at the end.

    The nodes move as start + u (end - start), u from 0 to 1. Lawson flips need a valid (nowhere
    inverted) triangulation of the convex hull to start from, so the events on the way are handled
    in the order they happen:
    - a triangle goes flat: its middle node lies on the opposite edge; flipping that edge replaces it
      and its neighbour by two triangles of non-zero area; if that edge is on the hull, the node
      leaves through it and the flat triangle is dropped;
    - a node on the hull goes flat between its hull neighbours (it moves inside): the flat triangle
      of the three is added and the hull passes by it;
    - two nodes meet (sliding along one wall): they swap places.
    """
    n = start.shape[0]
    nt = hull_simp.shape[0]
    cap = nt + 64 + nt // 4
    simp = np.full((cap, 3), -1, dtype=np.int64)
    nbr = np.full((cap, 3), -1, dtype=np.int64)
    simp[:nt] = hull_simp
    nbr[:nt] = hull_nbr
    alive = np.zeros(cap, dtype=np.bool_)
    alive[:nt] = True
    fail = np.empty((0, 3), dtype=np.int64)
    when = np.full(cap, np.inf)        # parameter of each triangle's next inversion (inf: none before 1)
    pending = np.empty(64, dtype=np.int64)   # triangles with an inversion before u = 1 (some stale)
    n_pending = 0
    for t in range(nt):
        when[t] = _inversion_time(start, end, simp, t, 0.0)
        if when[t] <= 1.0:
            pending, n_pending = _push(pending, n_pending, t)
    # the hull, counter-clockwise: next and previous node, the triangle on the edge to the next
    hull_next = np.full(n, -1, dtype=np.int64)
    hull_prev = np.full(n, -1, dtype=np.int64)
    hull_edge = np.full(n, -1, dtype=np.int64)
    corner_when = np.full(n, np.inf)   # parameter at which each hull node goes flat (moves inside)
    corners = np.empty(64, dtype=np.int64)
    n_corners = 0
    _link_hull(simp, nbr, alive, nt, hull_next, hull_prev, hull_edge)
    for v in range(n):
        if hull_next[v] >= 0:
            corner_when[v] = _corner_time(start, end, hull_prev[v], v, hull_next[v], 0.0)
            if corner_when[v] <= 1.0:
                corners, n_corners = _push(corners, n_corners, v)
    last_a, last_b, last_u = -1, -1, -1.0
    for _ in range(MAX_EVENTS + 4 * nt):
        # the earliest pending event (the lists are short: events are few)
        first, t, keep = np.inf, -1, 0
        for q in range(n_pending):
            c = pending[q]
            if alive[c] and when[c] <= 1.0:
                pending[keep] = c
                keep += 1
                if when[c] < first:
                    first, t = when[c], c
        n_pending = keep
        first_corner, v, keep = np.inf, -1, 0
        for q in range(n_corners):
            c = corners[q]
            if corner_when[c] <= 1.0:
                corners[keep] = c
                keep += 1
                if corner_when[c] < first_corner:
                    first_corner, v = corner_when[c], c
        n_corners = keep
        if t < 0 and v < 0:
            break
        meet_a = meet_b = -1
        if v >= 0 and first_corner < first:
            u = first_corner
            a, b = hull_prev[v], hull_next[v]
            meet_a, meet_b = _meeting_pair(start, end, a, v, b, u)
            if meet_a >= 0:
                pass           # v goes flat because it meets a hull neighbour: they pass each other
            elif hull_edge[a] == hull_edge[v]:
                # v's only triangle (a, v, b) goes flat with it: flip its edge (a, b) first (as its own
                # event would, at the same instant), then v's corner event follows
                first, t = first_corner, hull_edge[v]
            else:
                # hull node v moves inside: the flat triangle (a, b, v) closes the hull past it
                if a == b or hull_next[b] == a or nt >= cap or not _between(start, end, a, v, b, u):
                    return 2, fail, fail
                ta, tv = hull_edge[a], hull_edge[v]
                t = nt
                nt += 1
                alive[t] = True
                simp[t, 0], simp[t, 1], simp[t, 2] = a, b, v
                nbr[t, 0], nbr[t, 1], nbr[t, 2] = tv, ta, -1
                _point_back(simp, nbr, ta, a, v, t)
                _point_back(simp, nbr, tv, v, b, t)
                hull_next[a], hull_prev[b], hull_edge[a] = b, a, t
                hull_next[v], hull_prev[v], hull_edge[v] = -1, -1, -1
                corner_when[v] = np.inf
                when[t] = _inversion_time(start, end, simp, t, u)
                if when[t] <= 1.0:
                    pending, n_pending = _push(pending, n_pending, t)
                for c in (a, b):
                    corner_when[c] = _corner_time(start, end, hull_prev[c], c, hull_next[c], u)
                    if corner_when[c] <= 1.0:
                        corners, n_corners = _push(corners, n_corners, c)
                continue
        if meet_a < 0:
            u = first
            meet_a, meet_b = _meeting_nodes(start, end, simp, t, u)
        if meet_a >= 0:
            # two nodes meet (sliding along one wall): at that instant they share one position, so
            # exchanging them in every triangle changes no shape, and past it their order is right
            a, b = meet_a, meet_b
            if (a == last_b and b == last_a or a == last_a and b == last_b) and u <= last_u + 1e-12:
                return 3, fail, fail   # the same pair again at once: round-off, let Qhull decide
            last_a, last_b, last_u = a, b, u
            for q in range(nt):
                if not alive[q]:
                    continue
                touched = False
                for k in range(3):
                    if simp[q, k] == a:
                        simp[q, k] = b
                        touched = True
                    elif simp[q, k] == b:
                        simp[q, k] = a
                        touched = True
                if touched:
                    when[q] = _inversion_time(start, end, simp, q, u)
                    if when[q] <= 1.0:
                        pending, n_pending = _push(pending, n_pending, q)
            _link_hull(simp, nbr, alive, nt, hull_next, hull_prev, hull_edge)
            n_corners = 0
            for c in range(n):
                corner_when[c] = np.inf
                if hull_next[c] >= 0:
                    corner_when[c] = _corner_time(start, end, hull_prev[c], c, hull_next[c], u)
                    if corner_when[c] <= 1.0:
                        corners, n_corners = _push(corners, n_corners, c)
            continue
        k = _middle_vertex(start, end, simp, t, u)
        other = nbr[t, k]
        if other < 0:
            # the middle node leaves the hull through its edge (a, b): the flat triangle goes
            c, a, b = simp[t, k], simp[t, (k + 1) % 3], simp[t, (k + 2) % 3]
            n_bc, n_ca = nbr[t, (k + 1) % 3], nbr[t, (k + 2) % 3]
            if n_bc < 0 or n_ca < 0 or hull_next[c] >= 0 or hull_next[a] != b:
                return 4, fail, fail
            alive[t] = False
            _point_back(simp, nbr, n_bc, b, c, -1)
            _point_back(simp, nbr, n_ca, c, a, -1)
            hull_next[a], hull_prev[c], hull_edge[a] = c, a, n_ca
            hull_next[c], hull_prev[b], hull_edge[c] = b, c, n_bc
            for q in (a, c, b):
                corner_when[q] = _corner_time(start, end, hull_prev[q], q, hull_next[q], u)
                if corner_when[q] <= 1.0:
                    corners, n_corners = _push(corners, n_corners, q)
            continue
        m = _opposite(simp, t, k, other)
        if m < 0:
            return 5, fail, fail
        _flip(simp, nbr, t, k, other, m)
        if not (_area_at(start, end, simp, t, u) > 0.0 and _area_at(start, end, simp, other, u) > 0.0):
            return 6, fail, fail   # a degenerate event (more than three nodes in line): let Qhull decide
        for q in (t, other):
            for j in range(3):     # a hull edge of the pair may have changed triangle
                if nbr[q, j] < 0:
                    hull_edge[simp[q, (j + 1) % 3]] = q
            when[q] = _inversion_time(start, end, simp, q, u)
            if when[q] <= 1.0:
                pending, n_pending = _push(pending, n_pending, q)
    else:
        return 7, fail, fail
    out_simp, out_nbr = _compact_triangles(simp, nbr, alive, nt, np.arange(end.shape[0]))
    if _flip_to_delaunay(end, out_simp, out_nbr) != 0:
        return 8, fail, fail
    # the hull at the end must be convex (a node that went flat unnoticed would leave a notch)
    for v in range(n):
        if hull_next[v] >= 0 and _reflex_at_end(end, hull_prev[v], v, hull_next[v]):
            return 9, fail, fail
    return 0, out_simp, out_nbr


@njit(cache=True)
def _link_hull(simp, nbr, alive, nt, hull_next, hull_prev, hull_edge):
    """The hull's nodes counter-clockwise: each hull edge (b, c) of a triangle (with nothing beyond) runs
    from b to c, with the triangle on its left."""
    hull_next[:] = -1
    hull_prev[:] = -1
    hull_edge[:] = -1
    for t in range(nt):
        if not alive[t]:
            continue
        for k in range(3):
            if nbr[t, k] < 0:
                b, c = simp[t, (k + 1) % 3], simp[t, (k + 2) % 3]
                hull_next[b], hull_prev[c], hull_edge[b] = c, b, t


@njit(cache=True, inline="always")
def _orientation_poly(start, end, a, b, c):
    """Twice the signed area of (a, b, c) on the way, q2 u^2 + q1 u + q0: (q2, q1, q0)."""
    e1x, e1y = start[b, 0] - start[a, 0], start[b, 1] - start[a, 1]
    e2x, e2y = start[c, 0] - start[a, 0], start[c, 1] - start[a, 1]
    da_x, da_y = end[a, 0] - start[a, 0], end[a, 1] - start[a, 1]
    f1x, f1y = end[b, 0] - start[b, 0] - da_x, end[b, 1] - start[b, 1] - da_y
    f2x, f2y = end[c, 0] - start[c, 0] - da_x, end[c, 1] - start[c, 1] - da_y
    q0 = e1x * e2y - e1y * e2x
    q1 = e1x * f2y - e1y * f2x + f1x * e2y - f1y * e2x
    q2 = f1x * f2y - f1y * f2x
    return q2, q1, q0


@njit(cache=True, inline="always")
def _falling_root(q2, q1, q0, s):
    """The first root in (s, 1] of q2 u^2 + q1 u + q0 where it falls through zero (inf if none)."""
    if q1 >= 0.0 and q1 + 2.0 * q2 >= 0.0:
        return np.inf      # it never decreases on the way (the common case, no square root)
    scale = abs(q0) + abs(q1) + abs(q2)
    if abs(q2) <= 1e-14 * scale:
        if q1 >= 0.0:
            return np.inf
        r = -q0 / q1
        return r if s < r <= 1.0 else np.inf
    disc = q1 * q1 - 4.0 * q2 * q0
    if disc <= 0.0:
        return np.inf
    q = -0.5 * (q1 + np.sqrt(disc)) if q1 >= 0.0 else -0.5 * (q1 - np.sqrt(disc))
    best = np.inf
    for r in (q / q2, q0 / q):
        # falling roots only: a triangle made at s may sit at zero area there and open after it
        if s < r <= 1.0 and 2.0 * q2 * r + q1 < 0.0 and r < best:
            best = r
    return best


@njit(cache=True)
def _inversion_time(start, end, simp, t, s):
    """The first parameter in (s, 1] at which triangle t's signed area falls through zero (inf if none)."""
    q2, q1, q0 = _orientation_poly(start, end, simp[t, 0], simp[t, 1], simp[t, 2])
    return _falling_root(q2, q1, q0, s)


@njit(cache=True, inline="always")
def _reflex_at_end(end, a, v, b):
    """Hull node v between a and b turns inwards at the end, beyond round-off."""
    turn = (end[v, 0] - end[a, 0]) * (end[b, 1] - end[a, 1]) - (end[v, 1] - end[a, 1]) * (end[b, 0] - end[a, 0])
    return turn < -1e-12 * _reach2(end, a, v, b)


@njit(cache=True)
def _corner_time(start, end, a, v, b, s):
    """The first parameter in (s, 1] at which hull node v goes flat between its hull neighbours a and b,
    turning inwards (inf if it does not). Nodes in line at both ends (sliding along one straight wall)
    have no such event: their round-off is no turn."""
    if a < 0 or b < 0:
        return np.inf
    q2, q1, q0 = _orientation_poly(start, end, a, v, b)
    if abs(q0) <= 1e-12 * _reach2(start, a, v, b) and abs(q0 + q1 + q2) <= 1e-12 * _reach2(end, a, v, b):
        return np.inf
    return _falling_root(q2, q1, q0, s)


@njit(cache=True, inline="always")
def _reach2(points, a, v, b):
    return (points[v, 0] - points[a, 0]) ** 2 + (points[v, 1] - points[a, 1]) ** 2 + \
        (points[b, 0] - points[v, 0]) ** 2 + (points[b, 1] - points[v, 1]) ** 2


@njit(cache=True, inline="always")
def _push(stack, n, value):
    if n == stack.shape[0]:
        grown = np.empty(2 * n, dtype=np.int64)
        grown[:n] = stack
        stack = grown
    stack[n] = value
    return stack, n + 1


@njit(cache=True, inline="always")
def _at(start, end, v, u):
    return start[v, 0] + u * (end[v, 0] - start[v, 0]), start[v, 1] + u * (end[v, 1] - start[v, 1])


@njit(cache=True)
def _area_at(start, end, simp, t, u):
    """Twice the signed area of triangle t at parameter u."""
    ax, ay = _at(start, end, simp[t, 0], u)
    bx, by = _at(start, end, simp[t, 1], u)
    cx, cy = _at(start, end, simp[t, 2], u)
    return (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)


@njit(cache=True)
def _meeting_pair(start, end, a, v, b, u):
    """(v, a) or (v, b) when hull node v meets that neighbour at parameter u, else (-1, -1)."""
    vx, vy = _at(start, end, v, u)
    ax, ay = _at(start, end, a, u)
    bx, by = _at(start, end, b, u)
    reach2 = (ax - bx) ** 2 + (ay - by) ** 2
    if (vx - ax) ** 2 + (vy - ay) ** 2 <= 1e-12 * reach2:
        return v, a
    if (vx - bx) ** 2 + (vy - by) ** 2 <= 1e-12 * reach2:
        return v, b
    return -1, -1


@njit(cache=True)
def _between(start, end, a, v, b, u):
    """Node v lies between a and b along their line at parameter u."""
    vx, vy = _at(start, end, v, u)
    ax, ay = _at(start, end, a, u)
    bx, by = _at(start, end, b, u)
    along = (vx - ax) * (bx - ax) + (vy - ay) * (by - ay)
    return 0.0 < along < (bx - ax) ** 2 + (by - ay) ** 2


@njit(cache=True)
def _meeting_nodes(start, end, simp, t, u):
    """Two vertices (a, b) of triangle t that meet at parameter u (the triangle closes because they do:
    nodes sliding along one wall), else (-1, -1)."""
    for k in range(3):
        a, b, c = simp[t, (k + 1) % 3], simp[t, (k + 2) % 3], simp[t, k]
        ax, ay = _at(start, end, a, u)
        bx, by = _at(start, end, b, u)
        cx, cy = _at(start, end, c, u)
        gap2 = (ax - bx) ** 2 + (ay - by) ** 2
        reach2 = max((cx - ax) ** 2 + (cy - ay) ** 2, (cx - bx) ** 2 + (cy - by) ** 2)
        if gap2 <= 1e-12 * reach2:
            return a, b
    return -1, -1


@njit(cache=True)
def _middle_vertex(start, end, simp, t, u):
    """The local index of the vertex of flat triangle t (at parameter u) that lies between the other two:
    the one opposite the longest edge."""
    best, k_best = -1.0, 0
    for k in range(3):
        px, py = _at(start, end, simp[t, (k + 1) % 3], u)
        qx, qy = _at(start, end, simp[t, (k + 2) % 3], u)
        length2 = (px - qx) ** 2 + (py - qy) ** 2
        if length2 > best:
            best, k_best = length2, k
    return k_best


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


@njit(cache=True, inline="always")
def _opposite(simp, t, k, u):
    """The local index in triangle u of its vertex opposite the edge it shares with t (the edge opposite
    t's vertex k), or -1 when the two do not share that edge as expected."""
    b = simp[t, (k + 1) % 3]
    c = simp[t, (k + 2) % 3]
    m = -1
    for q in range(3):
        if simp[u, q] != b and simp[u, q] != c:
            m = q
    if m < 0 or simp[u, (m + 1) % 3] != c:
        return -1
    return m


@njit(cache=True, inline="always")
def _flip(simp, nbr, t, k, u, m):
    """Flip the edge (b, c) shared by t = (a, b, c) (a = its vertex k) and u = (d, c, b) (d = its vertex m):
    t becomes (a, b, d) and u (a, d, c), neighbours updated."""
    a = simp[t, k]
    b = simp[t, (k + 1) % 3]
    c = simp[t, (k + 2) % 3]
    d = simp[u, m]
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
        m = _opposite(simp, t, k, u)
        if m < 0:   # the two triangles do not share edge (b, c) as expected
            return 1
        if _incircle(points, simp[t, k], simp[t, (k + 1) % 3], simp[t, (k + 2) % 3], simp[u, m]) <= 0.0:
            continue
        _flip(simp, nbr, t, k, u, m)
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


@njit(cache=True, error_model="numpy")
def circumcircles(points, simp):
    """Centre and squared radius of each triangle's circumcircle."""
    nt = simp.shape[0]
    centre = np.empty((nt, 2))
    radius2 = np.empty(nt)
    for t in range(nt):
        ax, ay = points[simp[t, 0], 0], points[simp[t, 0], 1]
        bx, by = points[simp[t, 1], 0] - ax, points[simp[t, 1], 1] - ay
        cx, cy = points[simp[t, 2], 0] - ax, points[simp[t, 2], 1] - ay
        d = 2.0 * (bx * cy - by * cx)
        b2, c2 = bx * bx + by * by, cx * cx + cy * cy
        ux = (cy * b2 - by * c2) / d
        uy = (bx * c2 - cx * b2) / d
        centre[t, 0], centre[t, 1] = ax + ux, ay + uy
        radius2[t] = ux * ux + uy * uy
    return centre, radius2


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


@njit(cache=True)
def inside_convex(points, piece_xy, n_piece, margin):
    """Whether each point lies more than `margin` inside the convex piece 0 (counter-clockwise)."""
    out = np.ones(points.shape[0], dtype=np.bool_)
    for k in range(n_piece):
        k1 = k + 1 if k + 1 < n_piece else 0
        x0, y0 = piece_xy[0, k, 0], piece_xy[0, k, 1]
        ex, ey = piece_xy[0, k1, 0] - x0, piece_xy[0, k1, 1] - y0
        limit = margin * math.sqrt(ex * ex + ey * ey)
        for t in range(points.shape[0]):
            if ex * (points[t, 1] - y0) - ey * (points[t, 0] - x0) <= limit:
                out[t] = False
    return out


@njit(cache=True, inline="always")
def circumcentre_cell(i, node_tri, simp, nbr, centre, inside, tol_area, out_x, out_y, out_l):
    """Node i's Voronoi cell as the circumcentres of its triangles, walked counter-clockwise round it: its
    vertex count, or -1 when it is not that simple (i on the triangulation's boundary, a triangle whose
    circumcentre is not `inside` the convex domain, more vertices than out_* hold, a polygon that is not
    convex): then the cell is clipped.

    The edge from the circumcentre of triangle (i, p, q) to the next one's is the bisector of i and q:
    q is its label, as the clipped cells write it. Most nodes' cells are found this way, without
    clipping the domain by every neighbour's bisector."""
    t0 = node_tri[i]
    if t0 < 0:
        return -1
    t = t0
    m = 0
    while True:
        if m >= out_x.shape[0]:
            return -1
        a = 0 if simp[t, 0] == i else (1 if simp[t, 1] == i else 2)
        if not inside[t]:
            return -1
        out_x[m], out_y[m], out_l[m] = centre[t, 0], centre[t, 1], simp[t, (a + 2) % 3]
        m += 1
        t = nbr[t, (a + 1) % 3]
        if t < 0:
            return -1
        if t == t0:
            break
    area = 0.0
    for k in range(m):
        k1 = k + 1 if k + 1 < m else 0
        k2 = k1 + 1 if k1 + 1 < m else 0
        area += out_x[k] * out_y[k1] - out_x[k1] * out_y[k]
        # convex (left turns, or straight where cocircular nodes meet): else the triangles are not
        # Delaunay there to round-off and their circumcentres fold; the clip is always convex
        turn = ((out_x[k1] - out_x[k]) * (out_y[k2] - out_y[k1])
                - (out_y[k1] - out_y[k]) * (out_x[k2] - out_x[k1]))
        if turn < -tol_area:
            return -1
    return m if 0.5 * area > tol_area else -1


CELL_SLOTS = 16       # cell vertices kept per node in the single pass (more, or several pieces: recomputed)
CELL_BLOCK = 8192     # nodes per block of the single pass (bounds its scratch memory)


@njit(cache=True, parallel=True)
def _cells_block(points, nbr_offsets, nbrs, node_tri, simp, nbr, centre, inside, piece_xy, piece_lab, piece_nv,
                 tol_area, lo, hi, n_vert, slot_x, slot_y, slot_l):
    """The cells of nodes lo..hi - 1 into the slots: n_vert[i - lo] their vertex count (one polygon), 0 for no
    cell, -1 when the cell does not fit (several polygons, or more vertices than slots)."""
    chunk = 64
    for c in prange((hi - lo + chunk - 1) // chunk):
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
        for i in range(lo + c * chunk, min(hi, lo + (c + 1) * chunk)):
            if piece_nv.shape[0] == 1:
                m = circumcentre_cell(i, node_tri, simp, nbr, centre, inside, tol_area,
                                       slot_x[i - lo], slot_y[i - lo], slot_l[i - lo])
                if m > 0:
                    n_vert[i - lo] = m
                    continue
            k = _cell(i, points, nbr_offsets, nbrs, piece_xy, piece_lab, piece_nv, out_x, out_y, out_l, out_nv,
                      tol_area, ax, ay, al, bx, by, bl)
            if k == 0:
                n_vert[i - lo] = 0
            elif k == 1 and out_nv[0] <= CELL_SLOTS:
                n_vert[i - lo] = out_nv[0]
                for q in range(out_nv[0]):
                    slot_x[i - lo, q], slot_y[i - lo, q], slot_l[i - lo, q] = out_x[0, q], out_y[0, q], out_l[0, q]
            else:
                n_vert[i - lo] = -1


@njit(cache=True)
def _cells(points, nbr_offsets, nbrs, node_tri, simp, nbr, centre, piece_xy, piece_lab, piece_nv, tol_area, margin):
    """All cells, each computed once (block by block into fixed slots, then packed): flat polygons with
    their owner node."""
    n = points.shape[0]
    poly_start = np.zeros(n + 1, dtype=np.int64)   # node -> its polygons
    poly_cap, vert_cap = n + 64, 8 * n + 64
    poly_owner = np.empty(poly_cap, dtype=np.int64)
    poly_vert = np.zeros(poly_cap + 1, dtype=np.int64)   # polygon -> its vertices
    vx = np.empty(vert_cap)
    vy = np.empty(vert_cap)
    vl = np.empty(vert_cap, dtype=np.int64)
    block = min(CELL_BLOCK, max(n, 1))
    n_vert = np.empty(block, dtype=np.int64)
    slot_x = np.empty((block, CELL_SLOTS))
    slot_y = np.empty((block, CELL_SLOTS))
    slot_l = np.empty((block, CELL_SLOTS), dtype=np.int64)
    out_x = np.empty((MAXSUB, MAXV))
    out_y = np.empty((MAXSUB, MAXV))
    out_l = np.empty((MAXSUB, MAXV), dtype=np.int64)
    out_nv = np.empty(MAXSUB, dtype=np.int64)
    ax, ay, al = np.empty(MAXV), np.empty(MAXV), np.empty(MAXV, dtype=np.int64)
    bx, by, bl = np.empty(MAXV), np.empty(MAXV), np.empty(MAXV, dtype=np.int64)
    n_poly, at = 0, 0
    # the triangles whose circumcentre is well inside a convex domain (each is met from its three nodes)
    inside = inside_convex(centre, piece_xy, piece_nv[0], margin) if piece_nv.shape[0] == 1 else \
        np.zeros(centre.shape[0], dtype=np.bool_)
    for lo in range(0, n, block):
        hi = min(n, lo + block)
        _cells_block(points, nbr_offsets, nbrs, node_tri, simp, nbr, centre, inside, piece_xy, piece_lab, piece_nv,
                     tol_area, lo, hi, n_vert, slot_x, slot_y, slot_l)
        for i in range(lo, hi):
            m = n_vert[i - lo]
            k = 1 if m > 0 else 0
            if m < 0:     # several polygons or many vertices (rare): once more, into the full scratch
                k = _cell(i, points, nbr_offsets, nbrs, piece_xy, piece_lab, piece_nv, out_x, out_y, out_l, out_nv,
                          tol_area, ax, ay, al, bx, by, bl)
                m = 0
                for p in range(k):
                    m += out_nv[p]
            if n_poly + k > poly_cap:
                poly_cap = 2 * poly_cap + k
                grown = np.empty(poly_cap, dtype=np.int64)
                grown[:n_poly] = poly_owner[:n_poly]
                poly_owner = grown
                grown = np.zeros(poly_cap + 1, dtype=np.int64)
                grown[:n_poly + 1] = poly_vert[:n_poly + 1]
                poly_vert = grown
            if at + m > vert_cap:
                vert_cap = 2 * vert_cap + m
                gx, gy, gl = np.empty(vert_cap), np.empty(vert_cap), np.empty(vert_cap, dtype=np.int64)
                gx[:at], gy[:at], gl[:at] = vx[:at], vy[:at], vl[:at]
                vx, vy, vl = gx, gy, gl
            if n_vert[i - lo] > 0:
                for q in range(m):
                    vx[at + q], vy[at + q], vl[at + q] = slot_x[i - lo, q], slot_y[i - lo, q], slot_l[i - lo, q]
                poly_owner[n_poly] = i
                poly_vert[n_poly] = at
                n_poly += 1
                at += m
            else:
                for p in range(k):
                    poly_owner[n_poly] = i
                    poly_vert[n_poly] = at
                    for q in range(out_nv[p]):
                        vx[at], vy[at], vl[at] = out_x[p, q], out_y[p, q], out_l[p, q]
                        at += 1
                    n_poly += 1
            poly_start[i + 1] = n_poly
    poly_vert[n_poly] = at
    return (poly_start, poly_owner[:n_poly].copy(), poly_vert[:n_poly + 1].copy(), vx[:at].copy(), vy[:at].copy(),
            vl[:at].copy())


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


def voronoi_cells(tri: Triangulation, pieces_packed, spacing: float, walk: bool = True) -> VoronoiCells:
    """The nodes' Voronoi cells clipped to the domain; `walk: False` clips every cell (the reference the
    circumcentre walk is tested against)."""
    xy, lab, nv = pieces_packed
    poly_start, owner, poly_vert, vx, vy, vl = _cells(tri.points, tri.nbr_offsets, tri.nbrs, tri.node_tri,
                                                      tri.simplices, tri.neighbors, tri.circumcentre, xy, lab, nv,
                                                      1e-14 * spacing * spacing, 1e-6 * spacing if walk else np.inf)
    if nv.shape[0] > 1:
        poly_start, owner, poly_vert, vx, vy, vl = _connected_parts(tri.points, poly_start, owner, poly_vert,
                                                                    vx, vy, vl, 1e-9 * spacing)
    area = _areas(poly_start, poly_vert, vx, vy)
    return VoronoiCells(poly_start, owner, poly_vert, vx, vy, vl, area)


def _connected_parts(points, poly_start, owner, poly_vert, vx, vy, vl, tol):
    """Each cell's polygons (one per convex piece it meets) reduced to those joined to the one nearest its
    node through shared corners (across the pieces' diagonals). In a non-convex domain a node's Voronoi
    region can meet a piece again beyond a re-entrant corner, out of its sight: where there are no nodes
    (dry land, a wet edge) such a part is a polygon far from the node, which would carry its water there."""
    keep = _joined_polygons(points, poly_start, poly_vert, vx, vy, tol)
    if np.all(keep):
        return poly_start, owner, poly_vert, vx, vy, vl
    sizes = np.diff(poly_vert)
    vert_keep = np.repeat(keep, sizes)
    new_vert = np.concatenate([[0], np.cumsum(sizes[keep])]).astype(np.int64)
    counts = np.bincount(owner[keep], minlength=len(poly_start) - 1)
    new_start = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    return new_start, owner[keep], new_vert, vx[vert_keep], vy[vert_keep], vl[vert_keep]


@njit(cache=True)
def _joined_polygons(points, poly_start, poly_vert, vx, vy, tol):
    """Mask of the polygons kept by _connected_parts (all of a one-polygon cell's)."""
    keep = np.ones(poly_vert.shape[0] - 1, dtype=np.bool_)
    tol2 = tol * tol
    for i in range(poly_start.shape[0] - 1):
        first, last = poly_start[i], poly_start[i + 1]
        if last - first < 2:
            continue
        nearest, best = first, np.inf
        for p in range(first, last):
            for k in range(poly_vert[p], poly_vert[p + 1]):
                d = (vx[k] - points[i, 0]) ** 2 + (vy[k] - points[i, 1]) ** 2
                if d < best:
                    nearest, best = p, d
        joined = np.zeros(last - first, dtype=np.bool_)
        joined[nearest - first] = True
        grown = True
        while grown:
            grown = False
            for p in range(first, last):
                if joined[p - first]:
                    continue
                for q in range(first, last):
                    if not joined[q - first]:
                        continue
                    for k in range(poly_vert[p], poly_vert[p + 1]):
                        for m in range(poly_vert[q], poly_vert[q + 1]):
                            if (vx[k] - vx[m]) ** 2 + (vy[k] - vy[m]) ** 2 <= tol2:
                                joined[p - first] = True
                                break
                        if joined[p - first]:
                            break
                    if joined[p - first]:
                        grown = True
                        break
        for p in range(first, last):
            keep[p] = joined[p - first]
    return keep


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
