"""SPH walls: ghost particles mirrored across the walls (slip, SPEC §2, source §5.5).

Corners: at a convex corner the ghosts of one wall are mirrored once more across the
other, which tiles a right-angled corner exactly; ghosts that land inside the fluid (at
re-entrant corners) are dropped.
"""
from __future__ import annotations

import numpy as np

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


def ghosts(domain: Domain, position: np.ndarray, radius: float):
    """Ghost positions, their (k, 2, 2) reflections (a vector's mirror is R v, a tensor's R G R) and
    the index of the particle each mirrors.

    Each wall reflects the particles closer than `radius` to it; at a convex corner
    the ghosts of one wall are reflected once more across the other wall, which
    tiles the corner exactly for right angles and approximately otherwise. Ghosts
    that land inside the fluid (re-entrant corners) are discarded.
    """
    if domain.dim == 1:
        return _ghosts_1d(domain, position, radius)
    ghosts_p, ghosts_r, ghosts_src = [], [], []
    per_edge = []
    edges = domain.edges()
    for k, (p0, p1, n) in enumerate(edges):
        if domain.edge_kinds[k] != "wall":
            per_edge.append(None)
            continue
        sel = _near_segment(position, p0, p1, n, radius)
        gp = _reflect(position[sel], p0, n)
        mirror = np.broadcast_to(_householder(n), (len(sel), 2, 2))
        per_edge.append((gp, mirror, sel))
        ghosts_p.append(gp), ghosts_r.append(mirror), ghosts_src.append(sel)
    m = len(edges)
    for k in range(m):  # corner between edge k-1 and edge k
        prev, cur = (k - 1) % m, k
        if per_edge[prev] is None or per_edge[cur] is None:
            continue
        t_prev = edges[prev][1] - edges[prev][0]
        t_cur = edges[cur][1] - edges[cur][0]
        if t_prev[0] * t_cur[1] - t_prev[1] * t_cur[0] <= 0:  # reflex or straight vertex
            continue
        gp, mirror, src = per_edge[prev]
        p0, _, n = edges[cur]
        dist = (gp - p0) @ n
        sel = (dist >= 0) & (dist < radius)
        if np.any(sel):
            ghosts_p.append(_reflect(gp[sel], p0, n))
            ghosts_r.append(_householder(n) @ mirror[sel])
            ghosts_src.append(src[sel])
    if not ghosts_p:
        return np.empty((0, 2)), np.empty((0, 2, 2)), np.empty(0, dtype=np.int64)
    gp = np.concatenate(ghosts_p)
    reflection = np.concatenate(ghosts_r)
    src = np.concatenate(ghosts_src).astype(np.int64)
    outside = ~domain.contains(gp)
    return gp[outside], reflection[outside], src[outside]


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


def _householder(n):
    """The reflection across a line of unit normal n: I - 2 n n^T."""
    return np.eye(2) - 2.0 * np.outer(n, n)


def _near_segment(position, p0, p1, n, radius):
    """Indices of particles on the inner side of an edge and within `radius` of it."""
    rel = position - p0
    dist = rel @ n
    seg = p1 - p0
    length = np.linalg.norm(seg)
    s = rel @ (seg / length)
    sel = (dist >= 0) & (dist < radius) & (s >= 0) & (s <= length)
    return np.nonzero(sel)[0]


def _reflect(position, p0, n):
    dist = (position - p0) @ n
    return position - 2.0 * dist[:, None] * n
