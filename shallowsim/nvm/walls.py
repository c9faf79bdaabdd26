"""NVM walls (SPEC §3, 6.3): nodes are seeded on every wall; wall nodes slide along their wall
(the normal components of their velocity and acceleration are removed) and corner nodes stay.

The nodes then cover the domain, natural-neighbour interpolation is exact for linear fields up
to and on the walls, and the walls close the Green-theorem contour of the cells exactly.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from ..geometry import Domain, points_in_polygon
from ..state import BUFFER_IN, BUFFER_OUT, FLUID, ON_WALL
from .masscells import CORNER, INTERIOR, onto_edge, vertex_kinds

INTERIOR_NODE = INTERIOR   # node_kind of a node off the walls
CORNER_NODE = CORNER       # ... of a node at a domain corner; k >= 0: slides along edge k


def node_kinds(position: np.ndarray, domain: Domain, spacing: float) -> np.ndarray:
    """Wall edge (>= 0), corner or interior of each node, against `domain`."""
    return vertex_kinds(position, domain.vertices, 1e-9 * spacing)


def slide(vectors: np.ndarray, node_kind: np.ndarray, domain: Domain, along_x_only: bool = False) -> None:
    """Slip walls, in place: wall nodes keep the tangential part only, corner nodes nothing; in a
    channel standing for a 1D case every node keeps the x part only."""
    _slide(vectors, node_kind, domain.vertices, along_x_only)


def keep_on_walls(position: np.ndarray, velocity: np.ndarray, node_kind: np.ndarray,
                  corner_position: np.ndarray, domain: Domain) -> int:
    """Wall nodes back onto their wall segment, corners in place, interior nodes inside the domain
    (reflected); returns how many interior nodes were reflected."""
    _project_onto_walls(position, node_kind, corner_position, domain.vertices)
    inner = np.nonzero(node_kind == INTERIOR_NODE)[0]
    outside = inner[~points_in_polygon(position[inner], domain.vertices)]
    if len(outside) == 0:   # the usual case: one compiled pass, no copies
        return 0
    pos, vel = position[outside], velocity[outside]
    moved = domain.reflect_inside(pos, vel)
    position[outside], velocity[outside] = pos, vel
    return moved


@njit(cache=True)
def _slide(vectors, node_kind, vertices, along_x_only):
    m = vertices.shape[0]
    for i in range(vectors.shape[0]):
        if along_x_only:
            vectors[i, 1] = 0.0
        k = node_kind[i]
        if k == CORNER_NODE:
            vectors[i, 0] = 0.0
            vectors[i, 1] = 0.0
        elif k >= 0:
            tx = vertices[(k + 1) % m, 0] - vertices[k, 0]
            ty = vertices[(k + 1) % m, 1] - vertices[k, 1]
            along = (vectors[i, 0] * tx + vectors[i, 1] * ty) / (tx * tx + ty * ty)
            vectors[i, 0] = along * tx
            vectors[i, 1] = along * ty


@njit(cache=True)
def _project_onto_walls(position, node_kind, corner_position, vertices):
    """Wall nodes to the nearest point of their segment, kept off its ends; corners to their place."""
    for i in range(position.shape[0]):
        k = node_kind[i]
        if k == CORNER_NODE:
            position[i, 0] = corner_position[i, 0]
            position[i, 1] = corner_position[i, 1]
        elif k >= 0:
            position[i, 0], position[i, 1] = onto_edge(position[i, 0], position[i, 1], vertices, k, 1e-6)


def boundary_codes(node_kind: np.ndarray, frame_of: np.ndarray, frame_kinds: list[str]) -> np.ndarray:
    """state.boundary: ON_WALL on a wall, BUFFER_IN / BUFFER_OUT in an inflow / outflow buffer, else FLUID."""
    code = np.where(node_kind != INTERIOR_NODE, ON_WALL, FLUID).astype(np.int8)
    for k, kind in enumerate(frame_kinds):
        code[frame_of == k] = BUFFER_IN if kind == "inflow" else BUFFER_OUT
    return code
