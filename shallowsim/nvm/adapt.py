"""NVM adaptivity (SPEC §3, source 6.5): merge nodes that came too close, split where they spread.

R_I = min_J d_IJ / d0_I over the natural neighbours J, d0_I the node's reference spacing (the
same minimum when the cells were built). R < merge_ratio merges I with its nearest neighbour
(at the midpoint, momentum kept); R > split_ratio inserts a node halfway to the farthest
neighbour. Only interior nodes adapt. The solver then remaps the volumes onto the new Voronoi
cells, which conserves the total exactly.
"""
from __future__ import annotations

import numpy as np
from ..compiled import njit

from ..state import FLUID
from .interpolation import interpolate_fields
from .walls import INTERIOR_NODE


def merge_and_split(state, tri, start_triangles, mode: int, merge_ratio: float, split_ratio: float, bed):
    """Change the nodes in `state` (take and append keep every per-node array in step).

    Returns None when no node adapts, else (keep, renumber, volume, merges, splits): the old nodes
    kept (the new ones follow them), the new index of every old node's water (its own, or the node
    it merged into), the water gathered by each new node before the remap (0 for the inserted
    ones), and how many nodes merged and split.
    """
    reference = state.arrays["reference_spacing"]
    ratio, nearest, farthest = distance_ratio(state.position, tri.nbr_offsets, tri.nbrs, reference)
    interior = state.arrays["node_kind"] == INTERIOR_NODE
    merge = np.nonzero(interior & (ratio < merge_ratio) & interior[nearest])[0]
    split = np.nonzero(interior & (ratio > split_ratio))[0]
    if len(merge) == 0 and len(split) == 0:
        return None
    keep = np.ones(state.n, dtype=bool)
    target = np.arange(state.n)           # where each old node's water goes before the remap
    moved_pos = state.position.copy()
    moved_vel = state.velocity.copy()
    for i in merge:   # pairs, each node at most once (few: a Python loop)
        j = nearest[i]
        if not (keep[i] and keep[j]) or target[i] != i or i == j:
            continue
        vi, vj = state.volume[i], state.volume[j]
        moved_pos[i] = 0.5 * (state.position[i] + state.position[j])
        moved_vel[i] = (vi * state.velocity[i] + vj * state.velocity[j]) / (vi + vj)
        keep[j] = False
        target[j] = i
    split = split[keep[split] & (target[split] == split)]
    # a mutual pair splits once: one node at their midpoint
    split = split[~(np.isin(farthest[split], split) & (farthest[farthest[split]] == split)
                    & (split > farthest[split]))]
    new_pos = 0.5 * (state.position[split] + state.position[farthest[split]])
    new_vel = interpolate_fields(tri, new_pos, start_triangles(split), state.velocity, mode) \
        if len(split) else np.empty((0, 2))
    new_reference = reference[split]
    renumber = (np.cumsum(keep) - 1)[target]
    n_kept = int(keep.sum())
    volume = np.zeros(n_kept + len(split))
    volume[:n_kept] = np.bincount(renumber, weights=state.volume, minlength=n_kept)
    merges = state.n - n_kept
    state.position[:] = moved_pos
    state.velocity[:] = moved_vel
    state.take(keep)
    next_id = int(state.particle_id.max()) + 1
    state.append(new_pos, new_vel, np.zeros(len(split)), np.zeros(len(split)), bed(new_pos),
                 next_id + np.arange(len(split)), np.full(len(split), FLUID), node_kind=INTERIOR_NODE,
                 frame_of=-1, corner_position=new_pos, reference_spacing=new_reference)
    return keep, renumber, volume, merges, len(split)


@njit(cache=True)
def distance_ratio(pos, offsets, nbrs, reference):
    """R_I = min_J d_IJ / reference_I, with the nearest and the farthest natural neighbour."""
    n = pos.shape[0]
    ratio = np.empty(n)
    nearest = np.empty(n, dtype=np.int64)
    farthest = np.empty(n, dtype=np.int64)
    for i in range(n):
        dmin, dmax = np.inf, -1.0
        nearest[i] = i
        farthest[i] = i
        for q in range(offsets[i], offsets[i + 1]):
            j = nbrs[q]
            d = np.sqrt((pos[i, 0] - pos[j, 0]) ** 2 + (pos[i, 1] - pos[j, 1]) ** 2)
            if d < dmin:
                dmin, nearest[i] = d, j
            if d > dmax:
                dmax, farthest[i] = d, j
        ratio[i] = dmin / reference[i]
    return ratio, nearest, farthest
