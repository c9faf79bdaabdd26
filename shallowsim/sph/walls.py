"""SPH walls: ghost particles mirrored across the walls (slip, SPEC §2, source §5.5).

Corners: at a convex corner the ghosts of one wall are mirrored once more across the
other, which tiles a right-angled corner exactly; ghosts that land inside the fluid (at
re-entrant corners) are dropped.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from ..compiled import njit

from ..geometry import Domain


def mirror_particles(domain: Domain, position: np.ndarray, velocity: np.ndarray, radius: float):
    """Ghost particles mirroring the fluid across every wall within `radius` (slip walls, SPEC §2).

    Returns (positions, velocities, index of the source particle); see `ghosts` for which
    particles are mirrored. The normal velocity is reversed, the tangential one kept.
    """
    gp, reflection, src = ghosts(domain, position, radius)
    return gp, reflect_vectors(reflection, velocity[src]), src


def reflect_vectors(reflection: np.ndarray, vectors: np.ndarray) -> np.ndarray:
    """(k, 2) vectors carried over to their ghosts by the ghosts' (k, 2, 2) reflections."""
    return np.einsum("kab,kb->ka", reflection, vectors)


class WallFrame(NamedTuple):
    """A 2D domain's walls as the compiled mirror reads them: segment starts, ends, inward normals, and
    (wall before, wall after) at each convex corner between two walls."""
    starts: np.ndarray
    ends: np.ndarray
    normals: np.ndarray
    corners: np.ndarray


def wall_frame(domain: Domain) -> WallFrame | None:
    """The domain's WallFrame (None without walls): fixed with the domain, so a solver builds it once."""
    edges = domain.edges()
    walls = [k for k in range(len(edges)) if domain.edge_kinds[k] == "wall"]
    if not walls:
        return None
    slot = {k: w for w, k in enumerate(walls)}
    corners = []
    for k in range(len(edges)):
        prev = (k - 1) % len(edges)
        if prev in slot and k in slot:
            t_prev = edges[prev][1] - edges[prev][0]
            t_cur = edges[k][1] - edges[k][0]
            if t_prev[0] * t_cur[1] - t_prev[1] * t_cur[0] > 0:   # not a reflex or straight vertex
                corners.append((slot[prev], slot[k]))
    return WallFrame(np.array([edges[k][0] for k in walls], dtype=float), np.array([edges[k][1] for k in walls], dtype=float),
                     np.array([edges[k][2] for k in walls], dtype=float), np.array(corners, dtype=np.int64).reshape(-1, 2))


def ghosts(domain: Domain, position: np.ndarray, radius: float, frame: WallFrame | None = None):
    """Ghost positions, their (k, 2, 2) reflections (a vector's mirror is R v, a tensor's R G R) and
    the index of the particle each mirrors.

    Each wall reflects the particles closer than `radius` to it; at a convex corner
    the ghosts of one wall are reflected once more across the other wall, which
    tiles the corner exactly for right angles and approximately otherwise. Ghosts
    that land inside the fluid (re-entrant corners) are discarded. Compiled loops over the
    particles, two a wall, count then fill (whole-array passes were 1.4 ms at 1e4 particles, 0.25 now).
    `frame` is the domain's wall_frame, when the caller keeps it.
    """
    if domain.dim == 1:
        return _ghosts_1d(domain, position, radius)
    if frame is None:
        frame = wall_frame(domain)
    if frame is None:
        return np.empty((0, 2)), np.empty((0, 2, 2)), np.empty(0, dtype=np.int64)
    gp, reflection, src = _mirror(np.ascontiguousarray(position, dtype=float), frame.starts, frame.ends,
                                  frame.normals, float(radius), frame.corners)
    if len(frame.corners) == len(frame.starts):   # a convex domain of walls only: every mirror lies outside
        return gp, reflection, src
    outside = ~domain.contains(gp)
    return gp[outside], reflection[outside], src[outside]


@njit(cache=True, inline="always")
def _near(x, y, x0, y0, sx, sy, length, nx, ny, radius):
    """Distance of (x, y) from the wall's line through (x0, y0), along (sx, sy) of that length with
    normal (nx, ny), when it is on the inner side, closer than radius and alongside the segment; else -1.
    A particle on the wall itself has no mirror (it would be the particle again)."""
    rx, ry = x - x0, y - y0
    dist = rx * nx + ry * ny
    along = (rx * sx + ry * sy) / length
    return dist if 0.0 < dist < radius and 0.0 <= along <= length else -1.0


