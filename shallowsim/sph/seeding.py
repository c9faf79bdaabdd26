"""SPH's particles at t = 0: the case's lattice, each particle carrying depth x cell area of water.

The buffer particles beyond open edges are added by `buffers.ParticleBuffers.seed` when the
solver is initialised (their state comes from the water next to the edge).
"""
from __future__ import annotations

from ..lattice import seed_state
from ..state import ParticleState


def seed(case) -> ParticleState:
    return seed_state(case)
