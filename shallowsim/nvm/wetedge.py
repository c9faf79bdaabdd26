"""NVM's wet edge: dry land has neither nodes nor mass cells (issue 4).

The nodes are seeded over the whole domain, their Voronoi cells become the mass cells, then
the dry nodes and their cells are dropped; the vertices the wet cells shared with them form
the wet edge (`MassCells.free`). A wet-edge vertex moves with the mean displacement of the
nodes whose cells it bounds and feels the pressure of those cells only (the dry side pushes
back with nothing), so the edge is driven outward by the water behind it.

When a mass cell tangles, the cells are rebuilt as at t = 0 with dry nodes put back beyond the
wet edge, and the volumes are overlaid onto them, second order (`remap_wet_edge`).
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from ..geometry import Domain
from . import geometry as geo
from .forces import limited_gradients
from .masscells import MassCells
from .remap import remap_volumes


def first_mass_cells(position: np.ndarray, wet: np.ndarray, water: Domain, domain: Domain,
                     spacing: float) -> MassCells:
    """Mass cells of the wet nodes only: the Voronoi cells of all seeded nodes in the water's domain
    (with open edges, the domain and the outflow buffers), dry ones dropped."""
    pieces = geo.convex_pieces(water)
    tri = geo.triangulate(np.ascontiguousarray(position), water, len(pieces) == 1)
    cells = geo.voronoi_cells(tri, geo.pieces_arrays(pieces), spacing)
    return MassCells.from_voronoi(cells, domain.vertices, spacing).restrict(wet, domain.vertices)


def remap_wet_edge(old: MassCells, untangled: np.ndarray, state, cells: geo.VoronoiCells, domain: Domain,
                   packed_pieces, convex: bool, spacing: float) -> MassCells:
    """New mass cells built as at t = 0 and the volumes overlaid onto them (state.volume, in place).

    The cells go back to `untangled`, the vertices before this move: their union is the wet area.
    Dry nodes are put back beyond it: each wet-edge cell's node mirrored across the line of its wet
    edge (so the new edge runs along the old one) and, for a node that has run out of its cell (at a
    ragged front), nodes a spacing (or its nearest neighbour's distance) away ahead of and beside
    it, its old cell grown to the convex hull of the cell and the node. Dry nodes in the water or
    outside the domain are left out, and those closer together than a fifth of the spacing count
    once. The Voronoi cells of wet and dry nodes together, dry ones dropped, are the new mass cells,
    and each old (or grown) cell hands its volume to the new cells it overlaps, with a limited
    linear depth (`cells`, the current Voronoi cells, give the gradient's neighbours).
    """
    old.vertices[:] = untangled
    ran_out = np.nonzero(old.owner_at(state.position) < 0)[0]
    source = old.reaching(state.position, ran_out) if len(ran_out) else old
    dry = old.wet_edge_mirrors(state.position, domain.vertices)
    if len(ran_out):
        node = state.position[ran_out]
        gap = np.maximum(cKDTree(state.position).query(node, 2)[0][:, 1], spacing)
        turn = np.exp(0.25j * np.pi * np.arange(8))
        step = gap[:, None, None] * np.stack([turn.real, turn.imag], -1)
        away = node - old.centroids(state.n)[ran_out]
        along = np.einsum("kjd,kd->kj", step, away) / (gap * np.linalg.norm(away, axis=1))[:, None]
        ahead = along >= -1e-9          # ahead and beside (the perpendicular pair), not behind
        dry = np.concatenate([dry, (node[:, None] + step)[ahead]])
    dry = dry[domain.contains(dry) & (domain.edge_distance(dry) > 0.01 * spacing) & (source.owner_at(dry) < 0)]
    drop = np.zeros(len(dry), dtype=bool)
    for i, j in cKDTree(dry).query_pairs(0.2 * spacing, output_type="ndarray"):
        if not drop[i]:       # greedy: the first of a close pair stays
            drop[j] = True
    points = np.ascontiguousarray(np.concatenate([state.position, dry[~drop]]))
    new_cells = geo.voronoi_cells(geo.triangulate(points, domain, convex), packed_pieces, spacing)
    wet = np.arange(len(points)) < state.n
    mass = MassCells.from_voronoi(new_cells, domain.vertices, spacing).restrict(wet, domain.vertices)
    depth = np.ascontiguousarray((state.volume / source.node_areas(state.n))[:, None])
    gradient = limited_gradients(cells.poly_start, cells.poly_vert, cells.label, state.position, depth)[:, 0]
    state.volume[:] = remap_volumes(source, state.volume, mass.as_cells(state.n), gradient)
    return mass
