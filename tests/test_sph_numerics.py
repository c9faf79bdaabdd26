"""The compiled SPH loops against brute-force NumPy sums, and the conservation they promise."""
import numpy as np
import pytest

import sph_reference as ref
from shallowsim import fields
from shallowsim.geometry import Domain
from shallowsim.sph import pairs
from shallowsim.sph.parameters import SPHParameters
from shallowsim.sph.solver import SPHSolver
from shallowsim.state import ParticleState


def jittered_state(dim, n_side=14, spacing=1.0, seed=3, bed=None, velocity=0.3, lo=0.0):
    rng = np.random.default_rng(seed)
    if dim == 1:
        x = lo + (np.arange(n_side * 4) + 0.5) * spacing
        pos = np.column_stack([x + rng.uniform(-0.2, 0.2, len(x)) * spacing, np.zeros(len(x))])
        domain = Domain.interval(lo, lo + len(x) * spacing)
    else:
        xs = lo + (np.arange(n_side) + 0.5) * spacing
        px, py = np.meshgrid(xs, xs)
        pos = np.column_stack([px.ravel(), py.ravel()]) + rng.uniform(-0.2, 0.2, (n_side ** 2, 2)) * spacing
        side = lo + n_side * spacing
        domain = Domain(2, np.array([[lo, lo], [side, lo], [side, side], [lo, side]]))
    n = len(pos)
    depth = 2.0 + 0.5 * np.sin(0.3 * pos[:, 0]) + (0.3 * np.cos(0.4 * pos[:, 1]) if dim == 2 else 0)
    vel = velocity * rng.standard_normal((n, 2))
    if dim == 1:
        vel[:, 1] = 0
    state = ParticleState(dim, np.ascontiguousarray(pos), vel, depth * spacing ** dim, depth.copy(),
                          np.zeros(n), np.arange(n))
    return state, domain, (bed or fields.Constant(0.0))


def build(dim, params, bed=None, **kw):
    """A solver on the jittered state with the plain cell volumes (fitted masses would make l uniform here)."""
    params.initial_mass = "area"
    state, domain, bed = jittered_state(dim, bed=bed, **kw)
    solver = SPHSolver(params, domain, bed, 9.81, 1.0)
    solver.initialise(state)
    return state, solver


KERNELS = ["gaussian", "gaussian_truncated", "cubic_spline", "wendland_c2", "wendland_c4"]


@pytest.mark.parametrize("dim", [1, 2])
@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("smoothing_length", ["fixed", "variable"])
def test_density_matches_numpy(dim, kernel, smoothing_length):
    if kernel == "gaussian_truncated" and smoothing_length == "variable":
        pytest.skip("a kernel with a jump at its cut-off has no well-defined variable l (rejected by case.py)")
    params = SPHParameters(kernel=kernel, smoothing=1.5, smoothing_length=smoothing_length)
    state, solver = build(dim, params)
    work = solver.update_depth(state)
    expected = ref.density(work.pos, work.mass, work.smoothing, work.is_real, kernel, dim)
    np.testing.assert_allclose(work.depth[work.is_real], expected, rtol=1e-10)
    if smoothing_length == "variable":  # l solves l = ratio (m / h)^(1/dim)
        l_target = 1.5 * (work.nominal / work.depth) ** (1 / dim)
        np.testing.assert_allclose(work.smoothing[work.is_real], l_target[work.is_real], rtol=1e-6)
        assert np.ptp(work.smoothing[work.is_real]) > 0.05  # really variable on this layout


def bump_neighbourhood(dim, params):
    """A solver's neighbourhood on the jittered state over a bump, with its Shepard factors when corrected."""
    bed = fields.Bump(np.array([7.0, 7.0]) if dim == 2 else np.array([20.0]), 0.3, 5.0)
    state, solver = build(dim, params, bed=bed)
    state.bed = bed(state.position)
    work = solver.update_depth(state)
    n_all = len(work.source)
    corr, grad_corr = np.ones(n_all), np.zeros((n_all, 2))
    if params.correction != "none":
        corr, grad_corr = solver._shepard(state, work)
    return state, solver, work, corr, grad_corr


