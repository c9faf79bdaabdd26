"""SPH's particles at t = 0: the case's lattice, or cells graded at the jumps of the free surface.

Each particle carries depth x cell area of water (the solver may fit the masses afterwards).
The buffer particles beyond open edges are added by `buffers.ParticleBuffers.seed` when the
solver is initialised (their state comes from the water next to the edge).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..fields import DamBreak
from ..lattice import seed_graded, seed_particles, seed_state
from ..state import ParticleState

MAX_GROWTH = 0.1   # graded seeding: masses grow by at most 10 % per cell, however coarse the lattice


@dataclass
class Seeded:
    state: ParticleState
    spacing: float                   # the nominal spacing (graded with particles.count: the one that met it)
    dry_cells: tuple | None          # (positions, areas, bed) of the dry cells, for the mass fit


def seed(case, params) -> Seeded:
    """The case's particles: graded at the jumps of the free surface (sph.seeding: graded), else its lattice.

    At a jump the deep side's cells are refined so the masses meet equal, and grow back to the
    lattice's by 1 + growth per cell, growth = spacing / (grading_length x the domain's extent
    along the grading direction), at most MAX_GROWTH: the graded zone keeps its width as the
    lattice is refined, so the contact's error falls with the spacing. Grading needs the initial
    depth to vary along one direction only (1D, dam breaks, a bed profile along x) and a square
    lattice without open edges; otherwise the lattice is used. With particles.count the nominal
    spacing is chosen so the graded cells number about that many.
    """
    spacing = case.particles.spacing
    direction = grading_direction(case) if params.seeding == "graded" else None
    if direction is None:
        seeding = seed_particles(case.domain, spacing, case.particles.layout or "square",
                                 case.particles.center, case.particles.count_requested)
    else:
        depth_along, surface_along = fields_along(case, direction)
        extent = float(np.ptp(case.domain.vertices @ direction))
        count = case.particles.count_requested

        def growth_at(spacing):
            return min(MAX_GROWTH, spacing / (params.grading_length * extent))

        if count:   # the nominal spacing whose graded cells come closest to `count` (rows round)
            tried = []
            for _ in range(8):
                cells = seed_graded(case.domain, spacing, direction, depth_along, surface_along,
                                    growth_at(spacing), estimate=True)
                tried.append((abs(cells - count), spacing))
                if abs(cells - count) <= 1e-3 * count:
                    break
                spacing *= (cells / count) ** (1.0 / case.dim)
            spacing = min(tried)[1]
        seeding = seed_graded(case.domain, spacing, direction, depth_along, surface_along, growth_at(spacing))
    depth = case.initial.depth_at(seeding.position, case.bed)
    dry = depth <= 0
    dry_cells = (seeding.position[dry], seeding.area[dry], case.bed(seeding.position[dry])) if np.any(dry) else None
    return Seeded(seed_state(case, seeding), float(spacing), dry_cells)


def grading_direction(case):
    """The unit direction along which alone the initial depth varies, or None (uniform, 2D fields, open edges)."""
    layout = case.particles.layout or "square"
    if case.domain.open_edges or (case.dim == 2 and layout != "square"):
        return None
    lo, hi = case.domain.bounds
    rng = np.random.default_rng(12)
    points = lo + rng.random((256, 2)) * (hi - lo)
    if case.dim == 1:
        points[:, 1] = 0.0
    depth = case.initial.depth_at(points, case.bed)
    if np.ptp(depth) == 0.0:
        return None   # uniform: the lattice has equal masses already
    if case.dim == 1:
        return np.array([1.0, 0.0])
    candidates = [np.asarray(f.direction, dtype=float) for f in (case.initial.depth, case.initial.free_surface)
                  if isinstance(f, DamBreak)] + [np.array([1.0, 0.0]), np.array([0.0, 1.0])]
    size = float(np.linalg.norm(hi - lo))
    for d in candidates:
        d = d / np.linalg.norm(d)
        moved = points + (rng.random(len(points)) - 0.5)[:, None] * size * np.array([-d[1], d[0]])
        if np.array_equal(case.initial.depth_at(moved, case.bed), depth):
            return d
    return None


def fields_along(case, direction):
    """The initial depth and free surface as functions of s = x . direction (they do not vary across)."""
    across = np.array([-direction[1], direction[0]])
    t_mid = 0.0 if case.dim == 1 else 0.5 * (np.min(case.domain.vertices @ across) + np.max(case.domain.vertices @ across))

    def depth_along(s):
        return case.initial.depth_at(np.outer(s, direction) + t_mid * across, case.bed)

    def surface_along(s):
        points = np.outer(s, direction) + t_mid * across
        return case.initial.depth_at(points, case.bed) + case.bed(points)

    return depth_along, surface_along


class InitialSurface:
    """The case's initial free surface as a function of position (the mass fit finds its jumps); a class,
    not a closure, so that a checkpoint can keep it."""

    def __init__(self, initial, bed):
        self.initial, self.bed = initial, bed

    def __call__(self, points):
        return self.initial.depth_at(points, self.bed) + self.bed(points)


def initial_surface(case) -> InitialSurface:
    return InitialSurface(case.initial, case.bed)
