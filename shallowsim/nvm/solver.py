"""The Natural Volume Method for the shallow-water equations (SPEC §3, source chapters 6 and 7).

Each evaluation:
1. the mass cells' vertices move by the natural-neighbour interpolation of the
   nodes' displacement since the last evaluation (walls slide, corners stay);
   depth h_I = V_I / (area of I's mass cells);
2. the Delaunay triangulation of the current nodes is repaired by edge flips (or
   rebuilt), and their Voronoi cells clipped to the domain are built;
3. the accelerations, by one of two momentum forms:

   compatible (default): the pressure acts on the mass cells. Each mass cell J has
   a flat free surface eta_J = h_J + z(x_J); its pressure pushes every vertex v with
   (g/2)(eta_J - z(v))^2 dA_J/dv, and the vertex forces go to the nodes with the
   same natural-neighbour weights that move the vertices (their transpose):

       F_I = sum_v phi_I(v) sum_{J around v} (g/2)(eta_J - z(v))^2 dA_J/dv,   a_I = F_I / V_I

   It is minus the derivative of the cells' potential energy, so on a flat bed it
   conserves momentum and energy exactly and no mode can grow, and it is zero for a
   lake at rest on any bed and any node layout (the areas around a vertex sum to a
   constant).

   source: (7.9) on the Voronoi cell, with the factor 1/2 the source drops (SPEC §3),

       a_I = -(1/A_I) sum_edges (g eta~_e + Pi_IJ / 2) n_e s_e,

   eta~ at the edge midpoint by natural-neighbour interpolation (or the mean).

   Both add the Rusanov viscosity Pi_IJ = -alpha lambda_IJ u_IJ.r_IJ / sqrt(r^2 + eps^2)
   on the Voronoi edges (alpha where nodes approach, alpha_expansion where they recede); with
   `viscosity: muscl` (default) the receding jumps are those of limited reconstructions.

Walls: nodes are seeded on every wall; wall nodes slide along it (the normal
velocity and acceleration are removed) and corner nodes stay. The nodes then
cover the domain, interpolation is exact for linear fields up to the walls, and
wall edges close the Green-theorem contour exactly.

Dry land (SPEC §1 wet-dry, issue 4): dry land has neither nodes nor mass cells. The nodes
are seeded over the whole domain, their Voronoi cells become the mass cells, then the dry
nodes and their cells are dropped; the vertices the wet cells shared with them form the
wet edge. A wet-edge vertex moves with the mean displacement of the nodes whose cells it
bounds and feels the pressure of those cells only (the dry side pushes back with nothing),
so the edge is driven outward by the water behind it and the front cells thin as they
stretch; depths stay V/A > 0 and no node has zero volume. The water's pressure on a vertex
above its free surface is zero ((eta - z)^2 is taken for eta > z only). The Voronoi cells of
nodes at the edge reach over dry land: they carry no water, and the viscous coupling through
their edges is limited to 2 |x_I - x_J| of edge length. When a mass cell tangles, the cells are
rebuilt as at t = 0 with dry nodes put back beyond the wet edge (mirrors of the edge cells' nodes
across it) and the volumes are overlaid onto them, second order (`_remap_wet_edge`). Adaptivity
is off with a wet edge.

Open edges (issue 4): rows of buffer nodes carry the boundary state in and out (`openedges.py`);
their cells end at free vertices as at a wet edge, and remaps and adaptivity are off.
"""
from __future__ import annotations

import numpy as np
from numba import njit, prange
from scipy.spatial import cKDTree

from ..case import CaseError
from ..geometry import Domain
from ..state import BUFFER_IN, BUFFER_OUT, ParticleState
from . import geometry as geo
from .interpolation import LAPLACE, SIBSON, interpolate_fields, merge_weights, weights
from .masscells import MassCells, remap_volumes
from .openedges import NodeBuffers, node_kinds
from .parameters import NVMParameters
from .seeding import boundary_nodes, interior_lattice

INTERIOR_NODE = -1
CORNER_NODE = -2
INTERNAL = geo.INTERNAL