CASES = [(form, visc, corr, fix) for form in ("conservative", "balanced", "source")
         for visc in ("riemann", "monaghan") for corr in ("none", "partial", "full")
         for fix in ((False, True) if form != "source" else (False,))]


@pytest.mark.parametrize("form,viscosity,correction,moment_fix", CASES)
@pytest.mark.parametrize("dim", [1, 2])
def test_accelerations_match_numpy(form, viscosity, correction, moment_fix, dim):
    kernel = "wendland_c2" if dim == 2 else "gaussian"
    params = SPHParameters(kernel=kernel, smoothing=1.4, smoothing_length="variable", viscosity=viscosity,
                           alpha=0.8, beta=0.5, correction=correction, momentum=form)
    state, solver, work, corr, grad_corr = bump_neighbourhood(dim, params)
    n_all = len(work.source)
    if correction != "none":
        c_ref, gc_ref = ref.shepard(work.pos, work.mass, work.depth, work.smoothing, work.is_real, kernel, dim)
        np.testing.assert_allclose(corr[work.is_real], c_ref, rtol=1e-10)
        np.testing.assert_allclose(grad_corr[work.is_real], gc_ref, rtol=1e-8, atol=1e-12)
    acc = np.zeros((n_all, 2))
    pairs.accelerations(work.pos, work.vel, work.mass, work.depth, work.smoothing, work.omega, work.bed,
                        corr, grad_corr, work.is_real, work.offsets, work.nbr, work.bands, *solver._kernel_args(),
                        9.81, solver.form, solver.viscosity, 0.8, 0.5, params.eps, solver.correction, moment_fix,
                        False, np.zeros((1, 2, 2)), acc)
    expected = ref.accelerations(work.pos, work.vel, work.mass, work.depth, work.smoothing, work.omega,
                                 work.bed, corr, grad_corr, work.is_real, kind=kernel, dim=dim, g=9.81,
                                 form=form, viscosity=viscosity, alpha=0.8, beta=0.5, eps=params.eps,
                                 correction=correction, moment_fix=moment_fix)
    scale = np.max(np.abs(expected))
    assert scale > 0.1
    np.testing.assert_allclose(acc[work.is_real], expected, rtol=1e-8, atol=1e-10 * scale)


@pytest.mark.parametrize("dim,form,viscosity,correction,moment_fix,reconstruct,switch", [
    (1, "conservative", "monaghan", "none", False, False, 0.0),     # the defaults on a flat bed
    (2, "conservative", "monaghan", "none", False, False, 0.0),
    (2, "balanced", "monaghan", "none", True, False, 0.0),         # the defaults on a bed
    (2, "conservative", "riemann", "full", False, True, 0.05),     # MUSCL, correction and switch
])
def test_specialised_pair_loop_is_the_generic_one(dim, form, viscosity, correction, moment_fix, reconstruct,
                                                   switch):
    """The pair loop compiled with the configuration as constants gives the generic loop's answer to the
    last bit (the same operations; only branches fold), which the brute-force tests above check."""
    params = SPHParameters(kernel="wendland_c4", smoothing=1.8, viscosity=viscosity, alpha=0.8, beta=0.5,
                           correction=correction, momentum=form, reconstruction="muscl" if reconstruct else "none")
    state, solver, work, corr, grad_corr = bump_neighbourhood(dim, params)
    n_all = len(work.source)
    vel_grad = solver._velocity_gradient(state, work) if reconstruct else np.zeros((1, 2, 2))
    out = {}
    for specialise in (False, True):
        acc = np.zeros((n_all, 2))
        pairs.accelerations(work.pos, work.vel, work.mass, work.depth, work.smoothing, work.omega, work.bed,
                            corr, grad_corr, work.is_real, work.offsets, work.nbr, work.bands,
                            *solver._kernel_args(), 9.81, solver.form, solver.viscosity, 0.8, 0.5, params.eps,
                            solver.correction, moment_fix, reconstruct, vel_grad, acc, switch,
                            specialise=specialise)
        out[specialise] = acc[work.is_real]
    assert np.max(np.abs(out[False])) > 0.1
    np.testing.assert_array_equal(out[True], out[False])


