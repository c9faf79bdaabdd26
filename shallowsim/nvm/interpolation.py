"""Natural-neighbour interpolation by local Bowyer–Watson insertion (SPEC §3, source chapter 4).

To interpolate at a point p, p is located by walking the triangulation from a
nearby triangle; the cavity of triangles whose circumcircle contains p is grown
across interior edges only (walls and dropped triangles stop it: the constrained
version of the method). The cavity boundary vertices are p's natural neighbours
K; the circumcentres c of the triangles (p, K_k, K_k+1) are the vertices of p's
would-be Voronoi cell.

    Laplace (non-Sibsonian) weights   phi_K ∝ s_K / |p - x_K|, s_K the length of p's cell edge with K (4.8)
    Sibson weights                    phi_K ∝ area p's cell takes from K's cell (4.3)

Both are a partition of unity, reproduce linear fields and interpolate at nodes.
A point on a boundary edge (p's cell would be unbounded) gets the 1D linear
weights of the edge's two end nodes, the limit of both formulas.

The functions apply the weights to nodal fields directly, so nothing of size
(points x neighbours) is stored.
"""
from __future__ import annotations

import numpy as np
from ..compiled import njit, prange

LAPLACE = 0
SIBSON = 1
MAXC = 64          # triangles in one cavity


@njit(cache=True, inline="always")
def _orient(ax, ay, bx, by, px, py):
    return (bx - ax) * (py - ay) - (by - ay) * (px - ax)


@njit(cache=True)
def locate(points, simplices, neighbors, px, py, start):
    """Triangle containing p found by walking from `start`.

    Returns (triangle, exit edge): exit edge is -1 when p is inside, or the local
    edge k (opposite vertex k) of a boundary triangle that p lies beyond (p outside
    the triangulated domain, normally by round-off only).
    """
    t = start
    scale = 0.0
    for k in range(3):
        v = simplices[t, k]
        scale = max(scale, abs(points[v, 0] - px) + abs(points[v, 1] - py))
    tol = -1e-13 * scale * scale
    # stochastic visibility walk: the edge to cross is tried from a rotating start, so the
    # walk cannot cycle (it terminates on any triangulation with probability one)
    seed = 12345
    for _ in range(1000000):
        seed = (seed * 1103515245 + 12345) & 0x7FFFFFFF
        first = seed % 3
        crossed = -1
        for r in range(3):
            k = (first + r) % 3
            a = simplices[t, (k + 1) % 3]
            b = simplices[t, (k + 2) % 3]
            if _orient(points[a, 0], points[a, 1], points[b, 0], points[b, 1], px, py) < tol:
                crossed = k
                break
        if crossed < 0:
            return t, -1
        nxt = neighbors[t, crossed]
        if nxt < 0:
            return t, crossed
        t = nxt
    return t, -2


@njit(cache=True, inline="always", error_model="numpy")
def _circumcentre(ax, ay, bx, by, cx, cy):
    bx -= ax
    by -= ay
    cx -= ax
    cy -= ay
    d = 2.0 * (bx * cy - by * cx)
    b2 = bx * bx + by * by
    c2 = cx * cx + cy * cy
    return ax + (cy * b2 - by * c2) / d, ay + (bx * c2 - cx * b2) / d


@njit(cache=True, error_model="numpy")
def weights_at(points, simplices, neighbors, centre, radius2, px, py, start, mode, out_idx, out_w, iscratch,
               fscratch):
    """Natural-neighbour weights of point p into out_idx/out_w; returns their number (0 if it failed).

    iscratch (5 (MAXC + 2) ints) and fscratch (4 (MAXC + 2) floats) are work space reused by the caller.
    At a point on the circumcircle of four or more nodes (the centre of a lattice square) the
    construction degenerates; the coordinates being continuous, they are taken a hair's breadth
    (1e-10 of the triangle's size) away, where they are their limit and keep the lattice's symmetry
    (a quarter each at a square's centre, where one triangle's linear weights would favour a diagonal).
    """
    n = _natural_weights(points, simplices, neighbors, centre, radius2, px, py, start, mode, out_idx, out_w,
                         iscratch, fscratch)
    if n >= 0:
        return n
    t = -1 - n
    a, b, c = simplices[t, 0], simplices[t, 1], simplices[t, 2]
    area = _orient(points[a, 0], points[a, 1], points[b, 0], points[b, 1], points[c, 0], points[c, 1])
    step = 1e-10 * np.sqrt(abs(area))
    n = _natural_weights(points, simplices, neighbors, centre, radius2, px + 0.6 * step, py + 0.8 * step, t,
                         mode, out_idx, out_w, iscratch, fscratch)
    if n > 0:
        return n
    return _barycentric(points, simplices, t, px, py, area, out_idx, out_w)


