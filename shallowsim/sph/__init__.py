"""Smoothed particle hydrodynamics for the shallow-water equations (SPEC §2, source chapter 5).

parameters.py  the options of `sph:` and their defaults
seeding.py     particles on the case's lattice
walls.py       ghost particles mirrored across the walls
buffers.py     buffer particles beyond open edges
kernels.py, neighbours.py, pairs.py   the compiled kernels, neighbour search and pair loops
solver.py      SPHSolver
"""
from __future__ import annotations

import math

import numpy as np

from ..boundaries import OpenEdges
from ..method import MethodSpec
from ..validation import fail
from .kernels import KERNELS, support
from .parameters import LIST_GROWTH, PRESETS, SPHParameters

# peak bytes per particle of whole runs (benchmarks/bench_memory.py, default settings, 46 neighbour
# candidates in 2D): 920 at 1e4 particles, 800 at 1e5, 560 at 4e5; state and integrator copies
# plus 12 bytes per candidate of the neighbour list and its pair loops, with a margin
_BYTES_BASE, _BYTES_PER_CANDIDATE = 500.0, 14.0
_MANY_WALLS = 200    # wall edges beyond which the ghosts' per-edge loop dominates a step (0.25 ms per edge measured)


class SPHSpec(MethodSpec):
    name = "sph"
    description = "smoothed particle hydrodynamics (SPEC §2)"
    parameters = SPHParameters
    presets = PRESETS

    def check_parameters(self, params: SPHParameters, path: str) -> None:
        if params.kernel == "gaussian_truncated" and params.smoothing_length == "variable":
            fail(f"{path}.kernel", "gaussian_truncated jumps at its cut-off, so l cannot follow the depth; "
                 "use it with smoothing_length: fixed (or use gaussian)")

    def check_case(self, case) -> None:
        walls = sum(kind == "wall" for kind in case.domain.edge_kinds) if case.dim == 2 else 0
        if walls > _MANY_WALLS:   # slow, not wrong: say so before the run crawls
            case.warnings.append(f"domain.polygon: sph mirrors each of the {walls} wall edges in Python at every "
                                 f"step (about {walls * 0.25:.0f} ms per step per 1 000 particles); simplify the "
                                 "outline if you can")
        # an inflow edge takes its state from the water next to it (J-): on a dry bed it lets in
        # only what the few particles that cross carry (a sliver of the discharge)
        for frame in OpenEdges(case.domain, case.particles.spacing, case.g).frames:
            if frame.spec.kind != "inflow":
                continue
            probe = frame.origin + np.outer(frame.lanes, frame.tangent) + 0.5 * case.particles.spacing * frame.normal
            if not np.any(case.initial.depth_at(probe, case.bed) > 0):
                fail("domain.boundaries", f"sph needs water along inflow {frame.spec.name} at t = 0 (its boundary "
                     "state comes from the water next to the edge)")

    def particle_count(self, case) -> float:
        """The lattice, plus the buffer rows beyond open edges."""
        count = super().particle_count(case)
        params, spacing = case.parameters, case.particles.spacing
        layers = math.ceil(2.0 * support(KERNELS[params.kernel], params.kappa) * params.smoothing) + 1
        for frame in OpenEdges(case.domain, spacing, case.g).frames:
            count += layers * max(1, len(frame.lanes))
        return count

    def bytes_per_particle(self, case) -> float:
        params = case.parameters
        reach = support(KERNELS[params.kernel], params.kappa) * params.smoothing * LIST_GROWTH
        candidates = math.pi * reach * reach if case.dim == 2 else 2.0 * reach
        return _BYTES_BASE + _BYTES_PER_CANDIDATE * candidates

    def build(self, case):
        from .solver import SPHSolver   # the compiled modules load when a run is prepared, not at start-up
        return SPHSolver(case.parameters, case.domain, case.bed, case.g, case.particles.spacing)


METHOD = SPHSpec()