class NVMSolver:
    name = "nvm"

    def __init__(self, params: NVMParameters, domain: Domain, bed, g: float, spacing: float):
        if domain.dim != 2:
            raise CaseError("method: nvm needs a 2D domain (polygon or rectangle); use sph for a 1D interval")
        self.physical = domain
        self.buffers = NodeBuffers(domain, spacing, g) if domain.open_edges else None
        if self.buffers is not None:
            if params.adapt:
                raise CaseError("nvm.adapt: not available with open edges (their buffer rows change the nodes)")
            domain = self.buffers.extended   # the nodes' domain: strips beyond the open edges
        if domain.along_x_only and params.adapt:
            raise CaseError("nvm.adapt: not available for a 1D case (its cross-sections move as one)")
        self.params = params
        self.domain = domain
        self.bed_field = bed
        self.g = float(g)
        self.spacing = float(spacing)
        self.mode = SIBSON if params.interpolation == "sibson" else LAPLACE
        self.pieces = geo.convex_pieces(domain)
        self.packed = geo.pieces_arrays(self.pieces)
        self.convex = len(self.pieces) == 1
        self.momentum = params.momentum
        self.tri: geo.Triangulation | None = None
        self.cells: geo.VoronoiCells | None = None
        self.mass: MassCells | None = None
        self.vertex_weights = None
        self.node_kind = np.empty(0, dtype=np.int64)
        self.frame_of = np.empty(0, dtype=np.int64)   # open-edge buffer of each node, -1 in the flow
        self.column_of = None       # a 1D case's channel: the cross-section of each node (they move as one)
        self.wet_edge = False       # dry land in the domain: the mass cells end at a wet edge
        self.counts = {"remaps": 0, "qhull_rebuilds": 0, "merges": 0, "splits": 0}
        self._prev_position = None

    # ------------------------------------------------------------------ seeding
    def seed(self, case) -> ParticleState:
        """Nodes on every wall (corners included) and an interior lattice; depth from the initial state."""
        s = case.particles.spacing
        layout = case.particles.layout or "hex"
        if self.buffers is not None and layout != "square":
            raise CaseError(f"particles.layout: nvm's open edges need the square lattice (rows of nodes along "
                            f"the edge), got {layout}")
        bpos, _, _ = boundary_nodes(self.physical, s)
        if self.physical.along_x_only:   # columns of nodes at the walls' nodes: each column moves as one
            (a, y0), (b, y1) = self.physical.bounds
            columns = np.unique(bpos[(bpos[:, 1] == y0) & (bpos[:, 0] > a) & (bpos[:, 0] < b), 0])
            lanes = np.arange(y0 + 0.5 * s, y1 - 0.25 * s, s)
            inner = np.column_stack([np.repeat(columns, len(lanes)), np.tile(lanes, len(columns))])
        else:
            inner = interior_lattice(self.physical, s, layout, case.particles.center, self.params.jitter)
        pos = np.concatenate([bpos, inner])
        frame_of = np.full(len(pos), -1, dtype=np.int64)
        if self.buffers is not None:
            frame_of, extra, extra_frame = self.buffers.initial_nodes(pos)
            pos, frame_of = np.concatenate([pos, extra]), np.concatenate([frame_of, extra_frame])
        pos = np.ascontiguousarray(pos)
        kind = node_kinds(pos, self.domain, s)
        depth = case.initial.depth_at(pos, case.bed)
        wet = (depth > 0) | (frame_of >= 0)
        if self.buffers is not None:
            for frame in self.buffers.frames:
                inside, _ = frame.coordinates(pos)
                if not np.any((depth > 0) & (inside > 0) & (inside < s) & frame.facing(pos)):
                    raise CaseError(f"domain.boundaries: nvm needs water along open {frame.spec.name} "
                                    "at t = 0 (no wet-edge rows at open edges)")
        if not np.any(wet & (frame_of < 0)):
            raise CaseError("initial: no water in the domain (every node is dry)")
        self.wet_edge = not np.all(wet)
        if self.wet_edge or self.buffers is not None:
            self._first_mass_cells(pos, wet)
            pos, depth, kind, frame_of = np.ascontiguousarray(pos[wet]), depth[wet], kind[wet], frame_of[wet]
        self.node_kind, self.frame_of = kind, frame_of
        if self.physical.along_x_only:
            self.column_of = np.unique(np.round(pos[:, 0] / (1e-6 * s)), return_inverse=True)[1].ravel()
        n = len(pos)
        self.corner_position = pos.copy()
        velocity = np.tile(case.initial.velocity, (n, 1))
        self._constrain_vectors(velocity)
        if self.buffers is not None:
            self.buffers.next_id = n
        return ParticleState(2, pos, velocity, np.zeros(n), np.maximum(depth, 0.0), case.bed(pos), np.arange(n),
                             g=case.g, boundary=self._boundary_codes())

    def _first_mass_cells(self, pos: np.ndarray, wet: np.ndarray) -> None:
        """Mass cells of the wet nodes only: the Voronoi cells of all seeded nodes in the water's domain
        (with open edges, the domain and the outflow buffers), dry ones dropped."""
        if self.params.momentum != "compatible":
            what = "dry areas" if self.wet_edge else "open edges"
            raise CaseError(f"nvm.momentum: {what} need the compatible form, got {self.params.momentum}")
        if self.wet_edge and self.params.adapt:
            raise CaseError("nvm.adapt: not available with dry areas (the wet edge is not remapped)")
        water = self.buffers.mass_domain if self.buffers is not None else self.domain
        pieces = geo.convex_pieces(water)
        tri = geo.triangulate(np.ascontiguousarray(pos), water, len(pieces) == 1)
        cells = geo.voronoi_cells(tri, geo.pieces_arrays(pieces), self.spacing)
        self.mass = MassCells.from_voronoi(cells, self.domain.vertices, self.spacing).restrict(wet, self.domain.vertices)

    def _boundary_codes(self) -> np.ndarray:
        """state.boundary: 1 on a wall, 2 / 3 in an inflow / outflow buffer, else 0."""
        code = (self.node_kind != INTERIOR_NODE).astype(np.int8)
        if self.buffers is not None:
            for k, frame in enumerate(self.buffers.frames):
                code[self.frame_of == k] = BUFFER_IN if frame.spec.kind == "inflow" else BUFFER_OUT
        return code

    def initialise(self, state) -> None:
        """Voronoi cells of the seeded nodes become the mass cells: V_I = h_I A_I."""
        if len(self.node_kind) != state.n:   # a state not made by seed(): every node interior
            if self.buffers is not None:
                raise CaseError("domain.boundaries: open edges need the nodes NVM seeds itself")
            self.node_kind = np.full(state.n, INTERIOR_NODE, dtype=np.int64)
            self.frame_of = np.full(state.n, -1, dtype=np.int64)
            self.corner_position = state.position.copy()
            self.mass, self.wet_edge = None, False
        state.boundary = self._boundary_codes()
        self._geometry(state)
        if not self.fixed_cells:
            self.mass = MassCells.from_voronoi(self.cells, self.domain.vertices, self.spacing)
        state.volume[:] = state.depth * self.mass.node_areas(state.n)
        self._update_depth(state)
        self._prev_position = state.position.copy()
        self.reference_spacing, _, _ = _distance_ratio(state.position, self.tri.nbr_offsets, self.tri.nbrs,
                                                       np.ones(state.n))

    @property
    def fixed_cells(self) -> bool:
        """The mass cells end at free vertices (a wet edge or open edges): no remap onto Voronoi cells."""
        return self.wet_edge or self.buffers is not None

    # ------------------------------------------------------------------ geometry
    def _geometry(self, state) -> None:
        """Delaunay (repaired by flips, rebuilt by Qhull when a triangle inverted) and the Voronoi cells."""
        if self.tri is None or self.tri.n != state.n:
            self.tri = geo.triangulate(state.position, self.domain, self.convex)
            self.counts["qhull_rebuilds"] += 1
        else:
            self.tri, rebuilt = geo.update(self.tri, state.position, self.domain, self.convex)
            self.counts["qhull_rebuilds"] += int(rebuilt)
        self.cells = geo.voronoi_cells(self.tri, self.packed, self.spacing)

    def _start_triangles(self, nodes: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray(np.maximum(self.tri.node_tri[nodes], 0))

    def _update_depth(self, state) -> None:
        """h = V / mass-cell area, the bed under the nodes, and the weights that carry the vertices."""
        areas = self.mass.node_areas(state.n)
        state.depth = state.volume / areas
        state.bed = self.bed_field(state.position)
        if self.buffers is not None:   # the buffers' water is what their boundary depth says
            self.buffers.update_states(state, state.time)
            buffered = self.frame_of >= 0
            state.depth[buffered] = self.buffers.depth_of(self.frame_of)[buffered]
            state.volume[buffered] = state.depth[buffered] * areas[buffered]
        mass = self.mass
        if mass.free is None or not np.any(mass.free):
            self.vertex_weights = weights(self.tri, mass.vertices, self._start_triangles(mass.hint_node), self.mode)
            return
        parts, by_owners = [mass.free_weights], mass.free
        inflow = self._inflow_buffer_nodes()
        if np.any(inflow):
            # an inflow buffer row moves as a block with its edge: its cells' vertices follow its nodes
            # only, so each row carries in exactly the water its piston swept
            owner_of = np.repeat(mass.poly_owner, np.diff(mass.poly_vert))
            rigid = np.zeros(len(mass.vertices), dtype=bool)
            rigid[mass.vert_index[inflow[owner_of]]] = True
            parts = [mass.owner_mean(rigid, inflow), mass.owner_mean(mass.free & ~rigid)]
            by_owners = mass.free | rigid
        inner = np.nonzero(~by_owners)[0]
        inner_weights = weights(self.tri, mass.vertices[inner], self._start_triangles(mass.hint_node[inner]),
                                self.mode)
        self.vertex_weights = merge_weights(len(mass.vertices),
                                            (inner, inner_weights.offsets, inner_weights.index, inner_weights.weight),
                                            *parts, n_nodes=state.n)

    def _inflow_buffer_nodes(self) -> np.ndarray:
        inflow = np.zeros(len(self.frame_of), dtype=bool)
        if self.buffers is not None:
            for k, frame in enumerate(self.buffers.frames):
                if frame.spec.kind == "inflow":
                    inflow |= self.frame_of == k
        return inflow

    def _remap(self, state) -> None:
        """Volumes onto the current Voronoi cells, conservatively; they become the new mass cells."""
        state.volume[:] = remap_volumes(self.mass, state.volume, self.cells)
        self.mass = MassCells.from_voronoi(self.cells, self.domain.vertices, self.spacing)
        self.counts["remaps"] += 1

    def _remap_wet_edge(self, state, untangled: np.ndarray) -> None:
        """With dry land: new mass cells built as at t = 0 and the volumes overlaid onto them.

        The cells go back to `untangled`, the vertices before this move: their union is the wet area.
        Dry nodes are put back beyond it: each wet-edge cell's node mirrored across the line of its wet
        edge (so the new edge runs along the old one) and, for a node that has run out of its cell (at a
        ragged front), nodes a spacing (or its nearest neighbour's distance) away ahead of and beside
        it, its old cell grown to the convex hull of the cell and the node. Dry nodes in the water or
        outside the domain are left out, and those closer together than a fifth of the spacing count
        once. The Voronoi cells of wet and dry nodes together, dry ones dropped, are the new mass cells,
        and each old (or grown) cell hands its volume to the new cells it overlaps.
        """
        old = self.mass
        old.vertices[:] = untangled
        ran_out = np.nonzero(old.owner_at(state.position) < 0)[0]
        source = old.reaching(state.position, ran_out) if len(ran_out) else old
        dry = old.wet_edge_mirrors(state.position, self.domain.vertices)
        if len(ran_out):
            node = state.position[ran_out]
            gap = np.maximum(cKDTree(state.position).query(node, 2)[0][:, 1], self.spacing)
            turn = np.exp(0.25j * np.pi * np.arange(8))
            step = gap[:, None, None] * np.stack([turn.real, turn.imag], -1)
            away = node - old.centroids(state.n)[ran_out]
            along = np.einsum("kjd,kd->kj", step, away) / (gap * np.linalg.norm(away, axis=1))[:, None]
            ahead = along >= -1e-9          # ahead and beside (the perpendicular pair), not behind
            dry = np.concatenate([dry, (node[:, None] + step)[ahead]])
        dry = dry[self.domain.contains(dry) & (self.domain.edge_distance(dry) > 0.01 * self.spacing)
                  & (source.owner_at(dry) < 0)]
        drop = np.zeros(len(dry), dtype=bool)
        for i, j in cKDTree(dry).query_pairs(0.2 * self.spacing, output_type="ndarray"):
            if not drop[i]:       # greedy: the first of a close pair stays
                drop[j] = True
        points = np.ascontiguousarray(np.concatenate([state.position, dry[~drop]]))
        cells = geo.voronoi_cells(geo.triangulate(points, self.domain, self.convex), self.packed, self.spacing)
        wet = np.arange(len(points)) < state.n
        self.mass = MassCells.from_voronoi(cells, self.domain.vertices, self.spacing).restrict(wet,
                                                                                              self.domain.vertices)
        depth = np.ascontiguousarray((state.volume / source.node_areas(state.n))[:, None])
        gradient = _limited_gradients(self.cells.poly_start, self.cells.poly_vert, self.cells.label, state.position,
                                      depth)[:, 0]
        state.volume[:] = remap_volumes(source, state.volume, self.mass.as_cells(state.n), gradient)
        self.counts["remaps"] += 1

    # ------------------------------------------------------------------ the method
    def accelerations(self, state, velocity=None) -> np.ndarray:
        velocity = np.ascontiguousarray(state.velocity if velocity is None else velocity)
        displacement = state.position - self._prev_position
        remap = self.params.remap and self.buffers is None
        untangled = self.mass.vertices.copy() if remap and self.wet_edge else None
        if np.any(displacement):   # with the weights of the configuration the nodes moved from
            self.mass.move(self.vertex_weights.apply(displacement), self.domain.vertices)
        self._geometry(state)
        if remap and self.mass.distorted():
            if self.wet_edge:
                self._remap_wet_edge(state, untangled)
            else:
                self._remap(state)
        self._update_depth(state)
        eta = state.depth + state.bed
        cells = self.cells
        eps = self.params.eps * self.spacing
        limited = self.params.viscosity == "muscl"
        grad = _limited_gradients(cells.poly_start, cells.poly_vert, cells.label, state.position, velocity) \
            if limited else self._no_gradient
        force = _viscous_forces(cells.poly_start, cells.poly_vert, cells.x, cells.y, cells.label, state.position,
                                velocity, state.depth, self.g, self.params.alpha, self.params.alpha_expansion, eps,
                                grad, limited, 2.0 if self.fixed_cells else np.inf)
        if self.params.momentum == "compatible":
            mass = self.mass
            vertex_force = _vertex_forces(mass.poly_owner, mass.poly_vert, mass.vert_index, mass.vertices, eta,
                                          self.bed_field(mass.vertices), self.g)
            acc = (self.vertex_weights.scatter(vertex_force) + force) / state.volume[:, None]
        else:
            # (7.9): viscous flux Pi/2 per unit depth on the Voronoi cell, pressure g eta~
            acc = -self.g * self.gradient(eta) + force / (state.depth * cells.area)[:, None]
        if self.column_of is not None:   # 1D: each cross-section moves as one, with its total force
            force_x = np.bincount(self.column_of, acc[:, 0] * state.volume)
            volume = np.bincount(self.column_of, state.volume)   # 0 for the dropped sections
            acc[:, 0] = (force_x / np.where(volume > 0, volume, 1.0))[self.column_of]
        self._constrain_vectors(acc)
        acc[self.frame_of >= 0] = 0.0     # buffer nodes move with their edge's state
        self._prev_position = state.position.copy()
        return acc

    _no_gradient = np.zeros((1, 2, 2))

    def gradient(self, values: np.ndarray) -> np.ndarray:
        """Green-theorem gradient on the Voronoi cells, (1/A_I) sum_e f~_e n_e s_e (SPEC §3).

        f~ at every edge midpoint (walls included) by natural-neighbour interpolation,
        or the mean of the two nodes with `flux: mean`; exact for linear fields on any layout.
        """
        cells = self.cells
        mids, owners = _edge_midpoints(cells.poly_start, cells.poly_vert, cells.x, cells.y)
        edge = interpolate_fields(self.tri, mids, self._start_triangles(owners), values, self.mode)
        if self.params.flux == "mean":
            neighbour = cells.label >= 0
            edge[neighbour] = 0.5 * (values[owners[neighbour]] + values[cells.label[neighbour]])
        return _green(cells.poly_start, cells.poly_vert, cells.x, cells.y, cells.label, cells.area, edge)

    def _constrain_vectors(self, vec: np.ndarray) -> None:
        """Slip walls: wall nodes keep the tangential part only; corner nodes keep nothing; in a channel
        standing for a 1D case, every node keeps the x part only."""
        if self.physical.along_x_only:
            vec[:, 1] = 0.0
        on_wall = self.node_kind >= 0
        if np.any(on_wall):
            edges = self.node_kind[on_wall]
            v = self.domain.vertices
            t = v[(edges + 1) % len(v)] - v[edges]
            t /= np.linalg.norm(t, axis=1)[:, None]
            vec[on_wall] = np.sum(vec[on_wall] * t, axis=1)[:, None] * t
        vec[self.node_kind == CORNER_NODE] = 0.0

    def constrain(self, state, velocity) -> int:
        """Keep wall nodes on their wall segment, corners in place, interior nodes inside the domain;
        buffer nodes take their edge's velocity."""
        if self.buffers is not None:
            buffered = self.frame_of >= 0
            velocity[buffered] = self.buffers.velocity_of(self.frame_of)[buffered]
        self._constrain_vectors(velocity)
        kind = self.node_kind
        v = self.domain.vertices
        on_wall = np.nonzero(kind >= 0)[0]
        if len(on_wall):
            a = v[kind[on_wall]]
            e = v[(kind[on_wall] + 1) % len(v)] - a
            t = np.sum((state.position[on_wall] - a) * e, axis=1) / np.sum(e * e, axis=1)
            state.position[on_wall] = a + np.clip(t, 1e-6, 1 - 1e-6)[:, None] * e
        corners = kind == CORNER_NODE
        state.position[corners] = self.corner_position[corners]
        inner = np.nonzero(kind == INTERIOR_NODE)[0]
        pos, vel = state.position[inner], velocity[inner]
        moved = self.domain.reflect_inside(pos, vel)
        if moved:
            state.position[inner], velocity[inner] = pos, vel
        return moved

    def stable_dt(self, state, cfl: float) -> float:
        """dt = CFL min_I sqrt(A_I) / max_I (c_I + |u_I|), on the Voronoi cell sizes (SPEC §3)."""
        signal = np.sqrt(self.g * state.depth) + np.linalg.norm(state.velocity, axis=1)
        return cfl * float(np.sqrt(np.min(self.cells.area))) / float(np.max(signal))

    def check(self, state) -> str | None:
        if not self.params.remap or self.buffers is not None:
            bad = self.mass.distorted()
            if bad:
                why = "open edges: the cells are not remapped" if self.buffers is not None else "nvm.remap is off"
                return f"{bad} mass cell(s) inverted or tangled ({why})"
        return None

    # ------------------------------------------------------------------ open edges
    def _exchange(self, state) -> bool:
        """Buffer nodes join the flow and flow nodes join an outflow buffer (their water counted in and
        out), outflow buffer nodes far enough out are dropped with their cells, new inflow rows are
        made. Returns True when the nodes changed."""
        change = self.buffers.exchange(state.position, state.volume, self.frame_of)
        if change is None:
            return False
        self.frame_of = change.frame_of
        state.boundary = self._boundary_codes()
        if np.all(change.keep) and not change.new_rows:   # nodes only changed sides: same cells
            self._update_depth(state)
            return True
        if not np.all(change.keep):
            keep = change.keep
            self.mass = self.mass.restrict(keep, self.domain.vertices)
            state.take(keep)
            self.node_kind, self.frame_of = self.node_kind[keep], self.frame_of[keep]
            if self.column_of is not None:
                self.column_of = self.column_of[keep]
            self.corner_position = self.corner_position[keep]
            self.reference_spacing = self.reference_spacing[keep]
        for k, piston in change.new_rows:
            frame = self.buffers.frames[k]
            pos, vertices, vertex_kind, polygons, owners = self.buffers.inflow_row(k, piston, self.mass)
            self.mass = self.mass.extended(vertices, vertex_kind, polygons, state.n + owners, self.domain.vertices)
            n_new = len(pos)
            ids = self.buffers.next_id + np.arange(n_new)
            self.buffers.next_id += n_new
            state.append(pos, np.tile(frame.normal_velocity * frame.normal, (n_new, 1)), np.zeros(n_new),
                         np.full(n_new, frame.depth), self.bed_field(pos), ids, np.full(n_new, BUFFER_IN))
            self.node_kind = np.concatenate([self.node_kind, node_kinds(pos, self.domain, self.spacing)])
            self.frame_of = np.concatenate([self.frame_of, np.full(n_new, k)])
            if self.column_of is not None:
                self.column_of = np.concatenate([self.column_of, np.full(n_new, self.column_of.max() + 1)])
            self.corner_position = np.concatenate([self.corner_position, pos])
            self.reference_spacing = np.concatenate([self.reference_spacing, np.full(n_new, self.spacing)])
        state.boundary = self._boundary_codes()
        self.tri = None
        self._geometry(state)
        self._update_depth(state)
        self._prev_position = state.position.copy()
        return True

    def open_flow(self) -> dict | None:
        """Water through the open edges (summary.json), None without them."""
        return self.buffers.report() if self.buffers is not None else None

    # ------------------------------------------------------------------ adaptivity (SPEC §3, 6.5)
    def adapt(self, state):
        """Merge nodes that came too close, split where they spread (distance ratio R, (6.19)).

        R_I = min_J d_IJ / min_J d0_IJ over natural neighbours J; R < merge_ratio (0.1) merges I with
        its nearest neighbour (at the midpoint, momentum kept), R > split_ratio (1.9) inserts a node halfway to
        the farthest neighbour. Only interior nodes adapt. The volumes are then remapped onto
        the new Voronoi cells, which conserves the total exactly. Returns True when nodes changed.
        """
        if self.buffers is not None:
            return self._exchange(state)
        if not self.params.adapt or self.wet_edge:
            return False
        ratio, nearest, farthest = _distance_ratio(state.position, self.tri.nbr_offsets, self.tri.nbrs,
                                                   self.reference_spacing)
        interior = self.node_kind == INTERIOR_NODE
        merge = np.nonzero(interior & (ratio < self.params.merge_ratio) & interior[nearest])[0]
        split = np.nonzero(interior & (ratio > self.params.split_ratio))[0]
        if len(merge) == 0 and len(split) == 0:
            return False
        keep = np.ones(state.n, dtype=bool)
        target = np.arange(state.n)           # where each old node's water goes before the remap
        moved_pos = state.position.copy()
        moved_vel = state.velocity.copy()
        for i in merge:   # pairs, each node at most once
            j = nearest[i]
            if not (keep[i] and keep[j]) or target[i] != i or i == j:
                continue
            vi, vj = state.volume[i], state.volume[j]
            moved_pos[i] = 0.5 * (state.position[i] + state.position[j])
            moved_vel[i] = (vi * state.velocity[i] + vj * state.velocity[j]) / (vi + vj)
            keep[j] = False
            target[j] = i
        split = split[keep[split] & (target[split] == split)]
        split = split[~(np.isin(farthest[split], split) & (farthest[farthest[split]] == split) & (split > farthest[split]))]   # a mutual pair splits once: one node at their midpoint
        new_pos = 0.5 * (state.position[split] + state.position[farthest[split]])
        new_vel = interpolate_fields(self.tri, new_pos, self._start_triangles(split), state.velocity, self.mode) \
            if len(split) else np.empty((0, 2))
        new_index = (np.cumsum(keep) - 1)[target]
        n_kept = int(keep.sum())
        n_new = n_kept + len(split)
        volume = np.zeros(n_new)
        volume[:n_kept] = np.bincount(new_index, weights=state.volume, minlength=n_kept)
        old_mass = self.mass
        old_mass.poly_owner = new_index[old_mass.poly_owner]
        self.counts["merges"] += state.n - n_kept
        self.counts["splits"] += len(split)
        state.position = np.ascontiguousarray(np.concatenate([moved_pos[keep], new_pos]))
        state.velocity = np.ascontiguousarray(np.concatenate([moved_vel[keep], new_vel]))
        next_id = int(state.particle_id.max()) + 1
        state.particle_id = np.concatenate([state.particle_id[keep], next_id + np.arange(len(split))])
        self.node_kind = np.concatenate([self.node_kind[keep], np.full(len(split), INTERIOR_NODE)])
        self.frame_of = np.full(len(self.node_kind), -1, dtype=np.int64)   # no open edges with adapt
        self.corner_position = np.concatenate([self.corner_position[keep], new_pos])
        self.reference_spacing = np.concatenate([self.reference_spacing[keep], self.reference_spacing[split]])
        state.boundary = (self.node_kind != INTERIOR_NODE).astype(np.int8)
        self.tri = None
        self._geometry(state)
        # the old mass cells, now owned by the surviving nodes, hand their water to the new cells
        state.volume = remap_volumes(old_mass, volume, self.cells)
        self.mass = MassCells.from_voronoi(self.cells, self.domain.vertices, self.spacing)
        self._update_depth(state)
        self._prev_position = state.position.copy()
        return True

    # ------------------------------------------------------------------ sampling and output
    def sample_depth(self, state, points: np.ndarray) -> np.ndarray:
        """Depth at arbitrary points by natural-neighbour interpolation of the nodal depths (0 outside
        the domain, and on dry land: outside every mass cell)."""
        points = np.ascontiguousarray(points, dtype=float)
        _, nearest = cKDTree(state.position).query(points)
        inside = self.physical.contains(points)
        out = np.zeros(len(points))
        if self.wet_edge:
            owner = self.mass.owner_at(points)
            inside &= owner >= 0
        if not np.any(inside):
            return out
        if not self.fixed_cells:
            out[inside] = interpolate_fields(self.tri, points[inside], self._start_triangles(nearest[inside]),
                                             state.depth, self.mode)
            return out
        values = interpolate_fields(self.tri, points[inside], self._start_triangles(nearest[inside]),
                                    state.depth, self.mode, outside_ok=True)
        # beyond the nodes' triangulation (at the wet edge, or between an inflow edge and its buffer
        # row) the depth of the point's own cell, or of the nearest node
        beyond = ~np.isfinite(values)
        fallback = (owner if self.wet_edge else nearest)[inside]
        if self.wet_edge:
            # near the nodes' hull (the front) the coordinates degenerate (the sample's Voronoi cell is
            # unbounded); a convex combination stays within the range of the owner and its neighbours
            offsets, nbrs = self.tri.nbr_offsets, self.tri.nbrs
            has = np.diff(offsets) > 0
            low, high = state.depth.copy(), state.depth.copy()
            starts = offsets[:-1][has]
            low[has] = np.minimum(low[has], np.minimum.reduceat(state.depth[nbrs], starts))
            high[has] = np.maximum(high[has], np.maximum.reduceat(state.depth[nbrs], starts))
            with np.errstate(invalid="ignore"):
                beyond |= (values < low[fallback]) | (values > high[fallback])
        values[beyond] = state.depth[fallback[beyond]]
        out[inside] = values
        return out

    def cell_output(self, state):
        """The Voronoi cells (with dry land: the mass cells, which end at the wet edge) as polygons with
        their node's values, for the `<name>_cells` series."""
        c = self.cells
        if self.fixed_cells:
            m = self.mass
            points, owner, sizes = m.vertices[m.vert_index], m.poly_owner, np.diff(m.poly_vert)
        else:
            points, owner, sizes = np.column_stack([c.x, c.y]), c.poly_owner, np.diff(c.poly_vert)
        velocity3 = np.zeros((len(owner), 3))
        velocity3[:, :2] = state.velocity[owner]
        data = {"depth": state.depth[owner], "free_surface": (state.depth + state.bed)[owner],
                "bed": state.bed[owner], "velocity": velocity3, "particle_id": state.particle_id[owner]}
        return points, sizes, data

    def momentum_cell_volume(self, state) -> float:
        """The depth integrated over the Voronoi (momentum) cells: sum_I h_I A_I (with dry land, the
        cells at the wet edge reach over it and this is not a volume)."""
        return float(np.sum(state.depth * self.cells.area))

    def diagnostics(self) -> dict:
        out = {"momentum_form": self.momentum, "interpolation": self.params.interpolation, **self.counts}
        if self.wet_edge:
            out["wet_edge"] = True
        return out


# --------------------------------------------------------------------------- compiled kernels
@njit(cache=True)
def _vertex_forces(poly_owner, poly_vert, vert_index, vertices, eta, bed_at_vertex, g):
    """f_v = sum over the cells J around vertex v of (g/2)(eta_J - z(v))^2 dA_J/dv.

    Minus the derivative of the potential energy sum_J int_J g (eta_J^2 - z^2)/2 of cells
    with a flat free surface: zero for a lake at rest whatever the bed and the cell shapes,
    since the areas of the cells around a vertex sum to a constant.
    """
    out = np.zeros((vertices.shape[0], 2))
    for p in range(poly_owner.shape[0]):
        s, e = poly_vert[p], poly_vert[p + 1]
        eta_j = eta[poly_owner[p]]
        for k in range(s, e):
            kp = k - 1 if k > s else e - 1
            kn = k + 1 if k + 1 < e else s
            v, vp, vn = vert_index[k], vert_index[kp], vert_index[kn]
            h = max(eta_j - bed_at_vertex[v], 0.0)   # no pressure above the free surface
            p_v = 0.5 * g * h * h
            # dA/dv_k of a counter-clockwise polygon: half the perpendicular of v_next - v_prev
            out[v, 0] += p_v * 0.5 * (vertices[vn, 1] - vertices[vp, 1])
            out[v, 1] += p_v * 0.5 * (vertices[vp, 0] - vertices[vn, 0])
    return out


@njit(cache=True, parallel=True)
def _viscous_forces(poly_start, poly_vert, x, y, label, pos, vel, depth, g, alpha, alpha_expansion, eps,
                    grad, limited, edge_cap):
    """Rusanov viscosity as an antisymmetric flux h_IJ Pi_IJ / 2 through each Voronoi edge (a force).

    With `limited`, where the nodes recede the jump (u_I - u_J).r (r = x_I - x_J) loses the part a
    linear field explains, minmod(r^T G_I r, r^T G_J r, jump) with G the limited velocity
    gradients: zero inside a rarefaction fan, the full jump at its kinks, never of the opposite
    sign (MUSCL-type). Where they approach (shocks) the full jump stays: limiting there too
    raised the overshoot behind the shock (README). The jump is symmetric in I and J, so the
    force stays antisymmetric.
    """
    n = poly_start.shape[0] - 1
    out = np.zeros((n, 2))
    eps2 = eps * eps
    for i in prange(n):
        ci = np.sqrt(g * depth[i])
        for p in range(poly_start[i], poly_start[i + 1]):
            s, e = poly_vert[p], poly_vert[p + 1]
            for k in range(s, e):
                j = label[k]
                if j < 0:
                    continue
                k1 = k + 1 if k + 1 < e else s
                rx = pos[i, 0] - pos[j, 0]
                ry = pos[i, 1] - pos[j, 1]
                vr = (vel[i, 0] - vel[j, 0]) * rx + (vel[i, 1] - vel[j, 1]) * ry
                lam = 0.5 * (ci + np.sqrt(g * depth[j]))
                a = alpha if vr < 0.0 else alpha_expansion
                jump = vr
                if limited and vr > 0.0:   # receding nodes: r^T G r at both ends
                    gi = (rx * (grad[i, 0, 0] * rx + grad[i, 0, 1] * ry)
                          + ry * (grad[i, 1, 0] * rx + grad[i, 1, 1] * ry))
                    gj = (rx * (grad[j, 0, 0] * rx + grad[j, 0, 1] * ry)
                          + ry * (grad[j, 1, 0] * rx + grad[j, 1, 1] * ry))
                    # minmod of the two ends and the jump itself: a flat side (a shock) keeps it all
                    if gi * gj > 0.0 and gi * vr > 0.0:
                        jump = vr - np.sign(vr) * min(abs(gi), abs(gj), abs(vr))
                pi_ij = -a * lam * jump / np.sqrt(rx * rx + ry * ry + eps2)
                f = 0.25 * (depth[i] + depth[j]) * pi_ij
                # an edge reaching over dry land couples no more than edge_cap |r| of it
                edge = np.sqrt((x[k1] - x[k]) ** 2 + (y[k1] - y[k]) ** 2)
                r = np.sqrt(rx * rx + ry * ry)
                if edge > edge_cap * r:
                    f *= edge_cap * r / edge
                # outward normal times length of the counter-clockwise edge: (dy, -dx)
                out[i, 0] -= f * (y[k1] - y[k])
                out[i, 1] -= f * (x[k] - x[k1])
    return out


@njit(cache=True, parallel=True)
def _limited_gradients(poly_start, poly_vert, label, pos, values):
    """Least-squares gradients over the Voronoi neighbours (weights 1/r^2, exact for linear fields on
    any layout, walls included), each component scaled down (Barth-Jespersen) so that the
    reconstruction at the middle of every edge IJ stays within the range of I and its neighbours:
    no new extrema, hence no new oscillations."""
    n = poly_start.shape[0] - 1
    n_comp = values.shape[1]
    out = np.zeros((n, n_comp, 2))
    for i in prange(n):
        m00 = m01 = m11 = 0.0
        b = np.zeros((n_comp, 2))
        top = values[i].copy()
        bottom = values[i].copy()
        for p in range(poly_start[i], poly_start[i + 1]):
            for k in range(poly_vert[p], poly_vert[p + 1]):
                j = label[k]
                if j < 0:
                    continue
                dx, dy = pos[j, 0] - pos[i, 0], pos[j, 1] - pos[i, 1]
                w = 1.0 / (dx * dx + dy * dy)
                m00 += w * dx * dx
                m01 += w * dx * dy
                m11 += w * dy * dy
                for c in range(n_comp):
                    df = values[j, c] - values[i, c]
                    b[c, 0] += w * dx * df
                    b[c, 1] += w * dy * df
                    top[c] = max(top[c], values[j, c])
                    bottom[c] = min(bottom[c], values[j, c])
        det = m00 * m11 - m01 * m01
        if det <= 1e-12 * (m00 + m11) ** 2:   # neighbours in a line: no gradient
            continue
        for c in range(n_comp):
            gx = (m11 * b[c, 0] - m01 * b[c, 1]) / det
            gy = (m00 * b[c, 1] - m01 * b[c, 0]) / det
            phi = 1.0
            for p in range(poly_start[i], poly_start[i + 1]):
                for k in range(poly_vert[p], poly_vert[p + 1]):
                    j = label[k]
                    if j < 0:
                        continue
                    change = 0.5 * (gx * (pos[j, 0] - pos[i, 0]) + gy * (pos[j, 1] - pos[i, 1]))
                    if change > 0.0:
                        phi = min(phi, (top[c] - values[i, c]) / change)
                    elif change < 0.0:
                        phi = min(phi, (bottom[c] - values[i, c]) / change)
            out[i, c, 0] = phi * gx
            out[i, c, 1] = phi * gy
    return out


@njit(cache=True, parallel=True)
def _green(poly_start, poly_vert, x, y, label, area, edge_value):
    n = poly_start.shape[0] - 1
    out = np.zeros((n, 2))
    for i in prange(n):
        for p in range(poly_start[i], poly_start[i + 1]):
            s, e = poly_vert[p], poly_vert[p + 1]
            for k in range(s, e):
                if label[k] == INTERNAL:
                    continue
                k1 = k + 1 if k + 1 < e else s
                out[i, 0] += edge_value[k] * (y[k1] - y[k])
                out[i, 1] += edge_value[k] * (x[k] - x[k1])
        out[i, 0] /= area[i]
        out[i, 1] /= area[i]
    return out


@njit(cache=True)
def _edge_midpoints(poly_start, poly_vert, x, y):
    """Midpoint of the edge leaving every cell vertex, and the node owning it."""
    n_vert = x.shape[0]
    mids = np.empty((n_vert, 2))
    owner = np.empty(n_vert, dtype=np.int64)
    for i in range(poly_start.shape[0] - 1):
        for p in range(poly_start[i], poly_start[i + 1]):
            s, e = poly_vert[p], poly_vert[p + 1]
            for k in range(s, e):
                k1 = k + 1 if k + 1 < e else s
                mids[k, 0] = 0.5 * (x[k] + x[k1])
                mids[k, 1] = 0.5 * (y[k] + y[k1])
                owner[k] = i
    return mids, owner


@njit(cache=True)
def _distance_ratio(pos, offsets, nbrs, reference):
    """R_I = min_J d_IJ / reference_I, with the nearest and the farthest natural neighbour."""
    n = pos.shape[0]
    ratio = np.empty(n)
    nearest = np.empty(n, dtype=np.int64)
    farthest = np.empty(n, dtype=np.int64)
    for i in range(n):
        dmin, dmax = np.inf, -1.0
        nearest[i] = i
        farthest[i] = i
        for q in range(offsets[i], offsets[i + 1]):
            j = nbrs[q]
            d = np.sqrt((pos[i, 0] - pos[j, 0]) ** 2 + (pos[i, 1] - pos[j, 1]) ** 2)
            if d < dmin:
                dmin, nearest[i] = d, j
            if d > dmax:
                dmax, farthest[i] = d, j
        ratio[i] = dmin / reference[i]
    return ratio, nearest, farthest
