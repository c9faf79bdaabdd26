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

    Each wall reflects the particles closer than `radius` to it; at a convex corner
    the ghosts of one wall are reflected once more across the other wall, which
    tiles the corner exactly for right angles and approximately otherwise. Ghosts
    that land inside the fluid (re-entrant corners) are discarded. The normal
    velocity is reversed, the tangential one kept. Returns (positions, velocities,
    index of the source particle).
    """
    if domain.dim == 1:
        return _mirror_1d(domain, position, velocity, radius)
    ghosts_p, ghosts_v, ghosts_src = [], [], []
    per_edge = []
    edges = domain.edges()
    for k, (p0, p1, n) in enumerate(edges):
        if domain.edge_kinds[k] != "wall":
            per_edge.append(None)
            continue
        sel = _near_segment(position, p0, p1, n, radius)
        gp, gv = _reflect(position[sel], velocity[sel], p0, n)
        per_edge.append((gp, gv, sel))
        ghosts_p.append(gp), ghosts_v.append(gv), ghosts_src.append(sel)
    m = len(edges)
    for k in range(m):  # corner between edge k-1 and edge k
        prev, cur = (k - 1) % m, k
        if per_edge[prev] is None or per_edge[cur] is None:
            continue
        t_prev = edges[prev][1] - edges[prev][0]
        t_cur = edges[cur][1] - edges[cur][0]
        if t_prev[0] * t_cur[1] - t_prev[1] * t_cur[0] <= 0:  # reflex or straight vertex
            continue
        gp, gv, src = per_edge[prev]
        p0, _, n = edges[cur]
        dist = (gp - p0) @ n
        sel = (dist >= 0) & (dist < radius)
        if np.any(sel):
            gp2, gv2 = _reflect(gp[sel], gv[sel], p0, n)
            ghosts_p.append(gp2), ghosts_v.append(gv2), ghosts_src.append(src[sel])
    if not ghosts_p:
        return np.empty((0, 2)), np.empty((0, 2)), np.empty(0, dtype=np.int64)
    gp = np.concatenate(ghosts_p)
    gv = np.concatenate(ghosts_v)
    src = np.concatenate(ghosts_src).astype(np.int64)
    outside = ~domain.contains(gp)
    return gp[outside], gv[outside], src[outside]

def _mirror_1d(domain: Domain, position, velocity, radius):
    a, b = domain.vertices[0, 0], domain.vertices[1, 0]
    x = position[:, 0]
    parts = []
    for wall, kind, sel in ((a, domain.edge_kinds[0], x - a < radius), (b, domain.edge_kinds[1], b - x < radius)):
        if kind != "wall":
            continue
        src = np.nonzero(sel)[0]
        gp = position[src].copy()
        gp[:, 0] = 2.0 * wall - gp[:, 0]
        gv = velocity[src].copy()
        gv[:, 0] = -gv[:, 0]
        parts.append((gp, gv, src))
    if not parts:
        return np.empty((0, 2)), np.empty((0, 2)), np.empty(0, dtype=np.int64)
    return (np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts]),
            np.concatenate([p[2] for p in parts]).astype(np.int64))


def _near_segment(position, p0, p1, n, radius):
    """Indices of particles on the inner side of an edge and within `radius` of it."""
    rel = position - p0
    dist = rel @ n
    seg = p1 - p0
    length = np.linalg.norm(seg)
    s = rel @ (seg / length)
    sel = (dist >= 0) & (dist < radius) & (s >= 0) & (s <= length)
    return np.nonzero(sel)[0]


def _reflect(position, velocity, p0, n):
    dist = (position - p0) @ n
    gp = position - 2.0 * dist[:, None] * n
    vn = velocity @ n
    gv = velocity - 2.0 * vn[:, None] * n
    return gp, gv
