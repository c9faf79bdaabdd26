"""Particles on a lattice, each standing for its lattice cell clipped to the domain.

The cells (square, hexagonal or polar) tile the domain, so the areas sum to the domain
area to round-off; `seed_state` turns them into particles carrying (initial depth x
cell area) of water. Any method may seed this way; NVM seeds its own nodes.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from .geometry import Domain, clip_to_convex, point_segment_distance, points_in_polygon, polygon_centroid, signed_area
from .state import ParticleState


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


def graded_edges(depth_along, surface_along, lo: float, hi: float, spacing: float, dim: int, growth: float,
                 samples_per_cell: int = 16) -> np.ndarray:
    """Cell edges on [lo, hi] whose masses grow by at most a factor 1 + `growth` per cell away from jumps.

    `depth_along(s)` and `surface_along(s)` are the initial depth and free surface as functions of
    the coordinate s alone. The lattice gives a cell the mass h0 spacing^dim, so a jump of the free
    surface (a dam) is a mass jump, which a particle method cannot hold as a contact (10 : 1 left
    a 24 % dip in SPH's dam-break plateau). At each jump between wet states the deep side's masses
    come down to the shallow side's and grow back by 1 + `growth` per cell, its cells refined near
    the jump to (m / h0)^(1/dim). Elsewhere the lattice's masses are kept; an edge falls on every
    jump, so each cell carries the water of one state.
    """
    count = max(8, int(math.ceil(samples_per_cell * (hi - lo) / spacing)))
    jumps, _ = surface_jumps(surface_along, np.linspace(lo, hi, count + 1))
    stops = np.concatenate([[lo], jumps, [hi]])
    # samples that end on every jump, so none straddles one (it would squeeze its neighbour cell)
    pieces = [np.linspace(a, b, max(2, int(math.ceil(samples_per_cell * (b - a) / spacing))) + 1)[:-1]
              for a, b in zip(stops[:-1], stops[1:])]
    fine = np.concatenate(pieces + [[hi]])
    sides = np.cumsum([len(piece) for piece in pieces])[:-1] - 1   # the sample just before each jump
    count = len(fine) - 1
    mid = 0.5 * (fine[1:] + fine[:-1])
    steps = np.diff(fine)
    depth = np.asarray(depth_along(mid), dtype=float)
    wet = depth > 0
    nominal = np.where(wet, depth * spacing ** dim, np.inf)
    mass = nominal.copy()
    for k in sides:   # jump between samples k and k + 1
        if not (wet[k] and wet[k + 1]):
            continue
        ahead = range(k, -1, -1) if depth[k] > depth[k + 1] else range(k + 1, count)
        allowed = min(nominal[k], nominal[k + 1])
        for c in ahead:   # into the deep side, until its own masses are reached
            if not wet[c] or allowed >= nominal[c]:
                break
            mass[c] = min(mass[c], allowed)
            allowed *= 1.0 + growth * steps[c] / (mass[c] / depth[c]) ** (1.0 / dim)
    density = np.where(wet, (depth / np.where(wet, mass, 1.0)) ** (1.0 / dim), 1.0 / spacing)  # cells per metre
    cumulative = np.concatenate([[0.0], np.cumsum(density * steps)])
    edges = [np.array([lo])]
    for a, b in zip(stops[:-1], stops[1:]):
        ca, cb = np.interp([a, b], fine, cumulative)
        n = max(1, int(round(cb - ca)))
        edges.append(np.interp(ca + (cb - ca) * np.arange(1, n + 1) / n, cumulative, fine))
        edges[-1][-1] = b
    return np.concatenate(edges)


def surface_jumps(surface_along, fine, relative: float = 1e-3):
    """Discontinuities of the free surface sampled at the midpoints of `fine`: their positions (by
    bisection, to round-off) and the index k of the sample just before each. A steep but continuous
    stretch is not a jump: after bisection its change vanishes, a jump's stays."""
    mid = 0.5 * (fine[1:] + fine[:-1])
    surface = np.asarray(surface_along(mid), dtype=float)
    change = np.abs(np.diff(surface))
    scale = max(float(np.max(np.abs(surface))), 1e-300)
    positions, sides = [], []
    for k in np.nonzero(change > relative * scale)[0]:
        a, b = mid[k], mid[k + 1]
        ea = surface[k]
        for _ in range(64):
            c = 0.5 * (a + b)
            if c <= a or c >= b:
                break
            if float(surface_along(np.array([c]))[0]) == ea:
                a = c
            else:
                b = c
        left, right = surface_along(np.array([a, b]))
        if abs(right - left) > 0.5 * change[k]:
            positions.append(0.5 * (a + b))
            sides.append(int(k))
    return np.array(positions), np.array(sides, dtype=np.int64)


def seed_graded(domain: Domain, spacing: float, direction, depth_along, surface_along, growth: float,
                estimate: bool = False):
    """Cells graded along `direction` (see graded_edges): a line of cells in 1D; in 2D columns across
    the direction, each cut into square-ish cells of its own width and clipped to the domain.

    With `estimate`, only the number of cells (cheap), so a requested count can be met by
    adjusting `spacing`.
    """
    if domain.dim == 1:
        a, b = domain.vertices[0, 0], domain.vertices[1, 0]
        edges = graded_edges(depth_along, surface_along, a, b, spacing, 1, growth)
        if estimate:
            return len(edges) - 1
        x = 0.5 * (edges[1:] + edges[:-1])
        return Seeding(np.column_stack([x, np.zeros(len(x))]), np.diff(edges), spacing)
    d = np.asarray(direction, dtype=float)
    d = d / np.linalg.norm(d)
    across = np.array([-d[1], d[0]])
    s_all, t_all = domain.vertices @ d, domain.vertices @ across
    edges = graded_edges(depth_along, surface_along, s_all.min(), s_all.max(), spacing, 2, growth)
    t_lo, t_hi = t_all.min(), t_all.max()
    rows = np.maximum(1, np.round((t_hi - t_lo) / np.diff(edges)).astype(np.int64))
    if estimate:
        return int(round(np.sum(rows) * domain.area / ((s_all.max() - s_all.min()) * (t_hi - t_lo))))
    cells, full = [], []
    for a, b, n in zip(edges[:-1], edges[1:], rows):
        t = t_lo + np.arange(n + 1) * ((t_hi - t_lo) / n)
        for c, e in zip(t[:-1], t[1:]):
            corners = np.array([[a, c], [b, c], [b, e], [a, e]])
            cells.append(corners[:, :1] * d + corners[:, 1:] * across)
            full.append((b - a) * (e - c))
    positions, areas, kept = _clip_cells(domain, cells, return_kept=True)
    positions, areas = _merge_slivers(positions, areas, np.asarray(full)[kept] / 3.0)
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
        dist = [point_segment_distance(p, p0, p1) for p0, p1, _ in edges]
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


def _clip_cells(domain: Domain, cells, return_kept: bool = False):
    """Clip each cell to the domain; return centroids and areas of the non-empty pieces (and their cells' indices).

    Cells of fewer than 8 corners, all inside the domain and with no domain vertex in their box, take
    their area and centroid in whole-array passes (the per-cell loop was 3.6 s of a 60 000-particle
    start); the others, a band along the boundary, cell by cell (`_clip_cell`). Both give the same numbers.
    """
    verts = domain.vertices
    counts = np.array([len(cell) for cell in cells])
    all_vertices = np.concatenate(cells)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    corner_inside = np.logical_and.reduceat(points_in_polygon(all_vertices, verts), starts)
    areas = np.zeros(len(cells))
    positions = np.zeros((len(cells), 2))
    done = np.zeros(len(cells), dtype=bool)
    for m in np.unique(counts[corner_inside]):
        if m >= 8:   # numpy sums 8 terms or more pairwise: those cells keep polygon_centroid's own sums
            continue
        group = np.nonzero(corner_inside & (counts == m))[0]
        stack = all_vertices[starts[group, None] + np.arange(m)]          # (cells, m, 2)
        lo, hi = stack.min(axis=1), stack.max(axis=1)
        near_vertex = np.any(np.all((verts[None] > lo[:, None]) & (verts[None] < hi[:, None]), axis=2), axis=1)
        group, stack = group[~near_vertex], stack[~near_vertex]
        areas[group], positions[group] = _polygon_centroids(stack)
        done[group] = True
    for index in np.nonzero(~done)[0]:
        areas[index], positions[index] = _clip_cell(domain, cells[index], corner_inside[index])
    kept = np.nonzero(areas > 1e-14 * max(domain.area, 1.0))[0]
    if return_kept:
        return positions[kept], areas[kept], kept.astype(np.int64)
    return positions[kept], areas[kept]


def _polygon_centroids(stack):
    """polygon_centroid of each of (k, m, 2) polygons, term by term in its order (the same round-off)."""
    x, y = stack[:, :, 0], stack[:, :, 1]
    xn, yn = np.roll(x, -1, axis=1), np.roll(y, -1, axis=1)
    cross = x * yn - xn * y

    def total(terms):   # left to right, as numpy sums fewer than 8 terms
        out = terms[:, 0].copy()
        for k in range(1, terms.shape[1]):
            out += terms[:, k]
        return out

    a = 0.5 * total(cross)
    flat = np.abs(a) < 1e-300
    safe = np.where(flat, 1.0, a)
    centroid = np.column_stack([total((x + xn) * cross) / (6.0 * safe), total((y + yn) * cross) / (6.0 * safe)])
    centroid[flat] = stack[flat].mean(axis=1)
    return np.where(flat, 0.0, np.abs(a)), centroid


def _clip_cell(domain: Domain, cell, all_in: bool):
    """Area and centroid of one cell clipped to the domain; area 0 when it lies outside."""
    verts = domain.vertices
    if all_in and not _has_vertex_inside(verts, cell):
        return polygon_centroid(cell)
    lo_d, hi_d = domain.bounds
    clo, chi = cell.min(axis=0), cell.max(axis=0)
    if np.any(chi < lo_d) or np.any(clo > hi_d):
        return 0.0, np.zeros(2)
    return _clipped_area(verts, cell)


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


def seed_state(case, seeding: Seeding | None = None) -> ParticleState:
    """Particles on the case's lattice (or the given cells), each carrying (initial depth x cell area) of water.

    Cells that would be dry (depth 0) get no particle; the case's checks have made sure
    that some lattice point is wet.
    """
    if seeding is None:
        seeding = seed_particles(case.domain, case.particles.spacing, case.particles.layout or "square",
                                 case.particles.center, case.particles.count_requested)
    pos = seeding.position
    depth = case.initial.depth_at(pos, case.bed)
    wet = depth > 0
    pos, depth, area = pos[wet], depth[wet], seeding.area[wet]
    n = len(depth)
    if n == 0:   # the input layer checked the lattice points: this is a bug, not bad input
        raise RuntimeError("seeding: no particle is wet although the case check found water")
    velocity = np.tile(case.initial.velocity, (n, 1))
    return ParticleState(case.dim, np.ascontiguousarray(pos), velocity, depth * area, depth.copy(),
                         case.bed(pos), np.arange(n, dtype=np.int64), g=case.g)
