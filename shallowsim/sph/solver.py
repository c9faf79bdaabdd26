"""The SPH method for the shallow-water equations (SPEC §2, source chapter 5).

`SPHSolver` owns everything method-specific: smoothing lengths (kept in the particle
state's arrays, with each particle's nominal volume), wall ghosts, the bucket grid and
neighbour list, the compiled pair loops. It implements `method.Method`.

One evaluation: mirror the particles near walls into ghosts, bucket-sort real and
ghost particles, build the neighbour list (with room for the smoothing lengths to
grow), sum the depths (solving l_i with h_i when l is variable), then the
momentum equation.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.linalg import LinearOperator, bicgstab, spsolve

from ..geometry import Domain
from ..method import Method, describe_particle
from . import kernels, pairs, walls
from .buffers import ParticleBuffers
from .seeding import initial_surface, seed
from .parameters import LIST_GROWTH, SPHParameters
from .neighbours import build_grid, in_grid_order, neighbour_list, neighbour_list_within, row_bands, to_real

_FORMS = {"conservative": pairs.CONSERVATIVE, "balanced": pairs.BALANCED, "source": pairs.SOURCE}
_VISCOSITIES = {"riemann": pairs.RIEMANN, "monaghan": pairs.MONAGHAN}
_CORRECTIONS = {"none": pairs.NO_CORRECTION, "partial": pairs.PARTIAL, "full": pairs.FULL}
DIRECT_LIMIT = 2000   # mass fit: sparse LU up to this many unknowns (its fill-in: 5 KB a particle at 1e4), BiCGSTAB above
_ROWS_AT_ONCE = 4096   # mass fit: rows of the kernel matrix looked at together for jumps
FIT_RANGE = 10.0   # a fitted mass further than this factor from its cell's water takes the natural mass
SHORE_FLOOR = 1e-6   # smallest fitted mass over the natural one (0 after underflow on thacker_planar hex)
# one-pass neighbour list: room for a particle's count at the last list x 1.15 + 4 (a count that grows
# past it, rare, costs the two-pass list once)
LIST_ROOM = (1.15, 4)
_NO_GRADIENT = np.zeros((1, 2, 2))   # placeholder velocity gradients when the viscosity is not reconstructed


def solve_near(matrix, rhs, guess):
    """x with matrix @ x = rhs, x close to `guess` (both positive): sparse LU for small systems; above
    DIRECT_LIMIT unknowns BiCGSTAB on x / guess from 1 (20 s -> 3 s at 1e5 particles), LU if it stalls.
    The scaling is an operator, not a scaled copy of the matrix."""
    if len(rhs) > DIRECT_LIMIT:
        scaled = LinearOperator(matrix.shape, matvec=lambda ratio: matrix @ (ratio.ravel() * guess), dtype=float)
        ratio, info = bicgstab(scaled, rhs, x0=np.ones(len(rhs)), rtol=1e-13, atol=0.0, maxiter=5000)
        if info == 0:
            return ratio * guess
    return np.atleast_1d(spsolve(matrix.tocsc(), rhs))


def pin_rows(matrix, rows: np.ndarray) -> None:
    """Make the given rows of a CSR matrix (with its diagonal stored) identity rows, in place."""
    counts = np.diff(matrix.indptr)[rows]
    if counts.sum() == 0:
        return
    entry = np.arange(counts.sum()) + np.repeat(matrix.indptr[rows] - np.cumsum(counts) + counts, counts)
    matrix.data[entry] = np.where(matrix.indices[entry] == np.repeat(rows, counts), 1.0, 0.0)


@dataclass
class _Work:
    """Real particles and ghosts in bucket-sorted order, with their neighbour list."""
    order: np.ndarray       # sorted position -> index among [real particles, ghosts]
    source: np.ndarray      # sorted position -> index of the real particle it is or mirrors
    is_real: np.ndarray
    pos: np.ndarray
    vel: np.ndarray
    mass: np.ndarray
    nominal: np.ndarray
    bed: np.ndarray
    smoothing: np.ndarray
    l_cap: np.ndarray
    offsets: np.ndarray
    nbr: np.ndarray
    bands: np.ndarray       # sorted positions where bands of grid rows start (pairs.accelerations)
    depth: np.ndarray | None = None
    omega: np.ndarray | None = None


class SPHSolver(Method):
    name = "sph"

    def __init__(self, params: SPHParameters, domain: Domain, bed, g: float, spacing: float):
        self.params = params
        self.domain = domain
        self.dim = domain.dim
        self.bed_field = bed
        self.g = float(g)
        self.spacing = float(spacing)
        self.kind = kernels.KERNELS[params.kernel]
        self.support = kernels.support(self.kind, params.kappa)
        self.norm = kernels.normalisation(self.kind, self.dim, params.kappa)
        self.shift = kernels.shift(self.kind, params.kappa)
        self.variable = params.smoothing_length == "variable"
        momentum = params.momentum
        if momentum == "auto":
            momentum = "conservative" if getattr(bed, "is_constant", False) else "balanced"
        self.momentum = momentum
        self.form = _FORMS[momentum]
        self.viscosity = _VISCOSITIES[params.viscosity]
        self.correction = _CORRECTIONS[params.correction]
        # first-moment correction of the difference terms; on a flat bed the conservative form has none
        self.moment_fix = params.moment_correction and (momentum == "balanced" or not getattr(bed, "is_constant", False))
        self.reconstruct = params.reconstruction in ("muscl", "muscl_bj")
        self.limit_gradient = params.reconstruction == "muscl_bj"
        self.dry_cells = None   # (positions, areas, bed) of the seeding's dry cells, for the mass fit
        self.initial_surface = None   # the case's initial free surface as a function of position
        self.fit_exact = None   # after a mass fit: the particles whose summed depth is their initial depth
        # the lattice's typical kernel sum over its cell depth (1.0017 in 1D, 1.0042 in 2D with the
        # defaults); fitted masses hold the cells' water divided by it (1.0 with area masses)
        self.lattice_sum = 1.0
        self.n_ghosts = 0
        self._walls = walls.wall_frame(domain) if domain.dim == 2 else None
        self._reflection = np.empty((0, 2, 2))   # the last evaluation's ghosts: reflections, their sources
        self._ghost_source = np.empty(0, dtype=np.int64)
        self._last_work = None   # (positions, neighbourhood) of the last evaluation, reused by the samplers
        self.list_rebuilds = 0
        self.wall_reflections = 0
        self._list_counts = None   # each real particle's neighbour count in the last list (sizes the next)
        self.list_passes = {"one": 0, "two": 0}

    # ------------------------------------------------------------------ set-up
    def seed(self, case):
        seeded = seed(case, self.params)
        self.spacing = seeded.spacing
        self.dry_cells = seeded.dry_cells
        self.initial_surface = initial_surface(case)
        return seeded.state

    def initialise(self, state) -> None:
        """Smoothing lengths from the seeding spacing, depth by summation, optional mass fitting.

        With open edges, the buffer particles beyond them are added to the state first.
        """
        self.buffers = None
        if self.domain.open_edges:
            # enough rows that a particle at the edge has its whole support, however l grows
            layers = int(np.ceil(2.0 * self.support * self.params.smoothing)) + 1
            self.buffers = ParticleBuffers(self.domain, self.spacing, layers, self.g)
            self.buffers.seed(state, self.bed_field, state.time)
        seeded_depth = state.depth.copy()
        smoothing_length = np.full(state.n, self.params.smoothing * self.spacing)
        if self.variable:   # start Newton from each cell's own size (graded cells differ)
            smoothing_length = self.params.smoothing * (state.volume / state.depth) ** (1.0 / self.dim)
        state.declare("smoothing_length", smoothing_length)
        state.declare("nominal", state.volume.copy())   # the volume l follows (the masses may be fitted)
        state.bed[:] = self.bed_field(state.position)
        self.lattice_sum = 1.0
        if self.params.initial_mass == "fit":
            self.lattice_sum = self._fit_masses(state, seeded_depth)
            if self.buffers is not None:   # new particles carry a lattice cell's water without the bias
                self.buffers.volume_scale = 1.0 / self.lattice_sum
        self.update_depth(state)
        if self.params.initial_mass != "fit" and self.buffers is not None:
            # plain volumes: the buffers' depths follow the lattice's sum
            self.buffers.depth_scale = self._lattice_depth_ratio(state, seeded_depth)
            self.update_depth(state)

    def _lattice_depth_ratio(self, state, seeded_depth) -> float:
        """Summed over seeded depth, at the particles a full support away from every edge (median)."""
        if self.params.initial_mass == "fit":
            return 1.0
        reach = self.support * float(np.max(state.arrays["smoothing_length"]))
        if self.dim == 1:
            a, b = self.domain.vertices[0, 0], self.domain.vertices[1, 0]
            x = state.position[:, 0]
            far = (x - a > reach) & (b - x > reach)
        else:
            far = self.domain.contains(state.position) & (self.domain.edge_distance(state.position) > reach)
        far &= state.fluid
        if not np.any(far):
            return 1.0
        return float(np.median(state.depth[far] / seeded_depth[far]))

    def _fit_masses(self, state, seeded) -> float:
        """Choose the masses so the summed depth is the initial depth: no lattice bias on any layout.

        A lattice's kernel sum is not its cell depth (Wendland, l = 1.6 dx: 1.0017 h in 1D, 1.0042 h
        in 2D; more on clipped, merged or polar cells), so plain cell volumes start every run off by
        that much. The masses solve sum_j m_j W(x_i - x_j, l_i) = h0_i with l_i = smoothing
        (nominal_i / h0_i)^(1/dim), the l the run's Newton iteration then finds again (l follows
        the nominal volumes, not the fitted masses). No positive masses match a jump of the free
        surface or a cliff of water over dry land, so the particles whose support spans one, and
        the buffer particles, take the natural mass (cell water / the lattice's typical kernel sum)
        and the rest is solved with them fixed. Where that asks for a mass outside FIT_RANGE of
        its cell's water (a shoreline), positive multiplicative corrections approach the fit
        instead (a shoreline particle's mass tends to SHORE_FLOOR x natural). `self.fit_exact`
        marks the particles whose summed depth is h0 to 1e-12.
        Returns the typical kernel sum.
        """
        nominal = state.arrays["nominal"]
        area = nominal / seeded
        matrix = self._kernel_matrix(state, seeded)
        lattice_sum = matrix @ area
        fixed = ~state.fluid | self._across_jumps(state, matrix)
        if self.dry_cells is not None:
            dry_weights, drop = self._dry_cell_sums(state, seeded + state.bed)
            lattice_sum += dry_weights
            fixed |= drop > 1e-9 * seeded
        # one typical sum, not each particle's: where cell sizes change (graded cells) a particle's
        # own sum says little about its water, and dividing by it made the masses jump again
        typical = float(np.median(lattice_sum[state.fluid]))
        natural = nominal / typical
        masses = natural.copy()
        free = ~fixed
        if np.any(free):
            # the fixed particles' rows become m_i = natural_i: one system of the whole matrix, in place
            # (the free rows and columns as a copy, and their rows again, were 3 x its memory)
            pin_rows(matrix, np.flatnonzero(fixed))
            masses = solve_near(matrix, np.where(free, seeded, natural), natural)
            masses[fixed] = natural[fixed]
            bad = free & ~(np.isfinite(masses) & (masses > natural / FIT_RANGE) & (masses < FIT_RANGE * natural))
            if np.any(bad):   # no positive solution (a shoreline): approach it by positive corrections
                start = np.where(np.isfinite(masses[free]), masses[free], natural[free])
                masses[free] = np.clip(start, natural[free] / FIT_RANGE, FIT_RANGE * natural[free])
                low, high = SHORE_FLOOR * natural[free], FIT_RANGE * natural[free]
                for _ in range(5000):
                    ratio = seeded[free] / (matrix @ masses)[free]   # free rows: the kernel sums
                    # a shoreline particle's mass tends to 0 (its deeper neighbours sum past its depth)
                    masses[free] = np.clip(masses[free] * ratio, low, high)
                    if np.max(np.abs(ratio - 1.0)) < 1e-13:
                        break
                fixed |= free & ~(np.abs(matrix @ masses / seeded - 1.0) < 1e-12)   # free rows only
        self.fit_exact = ~fixed
        state.volume[:] = masses
        return typical

    def _across_jumps(self, state, matrix) -> np.ndarray:
        """The particles with a neighbour (within the support) across a discontinuity of the initial
        free surface, found by sampling the case's field between them."""
        out = np.zeros(state.n, dtype=bool)
        surface_at = self.initial_surface
        if surface_at is None:
            return out
        eta = surface_at(state.position)
        picked = [(np.empty(0, dtype=np.int64), np.empty(0, dtype=np.int64), np.empty(0))]
        for first in range(0, state.n, _ROWS_AT_ONCE):   # in blocks of rows: per-pair arrays of all pairs
            block = matrix[first:first + _ROWS_AT_ONCE].tocoo()   # would be the fit's peak memory
            i, j = block.row.astype(np.int64) + first, block.col.astype(np.int64)
            step = np.abs(eta[i] - eta[j])
            depth = np.maximum(np.abs(state.depth[i]), np.abs(state.depth[j]))
            pick = step > 1e-2 * depth   # smaller jumps (and kinks) are fitted exactly: mild oscillations
            picked.append((i[pick], j[pick], step[pick]))
        i, j, step = (np.concatenate(parts) for parts in zip(*picked))
        if len(i) == 0:
            return out
        # zoom four times (9 samples each) into the stretch of i-j where the surface changes most: a
        # jump keeps its whole change in 1/6561 of the segment, a slope or kink does not
        a, b = state.position[i], state.position[j]
        t = np.linspace(0.0, 1.0, 9)
        rows = np.arange(len(i))
        for _ in range(4):
            points = a[:, None, :] * (1.0 - t)[None, :, None] + b[:, None, :] * t[None, :, None]
            along = surface_at(points.reshape(-1, 2)).reshape(len(i), len(t))
            k = np.argmax(np.abs(np.diff(along, axis=1)), axis=1)
            a, b = points[rows, k], points[rows, k + 1]
        jump = np.abs(surface_at(b) - surface_at(a)) > 0.5 * step
        out[i[jump]] = True
        out[j[jump]] = True
        return out

    def _dry_cell_sums(self, state, surface):
        """Sums over the seeding's dry cells at each particle (pairs.dry_cell_sums): their kernel weight,
        and how far the particle's free surface stands above the lowest of their beds."""
        cell_pos, cell_area, cell_bed = self.dry_cells
        smoothing_length = state.arrays["smoothing_length"]
        radius = self.support * smoothing_length
        grid = build_grid(cell_pos, self.support * float(np.median(smoothing_length)), self.dim)
        order = grid.order
        sorted_pos = np.ascontiguousarray(cell_pos[order])
        points = np.ascontiguousarray(state.position)
        offsets, nbr = neighbour_list(points, radius, np.ones(state.n, dtype=np.bool_), sorted_pos,
                                      np.zeros(len(order)), grid.cell_start, grid.ncx, grid.ncy, grid.xmin,
                                      grid.ymin, grid.cell_size)
        weights, drop = np.empty(state.n), np.empty(state.n)
        pairs.dry_cell_sums(points, smoothing_length, surface, sorted_pos, cell_area[order], cell_bed[order],
                            offsets, nbr, *self._kernel_args(), weights, drop)
        return weights, drop

    def _kernel_matrix(self, state, depth):
        """The summation operator h = M m (ghosts folded onto their sources) at l = smoothing (nominal / depth)^(1/dim)."""
        if self.variable:
            state.arrays["smoothing_length"][:] = self.params.smoothing * (
                state.arrays["nominal"] / depth) ** (1.0 / self.dim)
        work = self._neighbourhood(state, state.velocity)
        indptr, indices, data = pairs.kernel_matrix(work.pos, work.smoothing, work.source, work.is_real,
                                                    work.offsets, work.nbr, state.n, *self._kernel_args())
        del work
        matrix = csr_matrix((data, indices, indptr), shape=(state.n, state.n))
        matrix.sum_duplicates()   # a ghost's entry onto its source's (in place)
        return matrix

    # ------------------------------------------------------------------ neighbourhoods
    def _kernel_args(self):
        return self.dim, self.kind, self.support, self.shift, self.norm

    def _with_ghosts(self, state, velocity, reach):
        """Positions of the real particles followed by their ghosts, the ghosts' velocities (mirrored)
        and the source index of each (the real particle it is or mirrors).

        Keeps the ghosts' reflections (`_mirrored`), so vectors and tensors of the same evaluation
        are carried to the same ghosts without mirroring the particles again.
        """
        gpos, self._reflection, gsrc = walls.ghosts(self.domain, state.position, reach, self._walls)
        self._ghost_source = gsrc
        self.n_ghosts = len(gsrc)
        source = np.concatenate([np.arange(state.n), gsrc])
        ghost_velocity = self._ghost_vectors(velocity)
        if len(gsrc) == 0:
            return state.position, ghost_velocity, source
        return np.concatenate([state.position, gpos]), ghost_velocity, source

    def _ghost_vectors(self, vectors):
        """The ghosts' mirrors of (n, 2) vectors of the real particles (the last `_with_ghosts`' ghosts)."""
        return walls.reflect_vectors(self._reflection, vectors[self._ghost_source])

    def _mirrored(self, vectors):
        """(n, 2) vectors of the real particles followed by their ghosts' mirrors."""
        return np.concatenate([vectors, self._ghost_vectors(vectors)])

    def _ghost_reach(self, state, l_search) -> float:
        """Distance from the walls within which particles need mirrors.

        A ghost is needed when it lies within the support of a real particle or has one
        within its own, so the largest support among particles near the walls is enough
        (not the largest anywhere, which may sit far from every wall).
        """
        reach = self.support * float(np.max(l_search))
        near = self.domain.wall_distance(state.position) < reach
        return self.support * float(np.max(l_search[near])) if np.any(near) else 0.0

    def _neighbourhood(self, state, velocity) -> _Work:
        margin = LIST_GROWTH if self.variable else 1.0
        smoothing_length = state.arrays["smoothing_length"]
        l_search = margin * smoothing_length
        reach = self._ghost_reach(state, l_search)
        pos, ghost_velocity, source = self._with_ghosts(state, velocity, reach)
        # a typical l from every 8th particle: the grid's cell size needs no exact median (0.2 ms at 1e4)
        typical = float(np.median(l_search[::8])) if self.variable else float(l_search[0])
        # cells of half the typical support: a query visits less area beyond its disc than with whole ones
        grid = build_grid(pos, 0.5 * self.support * typical, self.dim)
        order = grid.order
        src = source[order]
        spos, svel, is_real, mass, nominal, bed, smoothing, l_cap, radius = in_grid_order(
            order, src, state.n, pos, velocity, ghost_velocity, state.volume, state.arrays["nominal"], state.bed,
            smoothing_length, margin, self.support)
        offsets, nbr = self._pair_list(state, spos, radius, is_real, src, grid)
        return _Work(order, src, is_real, spos, svel, mass, nominal, bed, smoothing, l_cap, offsets, nbr,
                     row_bands(grid, float(np.max(radius))))

    def _pair_list(self, state, spos, radius, is_real, src, grid):
        """The neighbour list of the real particles, in one pass sized by the last list's counts (with
        room for LIST_ROOM more, relative and absolute), else (first call, other particles, a count
        that grew past its room) by the two-pass count and fill."""
        args = (spos, radius, is_real, spos, radius, grid.cell_start, grid.ncx, grid.ncy, grid.xmin, grid.ymin,
                grid.cell_size)
        fits = False
        if self._list_counts is not None and len(self._list_counts) == state.n:
            room = np.where(is_real, (self._list_counts[src] * LIST_ROOM[0]).astype(np.int64) + LIST_ROOM[1], 0)
            offsets, nbr, fits = neighbour_list_within(*args, room)
        if fits:
            self.list_passes["one"] += 1
        else:
            offsets, nbr = neighbour_list(*args)
            self.list_passes["two"] += 1
        counts = np.empty(state.n, dtype=np.int64)
        counts[src[is_real]] = np.diff(offsets)[is_real]
        self._list_counts = counts
        return offsets, nbr

    def _density(self, state, work: _Work) -> int:
        """Summation depth of the real particles, then copied to their ghosts."""
        n_all = len(work.source)
        depth = np.empty(n_all)
        omega = np.ones(n_all)
        capped = pairs.density(work.pos, work.mass, work.nominal, work.smoothing, work.is_real, work.offsets, work.nbr,
                               *self._kernel_args(), self.variable, self.params.smoothing, work.l_cap,
                               depth, omega)
        owner = work.source[work.is_real]
        state.depth[owner] = depth[work.is_real]
        smoothing_length, nominal = state.arrays["smoothing_length"], state.arrays["nominal"]
        smoothing_length[owner] = work.smoothing[work.is_real]
        omega_real = np.empty(state.n)
        omega_real[owner] = omega[work.is_real]
        if self.buffers is not None:   # buffer particles carry their edge's boundary depth
            # only the particles inside need the list rebuilt when their l reached its cap
            at_cap = work.smoothing[work.is_real] >= work.l_cap[work.is_real]
            capped = int(np.sum(at_cap & state.fluid[owner]))
            idx, prescribed = self.buffers.prescribed_depth(state)
            state.depth[idx] = prescribed
            if self.variable:
                smoothing_length[idx] = self.params.smoothing * (nominal[idx] / prescribed) ** (1.0 / self.dim)
            # the grad-h factor of a lattice in the same state: the fluid's typical one
            omega_real[idx] = float(np.median(omega_real[state.fluid])) if self.variable else 1.0
        # ghosts carry the depth, smoothing length and grad-h factor of their source
        work.depth = state.depth[work.source]
        work.smoothing = smoothing_length[work.source]
        work.omega = omega_real[work.source]
        return capped

    def update_depth(self, state, velocity=None) -> _Work:
        """Depth by summation at the current positions (rebuilding the list while some l outgrows it)."""
        velocity = state.velocity if velocity is None else velocity
        for _ in range(20):
            work = self._neighbourhood(state, velocity)
            if self._density(state, work) == 0:
                return work
            self.list_rebuilds += 1
        return work

    # ------------------------------------------------------------------ the method
    def accelerations(self, state, velocity=None) -> np.ndarray:
        """Depth by summation at the current positions, then the momentum equation (SPEC §2).

        `velocity` is the velocity the viscosity sees (the predictor's, in Newmark).
        Updates state.depth and state.bed; returns the (N, 2) accelerations.
        """
        velocity = state.velocity if velocity is None else velocity
        state.bed[:] = self.bed_field(state.position)
        if self.buffers is not None:
            self.buffers.update_states(state, state.time)
        work = self.update_depth(state, velocity)
        self._last_work = (state.position.copy(), work)
        n_all = len(work.source)
        corr = np.ones(n_all)
        grad_corr = np.zeros((n_all, 2))
        if self.correction != pairs.NO_CORRECTION:
            corr, grad_corr = self._shepard(state, work)
        vel_grad = self._velocity_gradient(state, work) if self.reconstruct else _NO_GRADIENT
        acc = np.empty((n_all, 2))
        pairs.accelerations(work.pos, work.vel, work.mass, work.depth, work.smoothing, work.omega, work.bed,
                            corr, grad_corr, work.is_real, work.offsets, work.nbr, work.bands, *self._kernel_args(),
                            self.g, self.form, self.viscosity, self.params.alpha, self.params.beta,
                            self.params.eps, self.correction, self.moment_fix, self.reconstruct, vel_grad, acc,
                            self.params.viscosity_switch)
        out = np.empty((state.n, 2))
        to_real(acc, work.source, work.is_real, out)
        if self.dim == 1:
            out[:, 1] = 0.0
        if self.buffers is not None:
            out[~state.fluid] = 0.0   # buffer particles move with the boundary state
        return out

    def _velocity_gradient(self, state, work: _Work) -> np.ndarray:
        """(n_all, 2, 2) velocity gradients in sorted order; a ghost takes its source's, mirrored (R G R)."""
        n_all = len(work.source)
        grad = np.zeros((n_all, 2, 2))
        pairs.velocity_gradient(work.pos, work.vel, work.mass, work.depth, work.smoothing, work.is_real,
                                work.offsets, work.nbr, *self._kernel_args(), self.limit_gradient, grad)
        if self.n_ghosts == 0:
            return grad
        ghost = ~work.is_real
        real = np.empty((state.n, 2, 2))
        real[work.source[work.is_real]] = grad[work.is_real]
        reflection = self._reflection[work.order[ghost] - state.n]
        grad[ghost] = reflection @ real[work.source[ghost]] @ reflection
        return grad

    def _shepard(self, state, work: _Work):
        """Shepard factor and its gradient for real particles; ghosts take their source's, mirrored."""
        n_all = len(work.source)
        corr = np.ones(n_all)
        grad_corr = np.zeros((n_all, 2))
        pairs.shepard(work.pos, work.mass, work.depth, work.smoothing, work.is_real, work.offsets, work.nbr,
                      *self._kernel_args(), corr, grad_corr)
        owner = work.source[work.is_real]
        c_real = np.empty(state.n)
        gc_real = np.empty((state.n, 2))
        c_real[owner] = corr[work.is_real]
        gc_real[owner] = grad_corr[work.is_real]
        # mirror grad C like a velocity
        return c_real[work.source], np.ascontiguousarray(self._mirrored(gc_real)[work.order])

    def stable_dt(self, state, cfl: float) -> float:
        """dt = CFL min_i l_i / max_i (c_i + |u_i|): the CFL on the smoothing length (SPEC §4)."""
        signal = np.sqrt(self.g * state.depth) + np.linalg.norm(state.velocity, axis=1)
        return cfl * float(np.min(state.arrays["smoothing_length"])) / float(np.max(signal))

    def time_step_cause(self, state) -> str:
        """dt = CFL min l / max (c + |u|): the particle of the smallest smoothing length and the fastest one."""
        signal = np.sqrt(self.g * np.maximum(state.depth, 0.0)) + np.linalg.norm(state.velocity, axis=1)
        small = int(np.argmin(state.arrays["smoothing_length"]))
        fast = int(np.argmax(signal))
        return (f"smallest smoothing length {state.arrays['smoothing_length'][small]:.3g} m at "
                f"{describe_particle(state, small)}; fastest signal {signal[fast]:.3g} m/s at "
                f"{describe_particle(state, fast)}")

    def constrain(self, state, velocity) -> int:
        """Reflect back any particle that crossed a wall (a safety net behind the ghosts).

        Buffer particles beyond open edges are left alone and take their edge's velocity.
        """
        if self.buffers is None:
            n = self.domain.reflect_inside(state.position, velocity)
        else:
            fluid = np.nonzero(state.fluid)[0]
            pos, vel = state.position[fluid], velocity[fluid]
            n = self.domain.reflect_inside(pos, vel)
            if n:
                state.position[fluid], velocity[fluid] = pos, vel
            self.buffers.impose_velocity(state, velocity)
        self.wall_reflections += n
        return n

    def adapt(self, state) -> bool:
        """Particles in and out through the open edges (the time loop calls this after each step)."""
        if self.buffers is None:
            return False
        added = self.buffers.exchange(state, self.bed_field, state.time)
        if added is None:
            return False
        new = slice(state.n - added, None)
        state.arrays["nominal"][new] = state.volume[new] * self.lattice_sum   # the cell's water (fitted masses)
        state.arrays["smoothing_length"][new] = self.params.smoothing * (
            state.arrays["nominal"][new] / state.depth[new]) ** (1.0 / self.dim)
        return True

    def open_flow(self) -> dict | None:
        """Volumes that entered and left through the open edges so far."""
        return self.buffers.report() if self.buffers is not None else None

    def _sampling(self, state, points):
        """The neighbourhood of the current positions (the last evaluation's when the particles have not
        moved since) and, for each point, the particles whose support covers it (sorted order)."""
        last = self._last_work
        if last is None or last[0].shape != state.position.shape or not np.array_equal(last[0], state.position):
            work = self.update_depth(state)
        else:
            work = last[1]
        radius = self.support * work.smoothing
        grid = build_grid(work.pos, self.support * float(np.median(work.smoothing)), self.dim)
        order = grid.order
        pos = np.ascontiguousarray(work.pos[order])
        offsets, nbr = neighbour_list(points, np.zeros(len(points)), np.ones(len(points), dtype=np.bool_),
                                      pos, radius[order], grid.cell_start, grid.ncx, grid.ncy, grid.xmin,
                                      grid.ymin, grid.cell_size)
        return work, order, pos, offsets, nbr

    def sample_depth(self, state, points: np.ndarray) -> np.ndarray:
        """Depth at arbitrary points by Shepard interpolation of the particle depths (walls by ghosts)."""
        points = np.ascontiguousarray(points, dtype=float)
        work, order, pos, offsets, nbr = self._sampling(state, points)
        out = np.empty((len(points), 1))
        depth = work.depth[order]
        pairs.sample_values(points, pos, work.mass[order], depth, work.smoothing[order],
                            np.ascontiguousarray(depth[:, None]), offsets, nbr, *self._kernel_args(), out)
        return out[:, 0]

    def sample_velocity(self, state, points: np.ndarray) -> np.ndarray:
        """Velocity at arbitrary points, Shepard-interpolated like the depth (ghosts mirror it at walls)."""
        points = np.ascontiguousarray(points, dtype=float)
        work, order, pos, offsets, nbr = self._sampling(state, points)
        mirrored = self._mirrored(state.velocity)   # the ghosts of the last evaluation
        out = np.empty((len(points), 2))
        pairs.sample_values(points, pos, work.mass[order], work.depth[order], work.smoothing[order],
                            np.ascontiguousarray(mirrored[work.order][order]), offsets, nbr, *self._kernel_args(), out)
        return out

    def settings(self) -> dict:
        return {**super().settings(), "momentum": self.momentum}   # "auto" resolved

    def describe(self) -> str:
        p = self.params
        return (f"{p.kernel}, l = {p.smoothing:g} x spacing ({p.smoothing_length}), {p.viscosity} viscosity "
                f"(alpha {p.alpha:g}), correction {p.correction}, momentum {self.momentum}")

    def diagnostics(self) -> dict:
        return {"momentum_form": self.momentum, "lattice_sum": float(self.lattice_sum),
                "ghost_particles": int(self.n_ghosts),
                "neighbour_list_rebuilds": int(self.list_rebuilds),
                "neighbour_lists_two_pass": int(self.list_passes["two"]),
                "wall_reflections": int(self.wall_reflections)}
