"""Conservative remaps of the mass cells' volumes onto new cells (SPEC §3.1, remark 6.4.3).

When a mass cell inverts, self-intersects or degenerates, each old cell hands its volume to
the new cells in proportion to the area they share with it (a polygon overlay), so the total
is unchanged to round-off. In a closed, wet domain the new cells are the current Voronoi
cells (`onto_voronoi`); at a wet edge they are built by wetedge.py, and the overlay takes a
linear depth in each old cell, since cells at a front are long.
"""
from __future__ import annotations

import numpy as np
from ..compiled import njit, prange

from .geometry import MAXV, VoronoiCells
from .masscells import BucketGrid, MassCells, boxes, rank_in_group


def onto_voronoi(mass: MassCells, volume: np.ndarray, cells: VoronoiCells, domain_vertices: np.ndarray,
                 spacing: float) -> tuple[MassCells, np.ndarray]:
    """The current Voronoi cells as the new mass cells, and the volumes handed to them."""
    return MassCells.from_voronoi(cells, domain_vertices, spacing), remap_volumes(mass, volume, cells)


def _overlap_candidates(old_lo, old_hi, new_lo, new_hi) -> tuple:
    """(old, new) pairs of polygons whose bounding boxes share a bucket, grouped by old polygon."""
    grid = BucketGrid(np.concatenate([old_lo, new_lo]), np.concatenate([old_hi, new_hi]))
    new_box, new_bucket = grid.covering(new_lo, new_hi)
    order = np.argsort(new_bucket, kind="stable")
    new_box, new_bucket = new_box[order], new_bucket[order]
    old_box, old_bucket = grid.covering(old_lo, old_hi)
    left = np.searchsorted(new_bucket, old_bucket, side="left")
    count = np.searchsorted(new_bucket, old_bucket, side="right") - left
    pair_old = np.repeat(old_box, count)
    pair_new = new_box[np.repeat(left, count) + rank_in_group(count)]
    code = np.unique(pair_old * len(new_lo) + pair_new)        # once each, sorted by old polygon
    return code // len(new_lo), code % len(new_lo)



@njit(cache=True)
def _clip_convex(sx, sy, n, cx, cy, m, ox, oy, tx, ty):
    """Sutherland–Hodgman: polygon s (any simple shape) inside convex CCW polygon c; returns its area and
    first moments (the integrals of x and y over it).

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
    area = mx = my = 0.0
    for k in range(cnt):
        k1 = k + 1 if k + 1 < cnt else 0
        cross = ox[k] * oy[k1] - ox[k1] * oy[k]
        area += cross
        mx += (ox[k] + ox[k1]) * cross
        my += (oy[k] + oy[k1]) * cross
    return 0.5 * area, mx / 6.0, my / 6.0


@njit(cache=True, parallel=True)
def _overlaps(old_owner, old_vert, old_index, old_xy, cand_start, cand, new_poly_vert, new_x, new_y,
              new_poly_owner, out_node, out_area, out_moment):
    """For each old polygon, its overlap area and first moments with each candidate new polygon (flat,
    cand order)."""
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
            out_area[q], out_moment[q, 0], out_moment[q, 1] = _clip_convex(sx, sy, n, new_x[cs:ce], new_y[cs:ce],
                                                                           ce - cs, ox, oy, tx, ty)


def remap_volumes(mass: MassCells, volume: np.ndarray, cells: VoronoiCells,
                  gradient: np.ndarray | None = None) -> np.ndarray:
    """Hand each old mass cell's volume to the new cells it overlaps, in proportion to the overlap.

    Candidates are the new cells whose bounding boxes share a bucket with the old cell's. With a depth
    `gradient` (N, 2) the depth in an old polygon is its node's mean depth plus the gradient about the
    polygon's centroid (second order; kept above a tenth of the mean, so that every overlap gets
    water), else constant. The shares are normalised by what was actually found, so every old volume
    is passed on whole and the total is conserved to round-off.
    """
    n_nodes = len(volume)
    poly_area = np.maximum(mass.polygon_areas(), 0.0)
    old_area = np.bincount(mass.poly_owner, weights=poly_area, minlength=n_nodes)
    old_lo, old_hi = boxes(mass.poly_vert, mass.vertices[mass.vert_index])
    new_lo, new_hi = boxes(cells.poly_vert, np.column_stack([cells.x, cells.y]))
    poly_of_entry, cand = _overlap_candidates(old_lo, old_hi, new_lo, new_hi)
    cand_start = np.searchsorted(poly_of_entry, np.arange(len(mass.poly_owner) + 1))
    out_node = np.empty(len(cand), dtype=np.int64)
    out_area = np.empty(len(cand))
    out_moment = np.empty((len(cand), 2))
    _overlaps(mass.poly_owner, mass.poly_vert, mass.vert_index, mass.vertices, cand_start, cand,
              cells.poly_vert, cells.x, cells.y, cells.poly_owner, out_node, out_area, out_moment)
    found = out_area > 0
    weight = np.where(found, out_area, 0.0)
    if gradient is not None:
        owner = mass.poly_owner[poly_of_entry]
        depth = volume / np.maximum(old_area, 1e-300)
        whole = np.bincount(poly_of_entry, weights=weight, minlength=len(mass.poly_owner))
        centroid = np.column_stack([np.bincount(poly_of_entry, weights=np.where(found, out_moment[:, k], 0.0),
                                                minlength=len(mass.poly_owner)) for k in range(2)])
        centroid /= np.maximum(whole, 1e-300)[:, None]        # of the part of each old polygon found
        linear = depth[owner] * weight + np.sum(gradient[owner] * (np.where(found[:, None], out_moment, 0.0)
                                                                   - centroid[poly_of_entry] * weight[:, None]), axis=1)
        weight = np.maximum(linear, 0.1 * depth[owner] * weight)   # every overlap keeps some water
    poly_total = np.bincount(poly_of_entry, weights=weight, minlength=len(mass.poly_owner))
    # the volume an old polygon carries: its share of the owner's volume, by area
    poly_volume = volume[mass.poly_owner] * poly_area / np.maximum(old_area[mass.poly_owner], 1e-300)
    given = poly_total > 0
    share = weight / np.maximum(poly_total[poly_of_entry], 1e-300)
    new_volume = np.zeros(n_nodes)
    np.add.at(new_volume, out_node, poly_volume[poly_of_entry] * share)
    # whatever an owner could not hand on (collapsed polygons, no overlap found) stays with it
    handed = np.bincount(mass.poly_owner[given], weights=poly_volume[given], minlength=n_nodes)
    new_volume += volume - handed
    return new_volume
