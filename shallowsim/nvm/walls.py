"""NVM walls (SPEC §3, 6.3): nodes are seeded on every wall; wall nodes slide along their wall
(the normal components of their velocity and acceleration are removed) and corner nodes stay.

The nodes then cover the domain, natural-neighbour interpolation is exact for linear fields up
to and on the walls, and the walls close the Green-theorem contour of the cells exactly.
"""
from __future__ import annotations

import numpy as np

from ..geometry import Domain
from ..state import BUFFER_IN, BUFFER_OUT, FLUID, ON_WALL
from .masscells import CORNER, INTERIOR, vertex_kinds

INTERIOR_NODE = INTERIOR   # node_kind of a node off the walls
CORNER_NODE = CORNER       # ... of a node at a domain corner; k >= 0: slides along edge k


def node_kinds(position: np.ndarray, domain: Domain, spacing: float) -> np.ndarray:
    """Wall edge (>= 0), corner or interior of each node, against `domain`."""
    return vertex_kinds(position, domain.vertices, 1e-9 * spacing)


def slide(vectors: np.ndarray, node_kind: np.ndarray, domain: Domain, along_x_only: bool = False) -> None:
    """Slip walls, in place: wall nodes keep the tangential part only, corner nodes nothing; in a
    channel standing for a 1D case every node keeps the x part only."""
    if along_x_only:
        vectors[:, 1] = 0.0
    on_wall = node_kind >= 0
    if np.any(on_wall):
        edges = node_kind[on_wall]
        v = domain.vertices
        t = v[(edges + 1) % len(v)] - v[edges]
        t /= np.linalg.norm(t, axis=1)[:, None]
        vectors[on_wall] = np.sum(vectors[on_wall] * t, axis=1)[:, None] * t
    vectors[node_kind == CORNER_NODE] = 0.0


def keep_on_walls(position: np.ndarray, velocity: np.ndarray, node_kind: np.ndarray,
                  corner_position: np.ndarray, domain: Domain) -> int:
    """Wall nodes back onto their wall segment, corners in place, interior nodes inside the domain
    (reflected); returns how many interior nodes were reflected."""
    v = domain.vertices
    on_wall = np.nonzero(node_kind >= 0)[0]
    if len(on_wall):
        a = v[node_kind[on_wall]]
        e = v[(node_kind[on_wall] + 1) % len(v)] - a
        t = np.sum((position[on_wall] - a) * e, axis=1) / np.sum(e * e, axis=1)
        position[on_wall] = a + np.clip(t, 1e-6, 1 - 1e-6)[:, None] * e
    corners = node_kind == CORNER_NODE
    position[corners] = corner_position[corners]
    inner = np.nonzero(node_kind == INTERIOR_NODE)[0]
    pos, vel = position[inner], velocity[inner]
    moved = domain.reflect_inside(pos, vel)
    if moved:
        position[inner], velocity[inner] = pos, vel
    return moved


def boundary_codes(node_kind: np.ndarray, frame_of: np.ndarray, frame_kinds: list[str]) -> np.ndarray:
    """state.boundary: ON_WALL on a wall, BUFFER_IN / BUFFER_OUT in an inflow / outflow buffer, else FLUID."""
    code = np.where(node_kind != INTERIOR_NODE, ON_WALL, FLUID).astype(np.int8)
    for k, kind in enumerate(frame_kinds):
        code[frame_of == k] = BUFFER_IN if kind == "inflow" else BUFFER_OUT
    return code