@njit(cache=True, error_model="numpy")
def _natural_weights(points, simplices, neighbors, centre, radius2, px, py, start, mode, out_idx, out_w, iscratch,
                     fscratch):
    """weights_at's construction: the number of weights, 0 outside, -1 - t where it degenerates in triangle t."""
    m2 = MAXC + 2
    t, exit_edge = locate(points, simplices, neighbors, px, py, start)
    if exit_edge >= 0:
        e0, e1 = simplices[t, (exit_edge + 1) % 3], simplices[t, (exit_edge + 2) % 3]
        if _segment_gap(points, e0, e1, px, py) > 1e-9 * _edge_length(points, e0, e1):
            # the walk hit a wall that p is not on (around a re-entrant corner): search all triangles
            t = _brute_locate(points, simplices, px, py)
            exit_edge = -1 if t >= 0 else -2
        else:                    # on (or by round-off beyond) a boundary edge: clamp onto it
            return _edge_weights(points, e0, e1, px, py, out_idx, out_w)
    if exit_edge == -2:
        return 0
    # barycentric coordinates: a node, or a point on a boundary edge
    a, b, c = simplices[t, 0], simplices[t, 1], simplices[t, 2]
    area = _orient(points[a, 0], points[a, 1], points[b, 0], points[b, 1], points[c, 0], points[c, 1])
    for k in range(3):
        v = simplices[t, k]
        if abs(points[v, 0] - px) + abs(points[v, 1] - py) <= 1e-12 * np.sqrt(area):
            out_idx[0] = v
            out_w[0] = 1.0
            return 1
    for k in range(3):
        e0 = simplices[t, (k + 1) % 3]
        e1 = simplices[t, (k + 2) % 3]
        lam = _orient(points[e0, 0], points[e0, 1], points[e1, 0], points[e1, 1], px, py) / area
        if neighbors[t, k] < 0 and lam <= 1e-12:
            return _edge_weights(points, e0, e1, px, py, out_idx, out_w)
    # Bowyer–Watson cavity, grown from t across interior edges
    cav = iscratch[0:MAXC]
    cav[0] = t
    ncav = 1
    head = 0
    while head < ncav:
        s = cav[head]
        head += 1
        for k in range(3):
            nb = neighbors[s, k]
            if nb < 0:
                continue
            seen = False
            for q in range(ncav):
                if cav[q] == nb:
                    seen = True
                    break
            if seen:
                continue
            dx = px - centre[nb, 0]
            dy = py - centre[nb, 1]
            if dx * dx + dy * dy < radius2[nb] * (1.0 - 1e-12) and ncav < MAXC:
                cav[ncav] = nb
                ncav += 1
    # boundary edges (a -> b, counter-clockwise around p), chained into a cycle
    nbd = 0
    ea = iscratch[m2:2 * m2]
    eb = iscratch[2 * m2:3 * m2]
    et = iscratch[3 * m2:4 * m2]
    for q in range(ncav):
        s = cav[q]
        for k in range(3):
            nb = neighbors[s, k]
            inside = False
            if nb >= 0:
                for r in range(ncav):
                    if cav[r] == nb:
                        inside = True
                        break
            if not inside:
                ea[nbd] = simplices[s, (k + 1) % 3]
                eb[nbd] = simplices[s, (k + 2) % 3]
                et[nbd] = s
                nbd += 1
    order = iscratch[4 * m2:4 * m2 + nbd]
    order[0] = 0
    for q in range(1, nbd):
        want = eb[order[q - 1]]
        found = -1
        for r in range(nbd):
            if ea[r] == want:
                found = r
                break
        if found < 0:   # the cavity's rim is not one cycle (p on several circles at once)
            return -1 - t
        order[q] = found
    # circumcentres of the new triangles (p, a, b)
    ccx = fscratch[0:nbd]
    ccy = fscratch[m2:m2 + nbd]
    for q in range(nbd):
        e = order[q]
        ccx[q], ccy[q] = _circumcentre(px, py, points[ea[e], 0], points[ea[e], 1],
                                       points[eb[e], 0], points[eb[e], 1])
    total = 0.0
    for q in range(nbd):
        e = order[q]
        v = ea[e]                       # natural neighbour between new triangles q - 1 and q
        prev = q - 1 if q > 0 else nbd - 1
        dx = points[v, 0] - px
        dy = points[v, 1] - py
        d = np.sqrt(dx * dx + dy * dy)
        if mode == LAPLACE:
            # signed length of the cell edge from c[prev] to c[q], counter-clockwise around p
            s = ((ccx[q] - ccx[prev]) * (-dy) + (ccy[q] - ccy[prev]) * dx) / d
            w = s / d
        else:
            w = _stolen_area(points, simplices, neighbors, centre, cav, ncav, v, et[order[prev]], et[e],
                             ccx[prev], ccy[prev], ccx[q], ccy[q], fscratch[2 * m2:3 * m2],
                             fscratch[3 * m2:4 * m2])
        out_idx[q] = v
        out_w[q] = w
        total += w
    ok = total != 0.0 and np.isfinite(total)
    for q in range(nbd):
        out_w[q] /= total
        ok = ok and np.isfinite(out_w[q])
    if ok:
        return nbd
    return -1 - t      # degenerate cavity (p on a circle, a flat new triangle)


