"""NVM walls (SPEC §3, 6.3): nodes are seeded on every wall; wall nodes slide along their wall
(the normal components of their velocity and acceleration are removed) and corner nodes stay.

The nodes then cover the domain, natural-neighbour interpolation is exact for linear fields up
to and on the walls, and the walls close the Green-theorem contour of the cells exactly.
"""
from __future__ import annotations

import numpy as np
from ..compiled import njit
from scipy.spatial import cKDTree

from ..geometry import Domain, points_in_polygon
from ..state import BUFFER_IN, BUFFER_OUT, FLUID, ON_WALL
from .masscells import CORNER, INTERIOR, vertex_kinds

INTERIOR_NODE = INTERIOR   # node_kind of a node off the walls
CORNER_NODE = CORNER       # ... of a node at a domain corner; k >= 0: slides along edge k
WALL_END = 1e-6            # wall nodes stay this fraction of their edge off its ends
CORNER_GAP = 0.25          # ... and this many spacings off a corner another node holds


def node_kinds(position: np.ndarray, domain: Domain, spacing: float) -> np.ndarray:
    """Wall edge (>= 0), corner or interior of each node, against `domain`."""
    return vertex_kinds(position, domain.vertices, 1e-9 * spacing)


def slide(vectors: np.ndarray, node_kind: np.ndarray, domain: Domain, along_x_only: bool = False) -> None:
    """Slip walls, in place: wall nodes keep the tangential part only, corner nodes nothing; in a
    channel standing for a 1D case every node keeps the x part only."""
    _slide(vectors, node_kind, domain.vertices, along_x_only)


def keep_on_walls(position: np.ndarray, velocity: np.ndarray, node_kind: np.ndarray,
                  corner_position: np.ndarray, domain: Domain, spacing: float, vertex_tree=None) -> int:
    """Wall nodes back onto their wall segment, corners in place, interior nodes inside the domain
    (reflected); returns how many interior nodes were reflected.

    A wall node that reaches the end of its segment where no node holds the corner (a wet edge
    arriving at a corner of dry land, whose corner node was dropped with the dry ones) becomes that
    corner's node and stops there, as a corner node of a wet domain does: kept off the end, the
    nodes of the two walls would meet in the corner and their cells shrink to nothing. A corner held
    by a node keeps the others CORNER_GAP spacings off, their velocity into it removed there (their
    cells, and the time step, shrank without bound: 0.4 mm off a corner took the step down 125 x).
    `vertex_tree` is a cKDTree of the domain's vertices, when the caller keeps one."""
    vertices = domain.vertices
    held = np.zeros(len(vertices), dtype=np.bool_)
    corners = corner_position[node_kind == CORNER_NODE]
    if len(corners):   # the domain vertex each corner node stands on
        gap, vertex = (vertex_tree if vertex_tree is not None else cKDTree(vertices)).query(corners)
        held[vertex[gap <= 1e-9 * float(np.max(np.ptp(vertices, axis=0)))]] = True
    _project_onto_walls(position, velocity, node_kind, corner_position, vertices, held, CORNER_GAP * spacing)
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
def _project_onto_walls(position, velocity, node_kind, corner_position, vertices, held, corner_gap):
    """Wall nodes to the nearest point of their segment, kept off its ends (corner_gap off a corner
    `held` by a node), unless that end's corner is not held: then the node takes it (see keep_on_walls);
    corners to their place."""
    m = vertices.shape[0]
    for i in range(position.shape[0]):
        k = node_kind[i]
        if k == CORNER_NODE:
            position[i, 0] = corner_position[i, 0]
            position[i, 1] = corner_position[i, 1]
        if k < 0:
            continue
        k1 = (k + 1) % m
        ax, ay = vertices[k, 0], vertices[k, 1]
        ex, ey = vertices[k1, 0] - ax, vertices[k1, 1] - ay
        length2 = ex * ex + ey * ey
        t = ((position[i, 0] - ax) * ex + (position[i, 1] - ay) * ey) / length2
        gap = corner_gap / np.sqrt(length2)
        lo = max(WALL_END, gap) if held[k] else WALL_END
        hi = 1.0 - (max(WALL_END, gap) if held[k1] else WALL_END)
        end = k if t <= lo else (k1 if t >= hi else -1)
        if end >= 0 and not held[end]:
            held[end] = True
            node_kind[i] = CORNER_NODE
            corner_position[i, 0], corner_position[i, 1] = vertices[end, 0], vertices[end, 1]
            position[i, 0], position[i, 1] = vertices[end, 0], vertices[end, 1]
            velocity[i, 0] = velocity[i, 1] = 0.0
            continue
        along = (velocity[i, 0] * ex + velocity[i, 1] * ey) / length2
        if (t < lo and along < 0.0) or (t > hi and along > 0.0):   # stopped short of a held corner
            velocity[i, 0] -= along * ex
            velocity[i, 1] -= along * ey
        t = min(max(t, lo), hi) if lo < hi else 0.5
        position[i, 0], position[i, 1] = ax + t * ex, ay + t * ey


def corner_shares(domain: Domain) -> np.ndarray:
    """2 pi / (interior angle) at each vertex of the domain: how many mirror images of a corner cell
    across its two walls make a full cell (4 at a right angle, 4/3 at a re-entrant one)."""
    vertices = domain.vertices
    incoming = vertices - np.roll(vertices, 1, axis=0)
    outgoing = np.roll(vertices, -1, axis=0) - vertices
    turn = np.arctan2(incoming[:, 0] * outgoing[:, 1] - incoming[:, 1] * outgoing[:, 0],
                      np.sum(incoming * outgoing, axis=1))   # > 0 at a convex corner (counter-clockwise)
    return 2.0 * np.pi / (np.pi - turn)


def mirrored_areas(area: np.ndarray, node_kind: np.ndarray, corner_position: np.ndarray, vertex_tree,
                   shares: np.ndarray) -> np.ndarray:
    """The cells as the nodes' motion sees them: a slip wall is a plane of symmetry, so a wall node's
    cell with its mirror image is twice its area, a corner node's 2 pi / angle times (corner_shares).
    The time step's length is the square root of the smallest (a wall row's half cells do not halve it)."""
    mirrored = np.array(area, dtype=float)
    mirrored[node_kind >= 0] *= 2.0
    corner = np.nonzero(node_kind == CORNER_NODE)[0]
    if len(corner):
        mirrored[corner] *= shares[vertex_tree.query(corner_position[corner])[1]]
    return mirrored


def boundary_codes(node_kind: np.ndarray, frame_of: np.ndarray, frame_kinds: list[str]) -> np.ndarray:
    """state.boundary: ON_WALL on a wall, BUFFER_IN / BUFFER_OUT in an inflow / outflow buffer, else FLUID."""
    code = np.where(node_kind != INTERIOR_NODE, ON_WALL, FLUID).astype(np.int8)
    for k, kind in enumerate(frame_kinds):
        code[frame_of == k] = BUFFER_IN if kind == "inflow" else BUFFER_OUT
    return code
