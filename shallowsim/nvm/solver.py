"""The Natural Volume Method for the shallow-water equations (SPEC §3, source chapters 6 and 7).

Each evaluation:
1. the mass cells' vertices move by the natural-neighbour interpolation of the
   nodes' displacement since the last evaluation (walls slide, corners stay);
   depth h_I = V_I / (area of I's mass cells);
2. the Delaunay triangulation of the current nodes is repaired from the last one
   (geometry.update: the nodes' motion followed event by event, then edge flips;
   Qhull only when that fails), and their Voronoi cells clipped to the domain are built;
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

   The compatible force is a two-cell-wide central difference: an odd-even depth pattern (row to
   row, ring to ring) gives the nodes no force and would stay. With `relax` (an option, 1) the mass
   cells' vertices also drift, between evaluations, with the pressure of the cells' limited linear
   reconstructions at them (forces.vertex_relaxation): zero where the surface is linear or flat (a
   lake at rest), a limited mass diffusion where neighbouring cells disagree.

Walls: nodes are seeded on every wall; wall nodes slide along it (the normal
velocity and acceleration are removed) and corner nodes stay. The nodes then
cover the domain, interpolation is exact for linear fields up to the walls, and
wall edges close the Green-theorem contour exactly.

Dry land (issue 4, wetedge.py): dry land has neither nodes nor mass cells; the mass cells end
at a wet edge that travels with the water, and the front cells thin as they stretch; depths
stay V/A > 0. The water's pressure on a vertex above its free surface is zero ((eta - z)^2 is
taken for eta > z only). The Voronoi cells of nodes at the edge reach over dry land: they carry
no water, and the viscous coupling through their edges is limited to 2 |x_I - x_J| of edge
length. Adaptivity is off with a wet edge.

Open edges (issue 4, buffers.py): rows of buffer nodes carry the boundary state in and out;
their cells end at free vertices as at a wet edge, and remaps and adaptivity are off.

The solver keeps its per-node arrays in the particle state (`node_kind`, `frame_of`,
`corner_position`, `reference_spacing`, and `column_of` for a 1D case's channel), so that
nodes added and removed anywhere keep them in step.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from ..geometry import Domain
from ..method import Method, describe_particle
from ..state import ParticleState
from . import geometry as geo
from . import remap, walls
from .adapt import distance_ratio, merge_and_split
from .buffers import NodeBuffers
from .forces import edge_midpoints, green_gradient, limited_gradients, vertex_forces, vertex_relaxation, viscous_forces
from .interpolation import (LAPLACE, SIBSON, interpolate_fields, merge_weights, refresh_rows, stale_rows,
                            weights)
from .masscells import MassCells
from .parameters import NVMParameters
from .seeding import seed_nodes
from .wetedge import first_mass_cells, remap_wet_edge

# a vertex's natural-neighbour weights are computed again once one of its nodes has moved this many
# spacings since (they were a third of a 10k channel run's time; every step -> about every 4th: E1
# 0.0410 -> 0.0406); only the rows near moved nodes are, so every row's nodes stay within this distance
WEIGHTS_REFRESH = 0.25


class NVMSolver(Method):
    name = "nvm"
    writes_cells = True

    def __init__(self, params: NVMParameters, domain: Domain, bed, g: float, spacing: float):
        self.physical = domain
        self.buffers = NodeBuffers(domain, spacing, g) if domain.open_edges else None
        if self.buffers is not None:
            domain = self.buffers.extended   # the nodes' domain: strips beyond the open edges
        self.params = params
        self.domain = domain
        self.bed_field = bed
        self.g = float(g)
        self.spacing = float(spacing)
        self.mode = SIBSON if params.interpolation == "sibson" else LAPLACE
        self._vertex_tree = cKDTree(domain.vertices)   # corner nodes -> their domain vertex (walls, time step)
        self._corner_shares = walls.corner_shares(domain)
        self.pieces = geo.convex_pieces(domain)
        self.packed = geo.pieces_arrays(self.pieces)
        self.convex = len(self.pieces) == 1
        self.momentum = params.momentum
        self.tri: geo.Triangulation | None = None
        self.cells: geo.VoronoiCells | None = None
        self.mass: MassCells | None = None
        self.vertex_weights = None
        # (mass cells, node mask, weights, node positions) of the kept interpolation weights (_kept_weights)
        self._weights_basis = None
        self._free_split = None     # (mass cells, inflow nodes, interpolated vertices, owner-mean parts)
        self.wet_edge = False       # dry land in the domain: the mass cells end at a wet edge
        self.counts = {"remaps": 0, "triangulations": 0, "qhull_rebuilds": 0, "merges": 0, "splits": 0,
                       "vertex_weights": 0, "vertex_weight_rows": 0}
        self._prev_position = None
        self._relaxation = None     # (mass cells, time, vertex velocity) of the last evaluation (nvm.relax)

    # ------------------------------------------------------------------ seeding
    def seed(self, case) -> ParticleState:
        """Nodes on every wall (corners included) and an interior lattice; depth from the initial state.

        With dry land or open edges, the mass cells are built here from all the seeded nodes and the
        dry nodes dropped (wetedge.py)."""
        nodes = seed_nodes(case, self.physical, self.domain, self.buffers, self.spacing, self.params.jitter,
                           self.params.columns)
        keep = np.ones(len(nodes.position), dtype=bool)
        self.wet_edge = not np.all(nodes.wet)
        if self.wet_edge or self.buffers is not None:
            water = self.buffers.mass_domain if self.buffers is not None else self.domain
            self.mass = first_mass_cells(nodes.position, nodes.wet, water, self.domain, self.spacing)
            keep = nodes.wet
        pos = np.ascontiguousarray(nodes.position[keep])
        n = len(pos)
        velocity = np.tile(case.initial.velocity, (n, 1))
        node_kind = nodes.node_kind[keep]
        walls.slide(velocity, node_kind, self.domain, self.params.columns)
        state = ParticleState(2, pos, velocity, np.zeros(n), nodes.depth[keep], case.bed(pos), np.arange(n),
                              g=case.g)
        self._declare(state, node_kind, nodes.frame_of[keep])
        if self.params.columns:   # a 1D case's channel: the cross-section of each node (they move as one)
            state.declare("column_of", np.unique(np.round(pos[:, 0] / (1e-6 * self.spacing)),
                                                 return_inverse=True)[1].ravel())
        if self.buffers is not None:
            self.buffers.next_id = n
        return state

    def _declare(self, state, node_kind, frame_of) -> None:
        state.declare("node_kind", node_kind, fill=walls.INTERIOR_NODE)
        state.declare("frame_of", frame_of, fill=-1)           # open-edge buffer of each node, -1 in the flow
        state.declare("corner_position", state.position.copy())   # where corner nodes stay
        state.declare("reference_spacing", np.full(state.n, self.spacing), fill=self.spacing)
        state.boundary[:] = self._boundary_codes(state)

    def _boundary_codes(self, state) -> np.ndarray:
        kinds = [frame.spec.kind for frame in self.buffers.frames] if self.buffers is not None else []
        return walls.boundary_codes(state.arrays["node_kind"], state.arrays["frame_of"], kinds)

    def initialise(self, state) -> None:
        """Voronoi cells of the seeded nodes become the mass cells: V_I = h_I A_I."""
        if "node_kind" not in state.arrays:   # a state not made by seed(): every node interior
            if self.buffers is not None:
                raise ValueError("NVM open edges need the nodes NVMSolver.seed makes")
            self.mass, self.wet_edge = None, False
            self._declare(state, np.full(state.n, walls.INTERIOR_NODE, dtype=np.int64),
                          np.full(state.n, -1, dtype=np.int64))
        state.boundary[:] = self._boundary_codes(state)
        self._geometry(state)
        if not self.fixed_cells:
            self.mass = MassCells.from_voronoi(self.cells, self.domain.vertices, self.spacing)
        state.volume[:] = state.depth * self.mass.node_areas(state.n)
        self._update_depth(state)
        self._prev_position = state.position.copy()
        state.arrays["reference_spacing"][:] = distance_ratio(state.position, self.tri.nbr_offsets, self.tri.nbrs,
                                                              np.ones(state.n))[0]

    @property
    def fixed_cells(self) -> bool:
        """The mass cells end at free vertices (a wet edge or open edges): no remap onto Voronoi cells."""
        return self.wet_edge or self.buffers is not None

    # ------------------------------------------------------------------ geometry
    def _geometry(self, state) -> None:
        """Delaunay (repaired from the last one by the nodes' kinetic motion and flips, rebuilt by Qhull when
        that fails) and the Voronoi cells."""
        self.counts["triangulations"] += 1
        if self.tri is None or self.tri.n != state.n:
            self.tri = geo.triangulate(state.position, self.domain, self.convex)
            self.counts["qhull_rebuilds"] += 1
        else:
            self.tri, rebuilt = geo.update(self.tri, state.position, self.domain, self.convex)
            self.counts["qhull_rebuilds"] += int(rebuilt)
        self.cells = geo.voronoi_cells(self.tri, self.packed, self.spacing)

    def _kept_weights(self, state, key, points: np.ndarray, hint_nodes: np.ndarray):
        """(weights of `points`, changed): the natural-neighbour weights kept from the last call with the
        same `key` (the mass cells and the node mask the caller's split depends on), computed again where
        they have gone stale: all of them for a new key, else the rows of the points near a node that has
        moved more than half of WEIGHTS_REFRESH spacings since its rows were computed (a node's old
        positions are at most that far behind, so no row is older than WEIGHTS_REFRESH spacings). Near:
        the row holds the node or a node within two Delaunay edges of it (one edge, where the node can
        have become a natural neighbour, left rows stale enough to ring behind the 10 m / 1 m bore).
        Between refreshes the cells follow the nodes by the same partition of unity, and the vertex
        forces go back to the nodes by the weights that moved the vertices (the compatible form's
        balance of work)."""
        kept = self._weights_basis
        if (kept is None or kept[0] is not key[0] or kept[3].shape != state.position.shape
                or not np.array_equal(kept[1], key[1])):
            fresh = weights(self.tri, points, self._start_triangles(hint_nodes), self.mode, fixed_width=True)
            self._weights_basis = (key[0], key[1], fresh, state.position.copy())
            self.counts["vertex_weights"] += 1
            return fresh, True
        kept_weights, basis = kept[2], kept[3]
        moved, rows = stale_rows(kept_weights, state.position, basis, 0.5 * WEIGHTS_REFRESH * self.spacing,
                                 self.tri.simplices)
        if len(rows) == 0:
            return kept_weights, False
        start = self._start_triangles(hint_nodes)   # only on the steps that refresh rows
        refreshed = None
        if len(rows) <= len(points) // 2:   # else one pass over all is as cheap
            refreshed = refresh_rows(kept_weights, rows, self.tri, points[rows], start[rows], self.mode)
        if refreshed is None:
            refreshed = weights(self.tri, points, start, self.mode, fixed_width=True)
        self._weights_basis = (key[0], key[1], refreshed, basis)
        basis[moved] = state.position[moved]
        self.counts["vertex_weights"] += 1
        self.counts["vertex_weight_rows"] += len(rows)
        return refreshed, True

    def _forget_weights(self) -> None:
        self._weights_basis = self._free_split = None

    def _start_triangles(self, nodes: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray(np.maximum(self.tri.node_tri[nodes], 0))

    def _update_depth(self, state) -> None:
        """h = V / mass-cell area, the bed under the nodes, and the weights that carry the vertices."""
        areas = self.mass.node_areas(state.n)
        state.depth[:] = state.volume / areas
        state.bed[:] = self.bed_field(state.position)
        if self.buffers is not None:   # the buffers' water is what their boundary depth says
            self.buffers.update_states(state, state.time)
            frame_of = state.arrays["frame_of"]
            buffered = frame_of >= 0
            state.depth[buffered] = self.buffers.depth_of(frame_of)[buffered]
            state.volume[buffered] = state.depth[buffered] * areas[buffered]
        mass = self.mass
        if mass.free is None or not np.any(mass.free):
            self.vertex_weights, _ = self._kept_weights(state, (mass, self._no_nodes), mass.vertices, mass.hint_node)
            return
        # at a wet edge or an open edge the free vertices follow their owners' mean, the others are
        # interpolated; the split changes with the cells and with the nodes in inflow buffers
        inflow = self._inflow_buffer_nodes(state)
        split = self._free_split
        if split is None or split[0] is not mass or not np.array_equal(split[1], inflow):
            parts, by_owners = [mass.free_weights], mass.free
            if np.any(inflow):
                # an inflow buffer row moves as a block with its edge: its cells' vertices follow its nodes
                # only, so each row carries in exactly the water its piston swept
                owner_of = np.repeat(mass.poly_owner, np.diff(mass.poly_vert))
                rigid = np.zeros(len(mass.vertices), dtype=bool)
                rigid[mass.vert_index[inflow[owner_of]]] = True
                parts = [mass.owner_mean(rigid, inflow), mass.owner_mean(mass.free & ~rigid)]
                by_owners = mass.free | rigid
            split = self._free_split = (mass, inflow, np.nonzero(~by_owners)[0], parts)
        inner, parts = split[2], split[3]
        if self.wet_edge:   # every step: kept rows let a dry-bed front meeting a wall collapse the step 2 000 x
            inner_weights, changed = weights(self.tri, mass.vertices[inner],
                                             self._start_triangles(mass.hint_node[inner]), self.mode), True
        else:
            inner_weights, changed = self._kept_weights(state, (mass, inflow), mass.vertices[inner],
                                                        mass.hint_node[inner])
        if changed:
            self.vertex_weights = merge_weights(len(mass.vertices),
                                                (inner, inner_weights.offsets, inner_weights.index,
                                                 inner_weights.weight), *parts, n_nodes=state.n)

    def _inflow_buffer_nodes(self, state) -> np.ndarray:
        frame_of = state.arrays["frame_of"]
        inflow = np.zeros(state.n, dtype=bool)
        if self.buffers is not None:
            for k, frame in enumerate(self.buffers.frames):
                if frame.spec.kind == "inflow":
                    inflow |= frame_of == k
        return inflow

    # ------------------------------------------------------------------ the method
    def accelerations(self, state, velocity=None) -> np.ndarray:
        velocity = np.ascontiguousarray(state.velocity if velocity is None else velocity)
        displacement = state.position - self._prev_position
        can_remap = self.params.remap and self.buffers is None
        untangled = self.mass.vertices.copy() if can_remap and self.wet_edge else None
        self._relax(state.time)
        if np.any(displacement):   # with the weights of the configuration the nodes moved from
            self.mass.move(self.vertex_weights.apply(displacement), self.domain.vertices)
        self._geometry(state)
        if can_remap and self.mass.distorted():
            if self.wet_edge:
                self.mass = remap_wet_edge(self.mass, untangled, state, self.cells, self.domain, self.packed,
                                           self.convex, self.spacing)
            else:
                self.mass, state.volume[:] = remap.onto_voronoi(self.mass, state.volume, self.cells,
                                                                self.domain.vertices, self.spacing)
            self.counts["remaps"] += 1
        self._update_depth(state)
        eta = state.depth + state.bed
        cells = self.cells
        eps = self.params.eps * self.spacing
        limited = self.params.viscosity == "muscl"
        grad = limited_gradients(cells.poly_start, cells.poly_vert, cells.label, state.position, velocity) \
            if limited else self._no_gradient
        force = viscous_forces(cells.poly_start, cells.poly_vert, cells.x, cells.y, cells.label, state.position,
                               velocity, state.depth, self.g, self.params.alpha, self.params.alpha_expansion, eps,
                               grad, limited, 2.0 if self.fixed_cells else np.inf, self.params.viscosity_switch)
        if self.params.momentum == "compatible":
            mass = self.mass
            bed_at_vertex = self.bed_field(mass.vertices)
            vertex_force = vertex_forces(mass.poly_owner, mass.poly_vert, mass.vert_index, mass.vertices, eta,
                                         bed_at_vertex, self.g)
            if self.params.relax > 0 and not self.fixed_cells:
                eta_gradient = limited_gradients(cells.poly_start, cells.poly_vert, cells.label, state.position,
                                                 eta[:, None])[:, 0, :]
                self._relaxation = (mass, state.time, vertex_relaxation(
                    mass.poly_owner, mass.poly_vert, mass.vert_index, mass.vertices, state.position, eta,
                    eta_gradient, bed_at_vertex, state.depth, self.g, self.params.relax / self.spacing, self.spacing))
            acc = (self.vertex_weights.scatter(vertex_force) + force) / state.volume[:, None]
        else:
            # (7.9): viscous flux Pi/2 per unit depth on the Voronoi cell, pressure g eta~
            acc = -self.g * self.gradient(eta) + force / (state.depth * cells.area)[:, None]
        if self.params.columns:   # 1D: each cross-section moves as one, with its total force
            column_of = state.arrays["column_of"]
            force_x = np.bincount(column_of, acc[:, 0] * state.volume)
            volume = np.bincount(column_of, state.volume)   # 0 for the dropped sections
            acc[:, 0] = (force_x / np.where(volume > 0, volume, 1.0))[column_of]
        walls.slide(acc, state.arrays["node_kind"], self.domain, self.params.columns)
        acc[state.arrays["frame_of"] >= 0] = 0.0     # buffer nodes move with their edge's state
        self._prev_position = state.position.copy()
        return acc

    _no_gradient = np.zeros((1, 2, 2))
    _no_nodes = np.zeros(0, dtype=bool)

    def _relax(self, time: float) -> None:
        """nvm.relax: the vertices drift down the potential energy at the velocity of the last evaluation,
        over the time since it (one step late; dissipative, zero for a lake at rest), damping the
        odd-even depth mode the nodes' forces do not see. Skipped when the mass cells changed since."""
        if self._relaxation is None:
            return
        mass, since, vertex_velocity = self._relaxation
        self._relaxation = None
        if mass is self.mass and time > since:
            self.mass.move((time - since) * vertex_velocity, self.domain.vertices)

    def gradient(self, values: np.ndarray) -> np.ndarray:
        """Green-theorem gradient on the Voronoi cells, (1/A_I) sum_e f~_e n_e s_e (SPEC §3).

        f~ at every edge midpoint (walls included) by natural-neighbour interpolation,
        or the mean of the two nodes with `flux: mean`; exact for linear fields on any layout.
        """
        cells = self.cells
        mids, owners = edge_midpoints(cells.poly_start, cells.poly_vert, cells.x, cells.y)
        edge = interpolate_fields(self.tri, mids, self._start_triangles(owners), values, self.mode)
        if self.params.flux == "mean":
            neighbour = cells.label >= 0
            edge[neighbour] = 0.5 * (values[owners[neighbour]] + values[cells.label[neighbour]])
        return green_gradient(cells.poly_start, cells.poly_vert, cells.x, cells.y, cells.label, cells.area, edge)

    def constrain(self, state, velocity) -> int:
        """Keep wall nodes on their wall segment, corners in place, interior nodes inside the domain;
        buffer nodes take their edge's velocity."""
        node_kind, frame_of = state.arrays["node_kind"], state.arrays["frame_of"]
        if self.buffers is not None:
            buffered = frame_of >= 0
            velocity[buffered] = self.buffers.velocity_of(frame_of)[buffered]
        walls.slide(velocity, node_kind, self.domain, self.params.columns)
        return walls.keep_on_walls(state.position, velocity, node_kind, state.arrays["corner_position"],
                                   self.domain, self.spacing, self._vertex_tree)

    def _step_areas(self, state) -> np.ndarray:
        """The squared lengths of the time step, per node."""
        if self.wet_edge:
            # not at a wet edge: with the mirrored step the energy of a dry-bed dam break grew at its front
            # (step 11, 4 m spacing: 0.06 %), and the 1D one's triangulation was rebuilt on 707 of 1 958
            # steps (1 before); the walls' half cells keep that step down
            return self.cells.area
        if self.params.columns:   # a cross-section moves as one: its length is its width along x
            column_of = state.arrays["column_of"]
            (_, y0), (_, y1) = self.domain.bounds
            width = np.bincount(column_of, self.cells.area) / (y1 - y0)
            return (width ** 2)[column_of]
        return walls.mirrored_areas(self.cells.area, state.arrays["node_kind"], state.arrays["corner_position"],
                                    self._vertex_tree, self._corner_shares)

    def stable_dt(self, state, cfl: float) -> float:
        """dt = CFL min_I sqrt(A_I) / max_I (c_I + |u_I|), on the Voronoi cell sizes (SPEC §3), a wall
        node's with its mirror image across the wall (walls.mirrored_areas)."""
        signal = np.sqrt(self.g * state.depth) + np.linalg.norm(state.velocity, axis=1)
        return cfl * float(np.sqrt(np.min(self._step_areas(state)))) / float(np.max(signal))

    def time_step_cause(self, state) -> str:
        """dt = CFL sqrt(min A) / max (c + |u|): the node of the smallest cell and the fastest one."""
        signal = np.sqrt(self.g * np.maximum(state.depth, 0.0)) + np.linalg.norm(state.velocity, axis=1)
        areas = self._step_areas(state)
        small = int(np.argmin(areas))
        fast = int(np.argmax(signal))
        return (f"smallest cell {areas[small]:.3g} m^2 (as the step counts it) at {describe_particle(state, small).replace('particle', 'node')}; "
                f"fastest signal {signal[fast]:.3g} m/s at {describe_particle(state, fast).replace('particle', 'node')}")

    def check(self, state) -> str | None:
        if not self.params.remap or self.buffers is not None:
            bad = self.mass.distorted()
            if bad:
                why = "open edges: the cells are not remapped" if self.buffers is not None else "nvm.remap is off"
                return f"{bad} mass cell(s) inverted or tangled ({why})"
        return None

    # ------------------------------------------------------------------ nodes in, out, merged and split
    def adapt(self, state) -> bool:
        """Open edges: nodes in and out through them (buffers.py); else, with nvm.adapt, merge and split
        (adapt.py) and remap the volumes onto the new Voronoi cells. True when the nodes changed."""
        if self.buffers is not None:
            return self._exchange(state)
        if not self.params.adapt or self.wet_edge:
            return False
        change = merge_and_split(state, self.tri, self._start_triangles, self.mode, self.params.merge_ratio,
                                 self.params.split_ratio, self.bed_field)
        if change is None:
            return False
        keep, renumber, volume, merges, splits = change
        self._forget_weights()   # the nodes are renumbered
        old_mass = self.mass
        old_mass.poly_owner = renumber[old_mass.poly_owner]   # the old cells, owned by the surviving nodes
        self.counts["merges"] += merges
        self.counts["splits"] += splits
        state.boundary[:] = self._boundary_codes(state)
        # the new nodes inserted, the merged ones dropped; the survivors then move to the midpoints
        self._change_nodes(keep, state.position[np.count_nonzero(keep):])
        self._geometry(state)
        self.mass, state.volume[:] = remap.onto_voronoi(old_mass, volume, self.cells, self.domain.vertices,
                                                        self.spacing)
        self._update_depth(state)
        self._prev_position = state.position.copy()
        return True

    def _exchange(self, state) -> bool:
        change = self.buffers.exchange(state.position, state.volume, state.arrays["frame_of"])
        if change is None:
            return False
        self._forget_weights()   # nodes in and out: renumbered
        self.mass, rebuilt = self.buffers.apply(change, state, self.mass, self.domain, self.bed_field)
        if rebuilt:
            self._change_nodes(change.keep, state.position[np.count_nonzero(change.keep):])
            self._geometry(state)
        self._update_depth(state)
        if rebuilt:
            self._prev_position = state.position.copy()
        return True

    def _change_nodes(self, keep: np.ndarray, added: np.ndarray) -> None:
        """The triangulation after the nodes outside the mask `keep` are dropped and `added` appended (in
        place, at the nodes' positions of the last triangulation; Qhull when that fails)."""
        self.tri, rebuilt = geo.change_nodes(self.tri, keep, added, self.domain, self.convex)
        self.counts["qhull_rebuilds"] += int(rebuilt)

    def open_flow(self) -> dict | None:
        """Water through the open edges (summary.json), None without them."""
        return self.buffers.report() if self.buffers is not None else None

    # ------------------------------------------------------------------ sampling and output
    def sample_depth(self, state, points: np.ndarray) -> np.ndarray:
        """Depth at arbitrary points by natural-neighbour interpolation of the nodal depths (0 outside
        the domain, and on dry land: outside every mass cell)."""
        return self._sample(state, points, state.depth)

    def sample_velocity(self, state, points: np.ndarray) -> np.ndarray:
        """Velocity at arbitrary points, interpolated like the depth (0 outside the water)."""
        return self._sample(state, points, state.velocity)

    def _sample(self, state, points: np.ndarray, values: np.ndarray) -> np.ndarray:
        points = np.ascontiguousarray(points, dtype=float)
        values2 = values.reshape(state.n, -1)
        _, nearest = cKDTree(state.position).query(points)
        inside = self.physical.contains(points)
        out = np.zeros((len(points), values2.shape[1]))
        if self.wet_edge:
            owner = self.mass.owner_at(points)
            inside &= owner >= 0
        if not np.any(inside):
            return out.reshape((len(points),) + values.shape[1:])
        start = self._start_triangles(nearest[inside])
        if not self.fixed_cells:
            out[inside] = interpolate_fields(self.tri, points[inside], start, values2, self.mode)
            return out.reshape((len(points),) + values.shape[1:])
        sampled = interpolate_fields(self.tri, points[inside], start, values2, self.mode, outside_ok=True)
        # beyond the nodes' triangulation (at the wet edge, or between an inflow edge and its buffer
        # row) the value of the point's own cell, or of the nearest node
        beyond = ~np.all(np.isfinite(sampled), axis=1)
        fallback = (owner if self.wet_edge else nearest)[inside]
        if self.wet_edge:
            # near the nodes' hull (the front) the coordinates degenerate (the sample's Voronoi cell is
            # unbounded); a convex combination stays within the range of the owner and its neighbours
            offsets, nbrs = self.tri.nbr_offsets, self.tri.nbrs
            has = np.diff(offsets) > 0
            low, high = values2.copy(), values2.copy()
            starts = offsets[:-1][has]
            low[has] = np.minimum(low[has], np.minimum.reduceat(values2[nbrs], starts))
            high[has] = np.maximum(high[has], np.maximum.reduceat(values2[nbrs], starts))
            with np.errstate(invalid="ignore"):
                beyond |= np.any((sampled < low[fallback]) | (sampled > high[fallback]), axis=1)
        sampled[beyond] = values2[fallback[beyond]]
        out[inside] = sampled
        return out.reshape((len(points),) + values.shape[1:])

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

    def describe(self) -> str:
        v = self.params
        return (f"{v.momentum} momentum, {v.interpolation} interpolation, viscosity alpha {v.alpha:g} "
                f"(receding {v.alpha_expansion:g}), remap {'on' if v.remap else 'off'}, "
                f"adapt {'on' if v.adapt else 'off'}")

    def diagnostics(self) -> dict:
        out = {"momentum_form": self.momentum, "interpolation": self.params.interpolation, **self.counts}
        if self.counts["triangulations"]:
            out["qhull_rebuild_fraction"] = self.counts["qhull_rebuilds"] / self.counts["triangulations"]
        if self.wet_edge:
            out["wet_edge"] = True
        return out


