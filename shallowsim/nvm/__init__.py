"""The Natural Volume Method (SPEC §3, source chapters 4, 6 and 7).

parameters.py     the options of `nvm:` and their defaults
seeding.py        nodes on the walls and an interior lattice
walls.py          wall nodes that slide, corners that stay
buffers.py        rows of buffer nodes at open edges
geometry.py       restricted Delaunay triangulation and clipped Voronoi cells
interpolation.py  natural-neighbour (Laplace / Sibson) interpolation by local Bowyer-Watson insertion
masscells.py      the deforming mass cells that carry the water volumes
remap.py          conservative remaps of the volumes onto new cells
wetedge.py        dry land: mass cells that end at a wet edge
adapt.py          merging and splitting nodes
forces.py         the compiled pressure, viscosity and gradient loops
solver.py         NVMSolver
"""
from __future__ import annotations

import dataclasses

import numpy as np

from ..geometry import Domain
from ..method import MethodSpec
from ..validation import fail
from .buffers import NodeBuffers, layout_problem
from .parameters import PRESETS, NVMParameters
from .seeding import seed_nodes

CHANNEL_LANES = 4   # width, in spacings, of the channel a 1D case becomes
# peak bytes per node of whole runs (benchmarks/bench_memory.py): 2 000 from 1e4 to 4e5 nodes;
# with room for remaps, Qhull rebuilds and the cells' output
_BYTES_PER_NODE = 3000.0


class NVMSpec(MethodSpec):
    name = "nvm"
    description = "the Natural Volume Method (SPEC §3)"
    parameters = NVMParameters
    presets = PRESETS

    def default_layout(self, domain: Domain) -> str:
        # hex: a square lattice is degenerate for Voronoi (four cocircular nodes a vertex);
        # with open edges NVM needs rows of nodes along them: square
        return "hex" if domain.dim == 2 and not domain.open_edges else "square"

    def adjust_case(self, case) -> None:
        """NVM is a 2D method: a line is solved as a channel CHANNEL_LANES spacings wide with slip walls,
        on a square lattice whose cross-sections move as one."""
        if case.dim != 1:
            return
        domain, spacing = case.domain, case.particles.spacing
        a, b = domain.vertices[0, 0], domain.vertices[1, 0]
        width = CHANNEL_LANES * spacing
        rectangle_edge = {0: 3, 1: 1}   # rectangle edges: 0 bottom, 1 x = b, 2 top, 3 x = a
        kinds = ["wall"] * 4
        for end, kind in enumerate(domain.edge_kinds):
            kinds[rectangle_edge[end]] = kind
        for edge in domain.open_edges:
            edge.index = rectangle_edge[edge.index]
        case.domain = Domain(2, np.array([[a, 0.0], [b, 0.0], [b, width], [a, width]]), kinds, domain.open_edges)
        case.particles = dataclasses.replace(case.particles, layout="square", center=None, count_requested=None)
        case.parameters.columns = True
        case.warnings.append(f"method nvm: the interval is solved as a channel {CHANNEL_LANES} spacings "
                             f"({width:g} m) wide with slip walls (NVM is 2D)")

    def check_case(self, case) -> None:
        params: NVMParameters = case.parameters
        domain, spacing = case.domain, case.particles.spacing
        buffers = None
        if domain.open_edges:
            problem = layout_problem(domain)
            if problem:
                fail("domain.boundaries", problem)
            if params.adapt:
                fail("nvm.adapt", "not available with open edges (their buffer rows change the nodes)")
            if case.particles.layout != "square":
                fail("particles.layout", f"nvm's open edges need the square lattice (rows of nodes along the "
                     f"edge), got {case.particles.layout}")
            buffers = NodeBuffers(domain, spacing, case.g)
        if params.columns and params.adapt:
            fail("nvm.adapt", "not available for a 1D case (its cross-sections move as one)")
        nodes_domain = buffers.extended if buffers is not None else domain
        nodes = seed_nodes(case, domain, nodes_domain, buffers, spacing, params.jitter, params.columns)
        if buffers is not None:
            for frame in buffers.frames:
                inside, _ = frame.coordinates(nodes.position)
                if not np.any((nodes.depth > 0) & (inside > 0) & (inside < spacing) & frame.facing(nodes.position)):
                    fail("domain.boundaries", f"nvm needs water along open {frame.spec.name} at t = 0 (no wet-edge "
                         "rows at open edges)")
        if not np.any(nodes.wet & (nodes.frame_of < 0)):
            fail("initial", "no water in the domain (every node is dry)")
        dry = not np.all(nodes.wet)
        if (dry or buffers is not None) and params.momentum != "compatible":
            fail("nvm.momentum", f"{'dry areas' if dry else 'open edges'} need the compatible form, "
                 f"got {params.momentum}")
        if dry and params.adapt:
            fail("nvm.adapt", "not available with dry areas (the wet edge is not remapped)")
        limit = params.cfl_limit
        if case.time.cfl is not None and case.time.cfl > limit:
            fail("time.cfl", f"NVM is stable for CFL <= {limit:g} (SPEC §4), got {case.time.cfl:g}; "
                 "raise nvm.cfl_limit to accept more")
        if limit > 0.5:
            case.warnings.append(f"nvm.cfl_limit = {limit:g} allows CFL above 0.5, beyond what the "
                                 "Lagrangian scheme is known to tolerate")

    def particle_count(self, case) -> float:
        """The lattice, the wall nodes and two buffer rows beyond each open edge."""
        domain, spacing = case.domain, case.particles.spacing
        perimeter = float(np.sum(np.linalg.norm(np.diff(np.vstack([domain.vertices, domain.vertices[:1]]), axis=0),
                                                axis=1)))
        return super().particle_count(case) + perimeter / spacing * (1 + 2 * bool(domain.open_edges))

    def bytes_per_particle(self, case) -> float:
        return _BYTES_PER_NODE

    def bytes_per_output(self, case) -> float:
        """The particles' VTU and HDF5, and the cells' VTU (a polygon of about 7 vertices per node)."""
        return super().bytes_per_output(case) + 250.0

    def build(self, case):
        from .solver import NVMSolver   # the compiled modules load when a run is prepared, not at start-up
        return NVMSolver(case.parameters, case.domain, case.bed, case.g, case.particles.spacing)


METHOD = NVMSpec()
