"""NVM's open edges: rows of buffer nodes that carry the boundary state.

The nodes next to an open edge form a buffer: their velocity is the edge's normal velocity
and their depth its boundary depth (characteristic theory, `boundaries.py`), and the water
in their mass cells is not counted as the domain's.

- Inflow: the row of nodes nearest the edge is the buffer. It moves as a block: all its cells'
  vertices follow its own nodes, and its cells' back edges (the *piston*) sweep into the
  domain at the inflow velocity, so the row brings exactly the water the piston swept. Once the piston is a spacing in, the row joins the flow with the water its cells
  hold (depth x area: that volume enters), and a new buffer row is made in the gap: for each
  piston segment a quadrilateral cell between it and the edge and a node half-way in (the end
  ones on the walls), so every row keeps the lanes of the first.
- Outflow: buffer rows lie beyond the edge, in a strip added to the domain. A node that
  crosses the edge joins them with its water (that volume leaves), and a buffer node more than
  two spacings out is dropped with its cells.

The walls next to an open edge must run along its normal, so that the strips continue them, the
edge must lie along x or y and the lattice be square (rows of nodes along the edge).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..boundaries import OpenEdges
from ..geometry import Domain
from ..state import BUFFER_IN
from .masscells import INTERIOR, MassCells
from .walls import boundary_codes, node_kinds

STRIP_DEPTH = 4.0       # spacings of room beyond each open edge (nodes, cells and their Voronoi cells)
OUTFLOW_ROWS = 2        # buffer rows beyond an outflow edge at t = 0; their cells reach 2 spacings out
DROP_AT = 2.0           # spacings beyond an outflow edge past which a buffer node may be dropped ...
DROP_BY = 3.0           # ... and must be: drops wait for a new inflow row (one rebuild of the cells for both)


@dataclass
class Exchange:
    """What changes after a step: the buffer frame of each node (-1 in the flow), the nodes kept,
    and the inflow edges that need a new row (frame index, piston distance from the edge)."""

    frame_of: np.ndarray
    keep: np.ndarray
    new_rows: list


def layout_problem(domain: Domain) -> str | None:
    """Why NVM's buffer rows cannot be laid along the domain's open edges, or None when they can
    (the input layer reports it under domain.boundaries)."""
    m = len(domain.vertices)
    edges = domain.edges()
    for spec in domain.open_edges:
        p0, p1, _ = edges[spec.index]
        tangent = (p1 - p0) / np.linalg.norm(p1 - p0)
        for neighbour in ((spec.index - 1) % m, (spec.index + 1) % m):
            if domain.edge_kinds[neighbour] != "wall":
                return f"nvm needs walls on both sides of open {spec.name}"
            q0, q1, _ = edges[neighbour]
            if abs((q1 - q0) / np.linalg.norm(q1 - q0) @ tangent) > 1e-9:
                return f"nvm needs the walls next to open {spec.name} at right angles to it"
        if min(abs(tangent[0]), abs(tangent[1])) > 1e-9:
            return f"nvm needs open edges along x or y (the lattice's rows), {spec.name} is slanted"
    return None


class NodeBuffers(OpenEdges):
    def __init__(self, domain: Domain, spacing: float, g: float):
        super().__init__(domain, spacing, g)
        self.physical = domain
        self.extended = _with_strips(domain, {f.spec.index: STRIP_DEPTH * spacing for f in self.frames})
        # the water at t = 0: the domain and the outflow buffers' rows
        self.mass_domain = _with_strips(domain, {f.spec.index: OUTFLOW_ROWS * spacing for f in self.frames
                                                 if f.spec.kind == "outflow"})
        self.row_offset = {}    # inflow frame -> distance of its buffer row from the piston
        self.rows_in = 0
        self.nodes_dropped = 0
        self.next_id = 0

    def lanes(self, frame) -> np.ndarray:
        """Offsets along an edge of the nodes of a row: one on each wall and one per lane between."""
        m = max(1, int(round(frame.length / self.spacing)))
        return np.concatenate([[0.0], (np.arange(m) + 0.5) * frame.length / m, [frame.length]])

    def _row(self, frame, inside: float) -> np.ndarray:
        s = self.lanes(frame)
        return frame.origin + s[:, None] * frame.tangent + inside * frame.normal

    # ------------------------------------------------------------------ t = 0
    def initial_nodes(self, position: np.ndarray):
        """The buffer frame of every seeded node (-1 in the flow; the row nearest an inflow edge is
        its buffer) and the outflow buffers' nodes to add: (frame_of, extra positions, their frames)."""
        frame_of = np.full(len(position), -1, dtype=np.int64)
        extra, extra_frame = [], []
        for k, frame in enumerate(self.frames):
            inside, _ = frame.coordinates(position)
            if frame.spec.kind == "inflow":
                row = (inside < (1.0 - 1e-9) * self.spacing) & frame.facing(position)
                frame_of[row] = k
                self.row_offset[k] = float(np.mean(inside[row])) if np.any(row) else 0.5 * self.spacing
            else:
                for j in range(OUTFLOW_ROWS):
                    pos = self._row(frame, -(j + 0.5) * self.spacing)
                    extra.append(pos)
                    extra_frame.append(np.full(len(pos), k))
        if not extra:
            return frame_of, np.empty((0, 2)), np.empty(0, dtype=np.int64)
        return frame_of, np.concatenate(extra), np.concatenate(extra_frame)

    # ------------------------------------------------------------------ every evaluation
    def velocity_of(self, frame_of: np.ndarray) -> np.ndarray:
        """The imposed velocity of every node (zero for the nodes in the flow)."""
        out = np.zeros((len(frame_of), 2))
        for k, frame in enumerate(self.frames):
            out[frame_of == k] = frame.normal_velocity * frame.normal
        return out

    def depth_of(self, frame_of: np.ndarray) -> np.ndarray:
        out = np.zeros(len(frame_of))
        for k, frame in enumerate(self.frames):
            out[frame_of == k] = frame.depth
        return out

    # ------------------------------------------------------------------ after a step
    def exchange(self, position: np.ndarray, volume: np.ndarray, frame_of: np.ndarray) -> Exchange | None:
        """Nodes joining and leaving the flow (their water counted in and out), nodes dropped, rows due."""
        frame_of = frame_of.copy()
        keep = np.ones(len(frame_of), dtype=bool)
        new_rows = []
        in_flow = frame_of < 0
        for k, frame in enumerate(self.frames):
            if frame.spec.kind != "inflow":
                continue
            inside, _ = frame.coordinates(position)
            mine = np.nonzero(frame_of == k)[0]
            piston = float(np.mean(inside[mine])) - self.row_offset[k] if len(mine) else self.spacing
            if piston >= (1.0 - 1e-9) * self.spacing:   # the row joins, a new one fills the gap
                frame_of[mine] = -1
                self.volume_in += float(np.sum(volume[mine]))
                self.particles_in += len(mine)
                new_rows.append((k, piston))
        outside = {}
        for k, frame in enumerate(self.frames):
            if frame.spec.kind == "outflow":
                outside[k] = -frame.coordinates(position)[0]
        must_drop = any(np.any(out[frame_of == k] > DROP_BY * self.spacing) for k, out in outside.items())
        for k, out in outside.items():
            frame = self.frames[k]
            mine = np.nonzero(frame_of == k)[0]
            back = mine[out[mine] <= 0]                    # flow reversed into the domain
            frame_of[back] = -1
            self.volume_in += float(np.sum(volume[back]))
            self.particles_in += len(back)
            if new_rows or must_drop:
                gone = mine[out[mine] > DROP_AT * self.spacing]
                keep[gone] = False
                self.nodes_dropped += len(gone)
            left = np.nonzero(in_flow & (out > 0) & frame.facing(position))[0]
            frame_of[left] = k
            self.volume_out += float(np.sum(volume[left]))
            self.particles_out += len(left)
        if not new_rows and np.all(keep) and np.all((frame_of < 0) == in_flow):
            return None
        return Exchange(frame_of, keep, new_rows)

    def inflow_row(self, k: int, piston: float, mass: MassCells):
        """A new buffer row for inflow frame k whose piston is `piston` in from the edge.

        Returns (node positions, new vertices, their kinds, polygons, the row node owning each):
        one quadrilateral per piston segment between the piston and the edge, each with its own
        node half-way in, at the segment's middle (the two end ones on the walls), so the rows
        keep the lanes of the first; polygon vertex numbers count the new vertices after the
        existing ones.
        """
        frame = self.frames[k]
        inside, along = frame.coordinates(mass.vertices)
        on_piston = np.nonzero(mass.free & (np.abs(inside - piston) < 1e-6 * self.spacing)
                               & (along > -1e-9 * frame.length) & (along < frame.length * (1 + 1e-9)))[0]
        on_piston = on_piston[np.argsort(along[on_piston])]
        n_old = len(mass.vertices)
        foot = frame.origin + along[on_piston, None] * frame.tangent   # the piston vertices on the edge
        foot_kind = np.where(mass.kind[on_piston] >= 0, mass.kind[on_piston], INTERIOR)
        # counter-clockwise: (tangent, inward normal) is right-handed
        polygons = [np.array([n_old + a, n_old + a + 1, on_piston[a + 1], on_piston[a]])
                    for a in range(len(on_piston) - 1)]
        offsets = 0.5 * (along[on_piston[:-1]] + along[on_piston[1:]])
        offsets[0], offsets[-1] = 0.0, frame.length          # the end nodes on the walls
        self.row_offset[k] = 0.5 * piston
        self.rows_in += 1
        position = frame.origin + offsets[:, None] * frame.tangent + 0.5 * piston * frame.normal
        return position, foot, foot_kind, polygons, np.arange(len(polygons))

    def apply(self, change: Exchange, state, mass: MassCells, domain: Domain, bed) -> tuple[MassCells, bool]:
        """Carry out an exchange on the nodes (state, with their per-node arrays) and their mass cells:
        buffer frames and boundary codes updated, nodes dropped, new inflow rows appended with cells.
        Returns the mass cells and whether the set of nodes changed (the geometry must be rebuilt)."""
        frame_of = state.arrays["frame_of"]
        frame_of[:] = change.frame_of
        kinds = [frame.spec.kind for frame in self.frames]
        state.boundary[:] = boundary_codes(state.arrays["node_kind"], frame_of, kinds)
        if np.all(change.keep) and not change.new_rows:   # nodes only changed sides: same cells
            return mass, False
        if not np.all(change.keep):
            mass = mass.restrict(change.keep, domain.vertices)
            state.take(change.keep)
        for k, piston in change.new_rows:
            frame = self.frames[k]
            pos, vertices, vertex_kind, polygons, owners = self.inflow_row(k, piston, mass)
            mass = mass.extended(vertices, vertex_kind, polygons, state.n + owners, domain.vertices)
            n_new = len(pos)
            ids = self.next_id + np.arange(n_new)
            self.next_id += n_new
            extra = {"node_kind": node_kinds(pos, domain, self.spacing), "frame_of": np.full(n_new, k),
                     "corner_position": pos, "reference_spacing": np.full(n_new, self.spacing)}
            if "column_of" in state.arrays:   # a 1D case's channel: the new row is a cross-section of its own
                extra["column_of"] = np.full(n_new, state.arrays["column_of"].max() + 1)
            state.append(pos, np.tile(frame.normal_velocity * frame.normal, (n_new, 1)), np.zeros(n_new),
                         np.full(n_new, frame.depth), bed(pos), ids, np.full(n_new, BUFFER_IN), **extra)
        state.boundary[:] = boundary_codes(state.arrays["node_kind"], state.arrays["frame_of"], kinds)
        return mass, True

    def report(self) -> dict:
        return {**super().report(), "rows_in": self.rows_in, "nodes_dropped": self.nodes_dropped}


def _with_strips(domain: Domain, depth: dict) -> Domain:
    """The domain with a strip of the given depth outside each listed edge (walls all round); vertices
    left in the middle of a straight wall are removed."""
    verts = domain.vertices
    m = len(verts)
    out = []
    for k in range(m):
        p0, p1, normal = domain.edges()[k]
        out.append(p0)
        if k in depth:
            out.extend([p0 - depth[k] * normal, p1 - depth[k] * normal])
    out = np.array(out)
    keep = []
    for i in range(len(out)):
        a, b, c = out[i - 1], out[i], out[(i + 1) % len(out)]
        cross = (b[0] - a[0]) * (c[1] - b[1]) - (b[1] - a[1]) * (c[0] - b[0])
        keep.append(abs(cross) > 1e-12 * np.linalg.norm(b - a) * np.linalg.norm(c - b))
    return Domain(2, out[np.array(keep)])
