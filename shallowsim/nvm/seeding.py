"""NVM nodes: equally spaced nodes on every wall (corners included) and an interior lattice.

Nodes on the boundary make the Delaunay triangulation cover the whole domain, so
natural-neighbour interpolation is exact for linear fields up to and on the walls.
Interior lattice points closer than half a spacing to a wall are dropped.
"""
from __future__ import annotations

import math

import numpy as np

from ..geometry import Domain, points_in_polygon

EDGE_NONE = -1   # interior node


def boundary_nodes(domain: Domain, spacing: float):
    """Nodes along each wall at about `spacing`; returns positions, edge index (-1 at corners), corner flags.

    Open edges get no nodes, and their ends no corner: the walls next to them start half a
    spacing away, as the interior lattice does.
    """
    verts = domain.vertices
    m = len(verts)
    is_open = [kind != "wall" for kind in domain.edge_kinds]
    pos, edge, corner = [], [], []
    for k in range(m):
        if is_open[k]:
            continue
        p0, p1 = verts[k], verts[(k + 1) % m]
        length = float(np.linalg.norm(p1 - p0))
        start = 0.5 if is_open[k - 1] else 0.0         # offset of the first node, in steps
        end = 0.5 if is_open[(k + 1) % m] else 1.0     # gap after the last (the next corner is the next edge's)
        n = max(1, int(round(length / spacing - start - end + 1)))
        step = 1.0 / (start + end + n - 1)
        for i in range(n):          # the corner at p0 (unless open), then points strictly inside the edge
            at_corner = i == 0 and start == 0.0
            pos.append(p0 + (p1 - p0) * (start + i) * step)
            edge.append(-1 if at_corner else k)
            corner.append(at_corner)
    return np.array(pos), np.array(edge, dtype=np.int64), np.array(corner, dtype=bool)


def interior_lattice(domain: Domain, spacing: float, layout: str, center=None, jitter: float = 0.0,
                     seed: int = 0) -> np.ndarray:
    """Lattice points inside the domain at least half a spacing from every edge."""
    lo, hi = domain.bounds
    if layout == "polar":
        c = np.asarray(center if center is not None else 0.5 * (lo + hi), dtype=float)
        rmax = float(np.max(np.linalg.norm(domain.vertices - c, axis=1)))
        pts = [c]
        for k in range(1, int(math.ceil(rmax / spacing)) + 1):
            count = max(3, int(round(2 * math.pi * k)))
            theta = (np.arange(count) + 0.5 * (k % 2)) * 2 * math.pi / count
            pts.extend(c + k * spacing * np.column_stack([np.cos(theta), np.sin(theta)]))
        pts = np.array(pts)
    elif layout == "hex":
        dy = spacing * math.sqrt(3) / 2
        ys = np.arange(lo[1] + dy / 2, hi[1], dy)
        rows = []
        for j, y in enumerate(ys):
            xs = np.arange(lo[0] + spacing * (0.5 + 0.5 * (j % 2)), hi[0], spacing)
            rows.append(np.column_stack([xs, np.full(len(xs), y)]))
        pts = np.concatenate(rows)
    else:
        xs = np.arange(lo[0] + spacing / 2, hi[0], spacing)
        ys = np.arange(lo[1] + spacing / 2, hi[1], spacing)
        gx, gy = np.meshgrid(xs, ys)
        pts = np.column_stack([gx.ravel(), gy.ravel()])
    if jitter > 0:
        pts = pts + np.random.default_rng(seed).uniform(-jitter, jitter, pts.shape) * spacing
    pts = np.ascontiguousarray(pts)
    inside = points_in_polygon(pts, domain.vertices)
    pts = pts[inside]
    return pts[domain.edge_distance(pts) >= 0.5 * spacing - 1e-12]