@njit(cache=True, inline="always")
def _barycentric(points, simplices, t, px, py, area, out_idx, out_w):
    """Linear interpolation in triangle t (exact for linear fields): the last resort of a degenerate cavity."""
    for k in range(3):
        e0 = simplices[t, (k + 1) % 3]
        e1 = simplices[t, (k + 2) % 3]
        out_idx[k] = simplices[t, k]
        out_w[k] = _orient(points[e0, 0], points[e0, 1], points[e1, 0], points[e1, 1], px, py) / area
    return 3


@njit(cache=True, error_model="numpy")
def _stolen_area(points, simplices, neighbors, centre, cav, ncav, v, t_first, t_last, c0x, c0y, c1x, c1y, xs, ys):
    """Area of v's old cell that p's new cell takes: polygon c0, c1 and the old circumcentres around v.

    t_first holds the cavity edge (v_prev, v), t_last the edge (v, v_next); the walk goes
    from t_last around v through the cavity back to t_first.
    """
    xs[0], ys[0] = c0x, c0y
    xs[1], ys[1] = c1x, c1y
    m = 2
    t = t_last
    for _ in range(MAXC):
        xs[m], ys[m] = centre[t, 0], centre[t, 1]
        m += 1
        if t == t_first:
            break
        i = 0
        for k in range(3):
            if simplices[t, k] == v:
                i = k
        nxt = neighbors[t, (i + 1) % 3]     # across the edge (w, v) that is not the one we came by
        inside = False
        if nxt >= 0:
            for r in range(ncav):
                if cav[r] == nxt:
                    inside = True
                    break
        if not inside:
            break
        t = nxt
    area = 0.0
    for k in range(m):
        k1 = k + 1 if k + 1 < m else 0
        area += xs[k] * ys[k1] - xs[k1] * ys[k]
    return -0.5 * area


