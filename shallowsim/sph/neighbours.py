"""Bucket-grid neighbour search (SPEC §2, source §5.7.1).

Particles are counting-sorted by square cell, so each cell's particles are one
contiguous run of the sorted arrays. `neighbour_list` then finds, for each query
point i, every particle j with r_ij < max(radius_i, radius_j) (each particle has
its own search radius; a query point may have radius 0 and then only finds the
particles whose support covers it). Whole cells are skipped when their box is
farther than both the query's radius and the largest radius in the cell, so the
search is exact without sizing every cell for the largest particle. The result is
a CSR list (offsets, neighbours) built in two parallel passes, count and fill, or in one
(`neighbour_list_within`) when each query's count is known to be at most some room.
Building the grid and the list are O(N).
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from ..compiled import njit, prange


class BucketGrid(NamedTuple):
    order: np.ndarray       # sorted position k holds particle order[k]
    cell_start: np.ndarray  # particles of cell c are sorted positions cell_start[c] .. cell_start[c + 1] - 1
    ncx: int
    ncy: int
    xmin: float
    ymin: float
    cell_size: float


@njit(cache=True)
def _build(position, cell_size, dim):
    n = position.shape[0]
    xmin, xmax = position[0, 0], position[0, 0]
    ymin, ymax = position[0, 1], position[0, 1]
    for i in range(n):
        x, y = position[i, 0], position[i, 1]
        xmin, xmax = min(xmin, x), max(xmax, x)
        ymin, ymax = min(ymin, y), max(ymax, y)
    # keep the grid no larger than ~4 cells per particle, whatever the spread of the points
    while True:
        ncx = int((xmax - xmin) / cell_size) + 1
        ncy = 1 if dim == 1 else int((ymax - ymin) / cell_size) + 1
        if ncx * ncy <= 4 * n + 16:
            break
        cell_size *= 1.5
    ncell = ncx * ncy
    cell = np.empty(n, dtype=np.int64)
    start = np.zeros(ncell + 1, dtype=np.int64)
    for i in range(n):
        cx = min(int((position[i, 0] - xmin) / cell_size), ncx - 1)
        cy = 0 if dim == 1 else min(int((position[i, 1] - ymin) / cell_size), ncy - 1)
        c = cy * ncx + cx
        cell[i] = c
        start[c + 1] += 1
    for c in range(ncell):
        start[c + 1] += start[c]
    fill = start[:-1].copy()
    order = np.empty(n, dtype=np.int64)
    for i in range(n):
        c = cell[i]
        order[fill[c]] = i
        fill[c] += 1
    return order, start, ncx, ncy, xmin, ymin, cell_size


def build_grid(position: np.ndarray, cell_size: float, dim: int) -> BucketGrid:
    return BucketGrid(*_build(np.ascontiguousarray(position), float(cell_size), dim))


@njit(cache=True)
def cell_maximum(values_sorted, cell_start):
    """Largest value of each cell (0 for empty cells), from values in sorted order."""
    ncell = cell_start.shape[0] - 1
    out = np.zeros(ncell)
    for c in range(ncell):
        m = 0.0
        for k in range(cell_start[c], cell_start[c + 1]):
            m = max(m, values_sorted[k])
        out[c] = m
    return out


@njit(cache=True, inline="always")
def cell_of(x, y, xmin, ymin, cell_size, ncx, ncy):
    cx = min(max(int(math.floor((x - xmin) / cell_size)), 0), ncx - 1)
    cy = min(max(int(math.floor((y - ymin) / cell_size)), 0), ncy - 1)
    return cx, cy


@njit(cache=True, inline="always")
def box_gap2(x, y, gx, gy, xmin, ymin, cell_size):
    """Squared distance from (x, y) to cell (gx, gy); zero inside it."""
    x0 = xmin + gx * cell_size
    y0 = ymin + gy * cell_size
    ddx = max(x0 - x, 0.0, x - (x0 + cell_size))
    ddy = max(y0 - y, 0.0, y - (y0 + cell_size))
    return ddx * ddx + ddy * ddy


@njit(cache=True, inline="always")
def _visit(xi, yi, ri, pos, radius, cell_r, cell_start, ncx, ncy, xmin, ymin, cell_size, r_max,
           out, k, room):
    """Number of neighbours of one query point; with k >= 0 also store the first `room` of them in out[k:]."""
    # the cells the square [x - R, x + R] x [y - R, y + R] touches, R the largest radius that can matter
    reach = max(ri, r_max)
    gx0, gy0 = cell_of(xi - reach, yi - reach, xmin, ymin, cell_size, ncx, ncy)
    gx1, gy1 = cell_of(xi + reach, yi + reach, xmin, ymin, cell_size, ncx, ncy)
    count = 0
    for gy in range(gy0, gy1 + 1):
        for gx in range(gx0, gx1 + 1):
            c = gy * ncx + gx
            if cell_start[c] == cell_start[c + 1]:
                continue
            span = max(ri, cell_r[c])
            if box_gap2(xi, yi, gx, gy, xmin, ymin, cell_size) >= span * span:
                continue
            for j in range(cell_start[c], cell_start[c + 1]):
                dx = xi - pos[j, 0]
                dy = yi - pos[j, 1]
                rj = max(ri, radius[j])
                if dx * dx + dy * dy < rj * rj:
                    if k >= 0 and count < room:
                        out[k + count] = j
                    count += 1
    return count


@njit(cache=True, parallel=True)
def neighbour_list(query, query_radius, active, pos, radius, cell_start, ncx, ncy, xmin, ymin, cell_size):
    """CSR list of particles j with |query_i - x_j| < max(query_radius_i, radius_j), for active queries.

    `pos`/`radius` are in sorted order (the grid's); returned indices are sorted positions. Two passes,
    count and fill: a single pass into a list sized by the visited cells' particles (twice the
    neighbours) was 25 % faster but took the memory past 1 KB per particle.
    """
    nq = query.shape[0]
    cell_r = cell_maximum(radius, cell_start)
    r_max = cell_r.max() if cell_r.shape[0] > 0 else 0.0
    counts = np.zeros(nq + 1, dtype=np.int64)
    dummy = np.empty(0, dtype=np.int32)
    for i in prange(nq):
        if active[i]:
            counts[i + 1] = _visit(query[i, 0], query[i, 1], query_radius[i], pos, radius, cell_r, cell_start,
                                   ncx, ncy, xmin, ymin, cell_size, r_max, dummy, -1, 0)
    for i in range(nq):
        counts[i + 1] += counts[i]
    neighbours = np.empty(counts[nq], dtype=np.int32)
    for i in prange(nq):
        if active[i]:
            _visit(query[i, 0], query[i, 1], query_radius[i], pos, radius, cell_r, cell_start,
                   ncx, ncy, xmin, ymin, cell_size, r_max, neighbours, counts[i], counts[i + 1] - counts[i])
    return counts, neighbours


@njit(cache=True, parallel=True)
def neighbour_list_within(query, query_radius, active, pos, radius, cell_start, ncx, ncy, xmin, ymin, cell_size,
                          room):
    """`neighbour_list` in one pass, when each query's count is known to be at most room[i] (e.g. its count
    at the last step with a margin): each fills a slot of that size, then the slots are closed up in place.
    Returns (offsets, neighbours, fits); when a query had more, fits is False and the list is not usable
    (the caller falls back to `neighbour_list`). The two-pass count then fill visits every cell twice."""
    nq = query.shape[0]
    cell_r = cell_maximum(radius, cell_start)
    r_max = cell_r.max() if cell_r.shape[0] > 0 else 0.0
    slots = np.zeros(nq + 1, dtype=np.int64)
    for i in range(nq):
        slots[i + 1] = slots[i] + (room[i] if active[i] else 0)
    neighbours = np.empty(slots[nq], dtype=np.int32)
    counts = np.zeros(nq + 1, dtype=np.int64)
    for i in prange(nq):
        if active[i]:
            counts[i + 1] = _visit(query[i, 0], query[i, 1], query_radius[i], pos, radius, cell_r, cell_start,
                                   ncx, ncy, xmin, ymin, cell_size, r_max, neighbours, slots[i], room[i])
    fits = True
    for i in range(nq):
        if counts[i + 1] > slots[i + 1] - slots[i]:
            fits = False
        counts[i + 1] += counts[i]
    if fits:   # slots start at or after their rows' final place: moving left in order overwrites nothing unread
        for i in range(nq):
            start = slots[i]
            if start != counts[i]:
                for k in range(counts[i + 1] - counts[i]):
                    neighbours[counts[i] + k] = neighbours[start + k]
    return counts, neighbours[:counts[nq]], fits


def row_bands(grid: BucketGrid, radius_max: float) -> np.ndarray:
    """Sorted positions where bands of grid rows start (and the end): each band is at least as many rows
    as `neighbour_list` reaches for a radius up to `radius_max`, so every neighbour of a particle lies
    in its band or the next (the sorted order runs row by row) and alternate bands never share one."""
    rows = max(int(math.ceil(radius_max / grid.cell_size)), 1)
    firsts = np.arange(0, grid.ncy, rows) * grid.ncx
    return np.append(grid.cell_start[firsts], grid.cell_start[-1]).astype(np.int64)


@njit(cache=True, parallel=True)
def in_grid_order(order, source, n_real, position, velocity, ghost_velocity, volume, nominal, bed, smoothing,
                  margin, support):
    """The per-particle arrays of the real particles and their ghosts in the grid's sorted order, in one
    pass (a dozen NumPy gathers were 0.7 ms a step at 1e4 particles): `position` holds the real
    particles then the ghosts, `order` is the grid's, `source[k]` the real particle sorted position k
    is or mirrors. Returns positions, velocities, is_real, masses, nominal volumes, beds, smoothing
    lengths, the lengths the list is built for (margin x l) and the search radii (support x those)."""
    n = order.shape[0]
    pos = np.empty((n, 2))
    vel = np.empty((n, 2))
    is_real = np.empty(n, dtype=np.bool_)
    mass = np.empty(n)
    nominal_sorted = np.empty(n)
    bed_sorted = np.empty(n)
    smoothing_sorted = np.empty(n)
    l_search = np.empty(n)
    radius = np.empty(n)
    for k in prange(n):
        o = order[k]
        s = source[k]
        pos[k, 0] = position[o, 0]
        pos[k, 1] = position[o, 1]
        is_real[k] = o < n_real
        if o < n_real:
            vel[k, 0] = velocity[o, 0]
            vel[k, 1] = velocity[o, 1]
        else:
            vel[k, 0] = ghost_velocity[o - n_real, 0]
            vel[k, 1] = ghost_velocity[o - n_real, 1]
        mass[k] = volume[s]
        nominal_sorted[k] = nominal[s]
        bed_sorted[k] = bed[s]
        smoothing_sorted[k] = smoothing[s]
        l_search[k] = margin * smoothing[s]
        radius[k] = support * l_search[k]
    return pos, vel, is_real, mass, nominal_sorted, bed_sorted, smoothing_sorted, l_search, radius


@njit(cache=True, parallel=True)
def to_real(sorted_values, source, is_real, out):
    """out[source[k]] = sorted_values[k] for the real particles among the sorted ones: a sorted-order
    result back in the state's order."""
    for k in prange(sorted_values.shape[0]):
        if is_real[k]:
            for c in range(sorted_values.shape[1]):
                out[source[k], c] = sorted_values[k, c]