@pytest.mark.parametrize("viscosity", ["riemann", "monaghan"])
@pytest.mark.parametrize("dim", [1, 2])
def test_viscosity_switch_matches_numpy(viscosity, dim):
    """sph.viscosity_switch: each pair's viscosity scaled by min(1, relative depth jump / switch), as the
    brute-force sum does; the switch really changes the result on this layout (a broken factor shows)."""
    kernel = "wendland_c2" if dim == 2 else "gaussian"
    params = SPHParameters(kernel=kernel, smoothing=1.4, viscosity=viscosity, alpha=0.8, beta=0.5,
                           momentum="conservative", viscosity_switch=0.05)
    state, solver = build(dim, params, velocity=1.0)
    work = solver.update_depth(state)
    n_all = len(work.source)
    out = {}
    for switch in (0.0, 0.05):
        acc = np.zeros((n_all, 2))
        pairs.accelerations(work.pos, work.vel, work.mass, work.depth, work.smoothing, work.omega, work.bed,
                            np.ones(n_all), np.zeros((n_all, 2)), work.is_real, work.offsets, work.nbr, work.bands,
                            *solver._kernel_args(), 9.81, solver.form, solver.viscosity, 0.8, 0.5, params.eps,
                            solver.correction, False, False, np.zeros((1, 2, 2)), acc, switch)
        expected = ref.accelerations(work.pos, work.vel, work.mass, work.depth, work.smoothing, work.omega,
                                     work.bed, np.ones(n_all), np.zeros((n_all, 2)), work.is_real, kind=kernel,
                                     dim=dim, g=9.81, form="conservative", viscosity=viscosity, alpha=0.8,
                                     beta=0.5, eps=params.eps, correction="none", jump_switch=switch)
        scale = np.max(np.abs(expected))
        np.testing.assert_allclose(acc[work.is_real], expected, rtol=1e-8, atol=1e-10 * scale)
        out[switch] = acc[work.is_real]
    assert np.max(np.abs(out[0.05] - out[0.0])) > 1e-3 * np.max(np.abs(out[0.0]))
    # the solver passes the option through
    np.testing.assert_allclose(solver.accelerations(state), _real_order(out[0.05], work), rtol=1e-10, atol=1e-12)


def _real_order(acc_sorted_real, work):
    """Accelerations of the real particles in sorted order, back in state order."""
    out = np.empty_like(acc_sorted_real)
    out[work.source[work.is_real]] = acc_sorted_real
    return out


@pytest.mark.parametrize("smoothing_length", ["fixed", "variable"])
@pytest.mark.parametrize("viscosity", ["riemann", "monaghan"])
def test_conservative_form_conserves_momentum(smoothing_length, viscosity):
    """sum_i m_i a_i = 0 pair by pair: no walls in reach, so only internal forces act."""
    params = SPHParameters(smoothing_length=smoothing_length, viscosity=viscosity, momentum="conservative")
    state, domain, bed = jittered_state(2, lo=0.0)
    far = Domain(2, np.array([[-100.0, -100], [100, -100], [100, 100], [-100, 100]]))
    solver = SPHSolver(params, far, bed, 9.81, 1.0)
    solver.initialise(state)
    acc = solver.accelerations(state)
    assert solver.n_ghosts == 0
    force = state.volume[:, None] * acc
    total = np.abs(force.sum(axis=0))
    assert np.all(total <= 1e-12 * np.abs(force).sum(axis=0))
    # the source's form is not antisymmetric: the same test finds a net force
    src = SPHSolver(SPHParameters(momentum="source", smoothing_length="fixed", kernel="gaussian_truncated"),
                    far, bed, 9.81, 1.0)
    src.initialise(state)
    f_src = state.volume[:, None] * src.accelerations(state)
    assert np.abs(f_src.sum(axis=0)).max() > 1e-6 * np.abs(f_src).sum(axis=0).max()