@njit(cache=True)
def _brute_locate(points, simplices, px, py):
    """The triangle containing p by testing them all (-1 when none does)."""
    best, best_min = -1, -np.inf
    for t in range(simplices.shape[0]):
        lo = np.inf
        for k in range(3):
            a = simplices[t, (k + 1) % 3]
            b = simplices[t, (k + 2) % 3]
            lo = min(lo, _orient(points[a, 0], points[a, 1], points[b, 0], points[b, 1], px, py))
        if lo > best_min:
            best, best_min = t, lo
    return best


@njit(cache=True, inline="always")
def _edge_length(points, a, b):
    return np.sqrt((points[b, 0] - points[a, 0]) ** 2 + (points[b, 1] - points[a, 1]) ** 2)


@njit(cache=True)
def _segment_gap(points, a, b, px, py):
    ex = points[b, 0] - points[a, 0]
    ey = points[b, 1] - points[a, 1]
    t = ((px - points[a, 0]) * ex + (py - points[a, 1]) * ey) / (ex * ex + ey * ey)
    t = min(max(t, 0.0), 1.0)
    return np.sqrt((px - points[a, 0] - t * ex) ** 2 + (py - points[a, 1] - t * ey) ** 2)


@njit(cache=True, inline="always")
def _edge_weights(points, a, b, px, py, out_idx, out_w):
    ex = points[b, 0] - points[a, 0]
    ey = points[b, 1] - points[a, 1]
    t = ((px - points[a, 0]) * ex + (py - points[a, 1]) * ey) / (ex * ex + ey * ey)
    t = min(max(t, 0.0), 1.0)
    out_idx[0], out_w[0] = a, 1.0 - t
    out_idx[1], out_w[1] = b, t
    return 2


@njit(cache=True)
def _scratch():
    """Per-chunk buffers of weights_at: neighbour ids, weights, integer and float workspace."""
    return (np.empty(MAXC + 2, dtype=np.int64), np.empty(MAXC + 2),
            np.empty(5 * (MAXC + 2), dtype=np.int64), np.empty(4 * (MAXC + 2)))


