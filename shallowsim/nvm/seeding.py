"""NVM nodes: equally spaced nodes on every wall (corners included) and an interior lattice.

Nodes on the boundary make the Delaunay triangulation cover the whole domain, so
natural-neighbour interpolation is exact for linear fields up to and on the walls.
Interior lattice points closer than half a spacing to a wall are dropped. With open
edges, the buffers' nodes are added (buffers.py); with dry land, `wet` says which nodes
carry water (the solver keeps only those, see wetedge.py).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..geometry import Domain, points_in_polygon
from .walls import node_kinds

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


@dataclass
class SeededNodes:
    position: np.ndarray     # (N, 2), wall nodes first
    node_kind: np.ndarray    # walls.node_kinds against the nodes' domain
    frame_of: np.ndarray     # the open-edge buffer of each node, -1 in the flow
    depth: np.ndarray        # the initial depth at each node
    wet: np.ndarray          # nodes that carry water (buffer nodes always do)


def seed_nodes(case, physical: Domain, domain: Domain, buffers, spacing: float, jitter: float,
               columns: bool) -> SeededNodes:
    """All nodes at t = 0, wet and dry: on the walls of the `physical` domain, an interior lattice
    (or, for a 1D case's channel, columns of nodes at the wall nodes' x that move as one), and the
    open edges' buffer nodes; kinds against `domain` (the physical one with the buffers' strips)."""
    bpos, _, _ = boundary_nodes(physical, spacing)
    if columns:
        (a, y0), (b, y1) = physical.bounds
        xs = np.unique(bpos[(bpos[:, 1] == y0) & (bpos[:, 0] > a) & (bpos[:, 0] < b), 0])
        lanes = np.arange(y0 + 0.5 * spacing, y1 - 0.25 * spacing, spacing)
        inner = np.column_stack([np.repeat(xs, len(lanes)), np.tile(lanes, len(xs))])
    else:
        inner = interior_lattice(physical, spacing, case.particles.layout or "hex", case.particles.center, jitter)
    pos = np.concatenate([bpos, inner])
    frame_of = np.full(len(pos), -1, dtype=np.int64)
    if buffers is not None:
        frame_of, extra, extra_frame = buffers.initial_nodes(pos)
        pos, frame_of = np.concatenate([pos, extra]), np.concatenate([frame_of, extra_frame])
    pos = np.ascontiguousarray(pos)
    depth = case.initial.depth_at(pos, case.bed)
    return SeededNodes(pos, node_kinds(pos, domain, spacing), frame_of, np.maximum(depth, 0.0),
                       (depth > 0) | (frame_of >= 0))