@njit(cache=True)
def _mirror(position, starts, ends, normals, radius, corners):
    """The particles near each wall mirrored across it (wall by wall, in particle order), then at each
    corner (wall a, wall b) the ghosts of wall a within radius of wall b mirrored across b as well."""
    n, walls = position.shape[0], starts.shape[0]
    first = np.zeros(walls + 1, dtype=np.int64)   # wall w's ghosts are first[w] .. first[w + 1] - 1
    for w in range(walls):
        x0, y0, sx, sy, length, nx, ny = _wall(starts, ends, normals, w)
        count = 0
        for i in range(n):
            if _near(position[i, 0], position[i, 1], x0, y0, sx, sy, length, nx, ny, radius) >= 0.0:
                count += 1
        first[w + 1] = first[w] + count
    room = first[walls]
    for c in range(corners.shape[0]):   # at most every ghost of wall a mirrored again
        room += first[corners[c, 0] + 1] - first[corners[c, 0]]
    gp = np.empty((room, 2))
    reflection = np.empty((room, 2, 2))
    src = np.empty(room, dtype=np.int64)
    k = 0
    for w in range(walls):
        x0, y0, sx, sy, length, nx, ny = _wall(starts, ends, normals, w)
        for i in range(n):
            dist = _near(position[i, 0], position[i, 1], x0, y0, sx, sy, length, nx, ny, radius)
            if dist >= 0.0:
                gp[k, 0] = position[i, 0] - 2.0 * dist * nx
                gp[k, 1] = position[i, 1] - 2.0 * dist * ny
                _householder(reflection, k, nx, ny)
                src[k] = i
                k += 1
    for c in range(corners.shape[0]):
        a, b = corners[c, 0], corners[c, 1]
        nx, ny = normals[b, 0], normals[b, 1]
        for g in range(first[a], first[a + 1]):
            dist = (gp[g, 0] - starts[b, 0]) * nx + (gp[g, 1] - starts[b, 1]) * ny
            if 0.0 <= dist < radius:
                gp[k, 0] = gp[g, 0] - 2.0 * dist * nx
                gp[k, 1] = gp[g, 1] - 2.0 * dist * ny
                _householder(reflection, k, nx, ny)
                reflection[k] = reflection[k] @ reflection[g]
                src[k] = src[g]
                k += 1
    return gp[:k], reflection[:k], src[:k]


@njit(cache=True, inline="always")
def _wall(starts, ends, normals, w):
    """Wall w as (start x, start y, direction x, direction y, length, normal x, normal y)."""
    sx, sy = ends[w, 0] - starts[w, 0], ends[w, 1] - starts[w, 1]
    return starts[w, 0], starts[w, 1], sx, sy, math.sqrt(sx * sx + sy * sy), normals[w, 0], normals[w, 1]


@njit(cache=True, inline="always")
def _householder(out, k, nx, ny):
    """out[k] = the reflection across a line of unit normal n, I - 2 n n^T."""
    out[k, 0, 0] = 1.0 - 2.0 * nx * nx
    out[k, 0, 1] = -2.0 * nx * ny
    out[k, 1, 0] = -2.0 * nx * ny
    out[k, 1, 1] = 1.0 - 2.0 * ny * ny


def _ghosts_1d(domain: Domain, position, radius):
    a, b = domain.vertices[0, 0], domain.vertices[1, 0]
    x = position[:, 0]
    parts = []
    for wall, kind, sel in ((a, domain.edge_kinds[0], x - a < radius), (b, domain.edge_kinds[1], b - x < radius)):
        if kind != "wall":
            continue
        src = np.nonzero(sel)[0]
        gp = position[src].copy()
        gp[:, 0] = 2.0 * wall - gp[:, 0]
        parts.append((gp, src))
    if not parts:
        return np.empty((0, 2)), np.empty((0, 2, 2)), np.empty(0, dtype=np.int64)
    src = np.concatenate([p[1] for p in parts]).astype(np.int64)
    reflection = np.broadcast_to(np.diag([-1.0, 1.0]), (len(src), 2, 2)).copy()
    return np.concatenate([p[0] for p in parts]), reflection, src