@njit(cache=True, parallel=True)
def interpolate(points, simplices, neighbors, centre, radius2, query, start, values, mode, out):
    """out[q] = sum_K phi_K(query[q]) values[K]; returns the number of points that failed (0)."""
    failed = 0
    nq = query.shape[0]
    chunk = 64
    for c in prange((nq + chunk - 1) // chunk):
        idx, w, iscr, fscr = _scratch()
        for q in range(c * chunk, min(nq, (c + 1) * chunk)):
            n = weights_at(points, simplices, neighbors, centre, radius2, query[q, 0], query[q, 1], start[q],
                           mode, idx, w, iscr, fscr)
            if n == 0:
                failed += 1
                for k in range(values.shape[1]):
                    out[q, k] = np.nan
                continue
            for k in range(values.shape[1]):
                acc = 0.0
                for r in range(n):
                    acc += w[r] * values[idx[r], k]
                out[q, k] = acc
    return failed


def interpolate_fields(tri, query, start_triangles, values, mode=LAPLACE, outside_ok=False):
    """Natural-neighbour interpolation of nodal `values` (N,) or (N, k) at `query` (M, 2).

    A point outside the triangulation raises, or with `outside_ok` gets NaN.
    """
    vals = np.asarray(values, dtype=float)
    flat = vals.ndim == 1
    vals2 = np.ascontiguousarray(vals.reshape(len(vals), -1))
    out = np.empty((len(query), vals2.shape[1]))
    failed = interpolate(tri.points, tri.simplices, tri.neighbors, tri.circumcentre, tri.radius2,
                         np.ascontiguousarray(query, dtype=float), np.ascontiguousarray(start_triangles),
                         vals2, mode, out)
    if failed and not outside_ok:
        bad = np.nonzero(~np.isfinite(out[:, 0]))[0]
        q = query[bad[0]]
        raise RuntimeError(f"natural-neighbour interpolation failed at {failed} point(s), "
                           f"first at ({q[0]:.6g}, {q[1]:.6g})")
    return out[:, 0] if flat else out


class Weights:
    """Natural-neighbour weights of many points (CSR): apply them, or scatter with their transpose.

    With `width`, every row has that many entries, the unused ones weight 0 on the row's first node,
    so a row can be computed again in place (`refresh_rows`)."""

    def __init__(self, offsets: np.ndarray, index: np.ndarray, weight: np.ndarray, n_nodes: int,
                 width: int | None = None):
        self.offsets, self.index, self.weight, self.n_nodes = offsets, index, weight, n_nodes
        self.width = width

    def apply(self, values: np.ndarray) -> np.ndarray:
        """sum_K phi_K(point) values[K] for every point."""
        vals = np.ascontiguousarray(np.asarray(values, dtype=float).reshape(len(values), -1))
        out = _apply(self.offsets, self.index, self.weight, vals)
        return out[:, 0] if np.ndim(values) == 1 else out

    def scatter(self, point_values: np.ndarray) -> np.ndarray:
        """The transpose: node K receives sum_points phi_K(point) point_values[point]."""
        vals = np.ascontiguousarray(np.asarray(point_values, dtype=float).reshape(len(point_values), -1))
        out = _scatter(self.offsets, self.index, self.weight, vals, self.n_nodes)
        return out[:, 0] if np.ndim(point_values) == 1 else out


@njit(cache=True, parallel=True)
def _apply(offsets, index, weight, values):
    out = np.zeros((offsets.shape[0] - 1, values.shape[1]))
    for q in prange(offsets.shape[0] - 1):
        for k in range(offsets[q], offsets[q + 1]):
            for c in range(values.shape[1]):
                out[q, c] += weight[k] * values[index[k], c]
    return out


@njit(cache=True)
def _scatter(offsets, index, weight, values, n_nodes):
    out = np.zeros((n_nodes, values.shape[1]))
    for q in range(offsets.shape[0] - 1):
        for k in range(offsets[q], offsets[q + 1]):
            for c in range(values.shape[1]):
                out[index[k], c] += weight[k] * values[q, c]
    return out


WIDTH = 12   # weights kept per point by the single pass; a point with more (rare: 9 at most seen) takes a second, wider one


@njit(cache=True, parallel=True)
def _weights_once(points, simplices, neighbors, centre, radius2, query, start, mode, count, idx_out, w_out):
    """The weights of every query point in one pass: count[q] of them, the first WIDTH in row q."""
    failed = 0
    nq = query.shape[0]
    width = idx_out.shape[1]
    chunk = 64
    for c in prange((nq + chunk - 1) // chunk):
        idx, w, iscr, fscr = _scratch()
        for q in range(c * chunk, min(nq, (c + 1) * chunk)):
            n = weights_at(points, simplices, neighbors, centre, radius2, query[q, 0], query[q, 1], start[q],
                           mode, idx, w, iscr, fscr)
            if n == 0:
                failed += 1
            count[q] = n
            for k in range(min(n, width)):
                idx_out[q, k] = idx[k]
                w_out[q, k] = w[k]
    return failed


def weights(tri, query, start_triangles, mode=LAPLACE, fixed_width: bool = False) -> Weights:
    """The natural-neighbour weights of the query points; with `fixed_width`, rows of one width."""
    count, rows_index, rows_weight = _weight_rows(tri, query, start_triangles, mode)
    width = rows_index.shape[1]
    used = np.arange(width)[None, :] < count[:, None]   # row-major: each point's weights in order
    if fixed_width:
        _pad(rows_index, rows_weight, used)
        return Weights(np.arange(len(query) + 1, dtype=np.int64) * width, rows_index.astype(np.int64).ravel(),
                       rows_weight.ravel(), tri.n, width)
    offsets = np.zeros(len(query) + 1, dtype=np.int64)
    np.cumsum(count, out=offsets[1:])
    return Weights(offsets, rows_index[used].astype(np.int64), rows_weight[used], tri.n)


def refresh_rows(w: Weights, rows: np.ndarray, tri, query, start_triangles, mode=LAPLACE) -> Weights:
    """The fixed-width weights `w` with the given rows computed again for the query points (one per
    row), in place; None (nothing changed) when a row now has more neighbours than fit: the caller
    then computes all rows, wider."""
    count, rows_index, rows_weight = _weight_rows(tri, query, start_triangles, mode)
    width = rows_index.shape[1]
    if width > w.width:
        return None
    _pad(rows_index, rows_weight, np.arange(width)[None, :] < count[:, None])
    index, weight = w.index.reshape(-1, w.width), w.weight.reshape(-1, w.width)
    index[rows, :width], weight[rows, :width] = rows_index, rows_weight
    index[rows, width:], weight[rows, width:] = rows_index[:, :1], 0.0
    return w


def stale_rows(w: Weights, position, basis, limit: float, simplices):
    """(moved, rows): the nodes further than `limit` (in x or y) from `basis`, and the rows of the
    fixed-width weights `w` that name one of them or a node within two Delaunay edges of one."""
    return _stale_rows(position, basis, float(limit), simplices, w.index, w.width)


@njit(cache=True)
def _stale_rows(position, basis, limit, simplices, index, width):
    n = position.shape[0]
    moved = np.zeros(n, dtype=np.bool_)
    rows = np.empty(index.shape[0] // width, dtype=np.int64)
    count = 0
    for i in range(n):
        moved[i] = abs(position[i, 0] - basis[i, 0]) > limit or abs(position[i, 1] - basis[i, 1]) > limit
        count += moved[i]
    if count == 0:
        return moved, rows[:0]
    near = moved.copy()
    for _ in range(2):   # two rings: with one, the strong dam break's profile rings (TV 13 -> 18)
        ring = near.copy()
        for t in range(simplices.shape[0]):
            a, b, c = simplices[t, 0], simplices[t, 1], simplices[t, 2]
            if ring[a] or ring[b] or ring[c]:
                near[a] = near[b] = near[c] = True
    count = 0
    for q in range(rows.shape[0]):
        for k in range(q * width, (q + 1) * width):
            if near[index[k]]:
                rows[count] = q
                count += 1
                break
    return moved, rows[:count]


def _pad(rows_index, rows_weight, used) -> None:
    """Unused entries: weight 0 on the row's first node (no node the row does not already name)."""
    rows_index[:] = np.where(used, rows_index, rows_index[:, :1])
    rows_weight[~used] = 0.0


def _weight_rows(tri, query, start_triangles, mode):
    """(count, index rows, weight rows) of the query points, rows at least WIDTH wide."""
    query = np.ascontiguousarray(query, dtype=float)
    start = np.ascontiguousarray(start_triangles)
    count = np.zeros(len(query), dtype=np.int64)
    width = WIDTH
    while True:   # once, unless a point has more than WIDTH natural neighbours: then again, wide enough
        rows_index = np.empty((len(query), width), dtype=np.int32)
        rows_weight = np.empty((len(query), width))
        failed = _weights_once(tri.points, tri.simplices, tri.neighbors, tri.circumcentre, tri.radius2, query,
                               start, mode, count, rows_index, rows_weight)
        if failed:
            raise RuntimeError(f"natural-neighbour interpolation failed at {failed} point(s)")
        if count.max(initial=0) <= width:
            return count, rows_index, rows_weight
        width = int(count.max())


def merge_weights(n_points: int, *parts, n_nodes: int) -> Weights:
    """One Weights over n_points from parts (points, offsets, index, weight), each covering some points."""
    counts = np.zeros(n_points, dtype=np.int64)
    for points, offsets, _, _ in parts:
        counts[points] = np.diff(offsets)
    merged = np.concatenate([[0], np.cumsum(counts)])
    index = np.empty(merged[-1], dtype=np.int64)
    weight = np.empty(merged[-1])
    for points, offsets, idx, w in parts:
        sizes = np.diff(offsets)
        target = np.repeat(merged[points], sizes) + (np.arange(offsets[-1]) - np.repeat(offsets[:-1], sizes))
        index[target] = idx
        weight[target] = w
    return Weights(merged, index, weight, n_nodes)