def test_sample_depth_reproduces_uniform_depth_and_particles():
    params = SPHParameters()
    state, domain, bed = jittered_state(2)
    state.depth[:] = 1.5
    state.volume[:] = 1.5  # spacing 1: volume = depth x 1 m^2
    solver = SPHSolver(params, domain, bed, 9.81, 1.0)
    solver.initialise(state)
    pts = np.random.default_rng(0).uniform(0.0, 14.0, (200, 2))
    h = solver.sample_depth(state, pts)
    # Shepard interpolation of the particle depths: within their range everywhere, walls included
    assert np.all(h >= state.depth.min() - 1e-12) and np.all(h <= state.depth.max() + 1e-12)
    assert np.all(solver.sample_depth(state, np.array([[500.0, 500.0]])) == 0.0)  # no particle reaches


@pytest.mark.parametrize("dim", [1, 2])
def test_moment_correction_gives_the_exact_gradient_at_a_free_edge(dim):
    """A patch of particles with free edges (no wall in reach: the edge of a dry front) and a free
    surface eta = 5 + a.x: with sph.moment_correction the balanced form's acceleration is -g a at every
    particle, edges and corners included; without it the edge particles feel about half of it (their
    kernel sum is one-sided), which is what let fronts run up a beach too high."""
    a = np.array([0.02, -0.01]) if dim == 2 else np.array([0.02, 0.0])
    state, _, _ = jittered_state(dim, n_side=8, velocity=0.0)
    far = Domain.interval(-1e4, 1e4) if dim == 1 else Domain(2, np.array([[-1e4, -1e4], [1e4, -1e4], [1e4, 1e4],
                                                                           [-1e4, 1e4]]))
    out = {}
    for fix in (True, False):
        params = SPHParameters(momentum="balanced", moment_correction=fix)
        solver = SPHSolver(params, far, fields.Constant(0.0), 9.81, 1.0)
        solver.initialise(state)
        work = solver.update_depth(state)
        assert solver.n_ghosts == 0
        bed = 5.0 + work.pos @ a - work.depth            # eta_i = 5 + a.x_i exactly
        n_all = len(work.source)
        acc = np.zeros((n_all, 2))
        pairs.accelerations(work.pos, work.vel, work.mass, work.depth, work.smoothing, work.omega, bed,
                            np.ones(n_all), np.zeros((n_all, 2)), work.is_real, work.offsets, work.nbr, work.bands,
                            *solver._kernel_args(), 9.81, solver.form, solver.viscosity, 1.0, 0.0, params.eps,
                            solver.correction, fix, False, np.zeros((1, 2, 2)), acc)
        out[fix] = acc[work.is_real]
    exact = -9.81 * a
    np.testing.assert_allclose(out[True], np.tile(exact, (len(out[True]), 1)), rtol=0, atol=1e-12)
    edge_error = np.max(np.linalg.norm(out[False] - exact, axis=1)) / np.linalg.norm(exact)
    assert edge_error > 0.3                               # measured 0.55 (1D), 0.73 (2D) at the edges


