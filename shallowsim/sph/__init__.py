"""Smoothed particle hydrodynamics for the shallow-water equations (SPEC §2, source chapter 5).

parameters.py  the options of `sph:` and their defaults
seeding.py     particles on the case's lattice
walls.py       ghost particles mirrored across the walls
buffers.py     buffer particles beyond open edges
kernels.py, neighbours.py, pairs.py   the compiled kernels, neighbour search and pair loops
solver.py      SPHSolver
"""
from __future__ import annotations

from ..method import MethodSpec
from ..validation import fail
from .parameters import PRESETS, SPHParameters


class SPHSpec(MethodSpec):
    name = "sph"
    description = "smoothed particle hydrodynamics (SPEC §2)"
    parameters = SPHParameters
    presets = PRESETS

    def check_parameters(self, params: SPHParameters, path: str) -> None:
        if params.kernel == "gaussian_truncated" and params.smoothing_length == "variable":
            fail(f"{path}.kernel", "gaussian_truncated jumps at its cut-off, so l cannot follow the depth; "
                 "use it with smoothing_length: fixed (or use gaussian)")

    def build(self, case):
        from .solver import SPHSolver   # the compiled modules load when a run is prepared, not at start-up
        return SPHSolver(case.parameters, case.domain, case.bed, case.g, case.particles.spacing)


METHOD = SPHSpec()