# --------------------------------------------------------------------------- neighbour lists
def test_neighbour_lists_hold_exactly_the_pairs_within_either_radius():
    """The bucket-grid list against all pairs: j is a neighbour of query i iff |x_i - x_j| < max(R_i, R_j),
    on scattered points with radii varying fourfold and inactive queries. The one-pass list sized by
    known counts (with room) is the two-pass list entry for entry; a query with less room than it
    needs makes it report that it does not fit."""
    from shallowsim.sph.neighbours import build_grid, neighbour_list, neighbour_list_within
    rng = np.random.default_rng(11)
    n = 1500
    pos = rng.uniform(0.0, 40.0, (n, 2)) * [1.0, 0.5]
    radius = rng.uniform(0.8, 3.2, n)
    grid = build_grid(pos, 1.2, 2)
    spos, srad = np.ascontiguousarray(pos[grid.order]), radius[grid.order]
    active = rng.random(n) < 0.8
    args = (spos, srad, active, spos, srad, grid.cell_start, grid.ncx, grid.ncy, grid.xmin, grid.ymin,
            grid.cell_size)
    offsets, nbr = neighbour_list(*args)
    dist = np.linalg.norm(spos[:, None, :] - spos[None, :, :], axis=2)
    within = dist < np.maximum(srad[:, None], srad[None, :])
    for i in range(n):
        found = np.sort(nbr[offsets[i]:offsets[i + 1]])
        expected = np.flatnonzero(within[i]) if active[i] else np.empty(0, dtype=np.int64)
        np.testing.assert_array_equal(found, expected)
    counts = np.diff(offsets)
    assert counts[active].min() > 1 and counts.max() > 2 * np.median(counts[active])   # really varied
    o1, n1, fits = neighbour_list_within(*args, counts + 3)
    assert fits
    np.testing.assert_array_equal(o1, offsets)
    np.testing.assert_array_equal(n1, nbr)
    short = counts + 3
    short[np.argmax(counts)] -= 4                                   # one query one entry short
    assert not neighbour_list_within(*args, short)[2]


def test_solver_lists_in_one_pass_after_the_first_and_agree():
    """Over a run the solver builds its list in one pass (sized by the last counts) after the first, and
    the depth it sums from it is the two-pass list's."""
    state, solver = build(2, SPHParameters(kernel="wendland_c4", smoothing_length="variable"))
    solver.update_depth(state)
    assert solver.list_passes["two"] == 1 and solver.list_passes["one"] >= 1
    one = solver.list_passes["one"]
    state.position[:] += 0.05 * state.velocity
    smoothing = state.arrays["smoothing_length"].copy()            # the list's radii follow them
    work = solver.update_depth(state)
    depth_one = state.depth.copy()
    assert solver.list_passes == {"one": one + 1, "two": 1}
    state.arrays["smoothing_length"][:] = smoothing
    solver._list_counts = None                                      # forces the two-pass list
    work_two = solver.update_depth(state)
    assert solver.list_passes == {"one": one + 1, "two": 2}
    np.testing.assert_array_equal(work.offsets, work_two.offsets)
    np.testing.assert_array_equal(work.nbr, work_two.nbr)
    np.testing.assert_allclose(state.depth, depth_one, rtol=1e-14)


def test_pinned_rows_solve_as_the_free_subsystem():
    """The mass fit pins its fixed particles' rows to identity in place: the whole system's solution is
    the free subsystem's (with the fixed values moved to the right-hand side), by LU and by BiCGSTAB."""
    from scipy.sparse import random as sparse_random, identity
    from shallowsim.sph import solver as sph_solver
    rng = np.random.default_rng(5)
    n = 300
    matrix = (sparse_random(n, n, density=0.03, random_state=7) + 4.0 * identity(n)).tocsr()
    matrix.sum_duplicates()
    fixed = rng.random(n) < 0.2
    free = ~fixed
    natural = rng.uniform(1.0, 2.0, n)
    seeded = rng.uniform(1.0, 2.0, n)
    sub = matrix[free]
    expected = np.linalg.solve(sub[:, free].toarray(), seeded[free] - sub[:, fixed] @ natural[fixed])
    sph_solver.pin_rows(matrix, np.flatnonzero(fixed))
    assert np.all(matrix[fixed].toarray() == np.eye(n)[fixed])
    for limit in (10 * n, 0):   # LU, then BiCGSTAB
        old, sph_solver.DIRECT_LIMIT = sph_solver.DIRECT_LIMIT, limit
        try:
            x = sph_solver.solve_near(matrix, np.where(free, seeded, natural), natural)
        finally:
            sph_solver.DIRECT_LIMIT = old
        np.testing.assert_allclose(x[free], expected, rtol=1e-10)
        np.testing.assert_allclose(x[fixed], natural[fixed], rtol=1e-10)
