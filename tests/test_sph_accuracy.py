"""SPH accuracy: fitted masses (no lattice bias), graded seeding at a dam (the contact), the
MUSCL-type reconstructed viscosity; each against an analytic reference."""
import math

import numpy as np
import pytest

from conftest import run_case
from shallowsim import catalog, fields, reference
from shallowsim.analysis import reference_errors
from shallowsim.case import load_case
from shallowsim.geometry import Domain
from shallowsim.lattice import graded_edges
from shallowsim.method import method_spec
from shallowsim.sph.parameters import SPHParameters
from shallowsim.sph.solver import SPHSolver
from shallowsim.state import ParticleState

ACCURATE = ("sph.initial_mass=fit", "sph.seeding=graded")


# --------------------------------------------------------------------------- helpers
def plateau(case, prep):
    """Particle depths between the rarefaction tail and the shock (10 % of the plateau off each end),
    and Stoker's h_m there."""
    p = case.reference.params
    t = prep.state.time
    sol = reference.stoker(np.zeros(1), t, p["upstream"], p["downstream"], p["position"], case.g)
    tail, shock = p["position"] + sol.tail_speed * t, p["position"] + sol.front_speed * t
    margin = 0.1 * (shock - tail)
    x = prep.state.position[:, 0]
    inside = (x > tail + margin) & (x < shock - margin)
    return prep.state.depth[inside], sol.middle_depth


def dambreak_1d(*overrides):
    case, prep, result, initial_volume = run_case("dambreak_1d_sph", ["time.output_interval=30", *overrides])
    assert result.status == "completed", result.message
    assert prep.state.total_volume == pytest.approx(initial_volume, rel=1e-12)
    return case, prep


def seeded(name, *overrides):
    """(case, state, solver, seeded depth) of a case's initial state under SPH, seeded and initialised."""
    case = load_case(str(catalog.resolve(name)), list(overrides), "sph")
    solver = method_spec(case.method).build(case)
    state = solver.seed(case)
    initial_depth = state.depth.copy()
    solver.initialise(state)
    return case, state, solver, initial_depth


# --------------------------------------------------------------------------- 1. no lattice bias
def _small(name, count=1500):
    """The override that seeds about `count` particles (the case gives a spacing or a count)."""
    case = load_case(str(catalog.resolve(name)), [], "sph")
    if case.particles.count_requested:
        return [f"particles.count={count}"]
    spacing = case.domain.area / count if case.dim == 1 else math.sqrt(case.domain.area / count)
    return [f"particles.spacing={spacing:.6g}"]


def _layouts(name):
    dim = load_case(str(catalog.resolve(name)), [], "sph").dim
    return ["square"] if dim == 1 else ["square", "hex", "polar"]


QUICK = {("dambreak_1d_sph", "square"), ("stagnation", "square"), ("cylindrical", "polar"),
         ("channel_contraction_sudden", "square"), ("dambreak_channel", "hex"), ("bump_shock", "square")}
BUNDLED = [pytest.param(name, layout, marks=() if (name, layout) in QUICK else pytest.mark.slow)
           for name, _ in catalog.bundled() for layout in _layouts(name)]


@pytest.mark.parametrize("name, layout", BUNDLED)
def test_summed_depth_is_the_initial_depth_on_every_bundled_case(name, layout):
    """With sph.initial_mass: fit the seeded state's summed depth is the case's initial depth to 1e-6
    (measured <= 1e-11) at every particle whose support spans no jump of the free surface, no cliff of
    water over dry land and no open edge's buffer (there no positive masses match; on a sloping
    shoreline, thacker_planar at 1500 particles, that is 40 % of them). Plain cell volumes sum 0.034 %
    (1D) to 0.09 % (2D) high with the default Wendland C4 (C2: 0.17 % to 0.42 %), more on clipped cells."""
    overrides = [*_small(name), f"particles.layout={layout}", *ACCURATE]
    case, state, solver, initial = seeded(name, *overrides)
    seeded_n = len(initial)   # buffer particles beyond open edges are appended by initialise
    exact = solver.fit_exact[:seeded_n]
    expected = case.initial.depth_at(state.position[:seeded_n], case.bed)
    assert np.array_equal(expected, initial)
    assert np.max(np.abs(state.depth[:seeded_n][exact] / expected[exact] - 1.0)) <= 1e-6
    assert np.mean(exact) >= (0.5 if name.startswith("thacker") else 0.8)
    assert np.all(state.volume > 0)
    plain = seeded(name, *overrides, "sph.initial_mass=area")[1]
    assert np.max(np.abs(plain.depth[:seeded_n][exact] / expected[exact] - 1.0)) > 2e-4


def test_lake_at_rest_over_the_stagnation_bed_with_fitted_masses():
    """Fitted masses over the kinked bed: 100 s at rest to round-off, volume to round-off."""
    case, prep, result, initial_volume = run_case("stagnation", ["domain.interval=[0,1500]", "time.end=100",
                                                                 *ACCURATE])
    assert result.status == "completed"
    assert np.max(prep.state.speed) <= 1e-10
    assert np.max(np.abs(prep.state.free_surface - 21.0)) <= 1e-10
    assert prep.state.total_volume == pytest.approx(initial_volume, rel=1e-13)


# --------------------------------------------------------------------------- 2. the contact
@pytest.mark.parametrize("spacing", [1.0, 2.14])   # 2.14: the jump inside a sample of the grading
def test_graded_edges_meet_equal_masses_at_a_dam_and_grow_back_slowly(spacing):
    """10 m / 1 m dam at x = 500 on [0, 1000]: the masses h0 x cell width meet equal at the dam, no cell
    straddles it, masses grow by at most 1 + growth per cell into the deep side, the shallow side and
    the far deep side keep the lattice spacing."""
    def depth(s):
        return np.where(np.asarray(s) < 500.0, 10.0, 1.0)

    growth = 0.05
    edges = graded_edges(depth, depth, 0.0, 1000.0, spacing, 1, growth)
    assert edges[0] == 0.0 and edges[-1] == 1000.0 and np.all(np.diff(edges) > 0)
    assert np.min(np.abs(edges - 500.0)) < 1e-9                      # an edge on the dam
    width = np.diff(edges)
    mid = 0.5 * (edges[1:] + edges[:-1])
    mass = depth(mid) * width
    at = np.searchsorted(mid, 500.0)
    assert mass[at - 1] == pytest.approx(mass[at], rel=0.02)         # equal masses meet (lattice: 10 : 1)
    ratio = mass[1:] / mass[:-1]
    assert np.all(np.maximum(ratio, 1.0 / ratio) <= 1.0 + growth + 0.02)
    shallow = 500.0 / round(500.0 / spacing)
    assert np.allclose(width[mid > 500.0], shallow, rtol=1e-6)       # shallow side untouched
    assert np.allclose(width[mid < 300.0], width[0], rtol=0.02)      # deep side back on the lattice
    assert np.min(width) == pytest.approx(0.1 * shallow, rel=0.05)   # refined 10x at the dam


def test_graded_seeding_keeps_the_plateau_and_converges():
    """Stoker's plateau behind the 10 m / 1 m dam break at t = 30 s: within 2 % of h_m everywhere and its
    L-infinity error falling from spacing 4 to 2. On the plain lattice (10 : 1 masses at the dam) the
    contact leaves a hole of 24 % that refining does not fill."""
    errors = []
    for spacing in (4.0, 2.0):
        case, prep = dambreak_1d(f"particles.spacing={spacing}", *ACCURATE)
        h, h_m = plateau(case, prep)
        assert np.min(h) >= 0.98 * h_m and np.max(h) <= 1.02 * h_m
        errors.append(np.max(np.abs(h - h_m)))
    assert errors[1] < 0.8 * errors[0]
    case, prep = dambreak_1d("particles.spacing=4", "sph.seeding=lattice", "sph.initial_mass=area")
    h, h_m = plateau(case, prep)
    assert np.min(h) < 0.8 * h_m                                     # measured 3.0 m in 3.96 m


@pytest.mark.slow
def test_contact_and_e1_at_1000_particles():
    """The bundled case (1000 particles): plateau within 2 % (measured 0.4 %), E1 <= 0.0046 (the plain
    lattice's figure; measured 0.0018)."""
    case, prep = dambreak_1d(*ACCURATE)
    h, h_m = plateau(case, prep)
    assert np.min(h) >= 0.98 * h_m and np.max(h) <= 1.02 * h_m
    assert reference_errors(case, prep.method, prep.state)["E1_axis"] <= 0.0046


# --------------------------------------------------------------------------- 3. reconstructed viscosity
def _jittered(dim, seed=4, n_side=14):
    rng = np.random.default_rng(seed)
    if dim == 1:
        x = (np.arange(60) + 0.5) + rng.uniform(-0.2, 0.2, 60)
        pos = np.column_stack([x, np.zeros(60)])
        domain = Domain.interval(0.0, 60.0)
    else:
        xs = np.arange(n_side) + 0.5
        px, py = np.meshgrid(xs, xs)
        pos = np.column_stack([px.ravel(), py.ravel()]) + rng.uniform(-0.2, 0.2, (n_side * n_side, 2))
        domain = Domain(2, np.array([[0.0, 0.0], [n_side, 0.0], [n_side, n_side], [0.0, n_side]]))
    n = len(pos)
    state = ParticleState(dim, np.ascontiguousarray(pos), np.zeros((n, 2)), np.full(n, 1.5), np.full(n, 1.5),
                          np.zeros(n), np.arange(n))
    return state, domain


@pytest.mark.parametrize("dim", [1, 2])
def test_velocity_gradient_is_exact_for_a_linear_field(dim):
    """G_i = S_i M_i^-1 reproduces a linear velocity field's gradient on a jittered layout (away from the
    walls, where the mirrored field is not linear)."""
    state, domain = _jittered(dim)
    solver = SPHSolver(SPHParameters(initial_mass="area", reconstruction="muscl"), domain, fields.Constant(0.0), 9.81, 1.0)
    solver.initialise(state)
    grad = np.array([[0.03, -0.02], [0.01, 0.04]]) if dim == 2 else np.array([[0.03, 0.0], [0.0, 0.0]])
    upper = 56.0 if dim == 1 else 10.0
    far = np.all((state.position[:, :dim] > 4.0) & (state.position[:, :dim] < upper), axis=1)
    state.velocity = np.ascontiguousarray((state.position - 7.0) @ grad.T)
    work = solver.update_depth(state)
    result = solver._velocity_gradient(state, work)
    real = work.is_real
    inside = far[work.source[real]]
    np.testing.assert_allclose(result[real][inside], np.tile(grad, (inside.sum(), 1, 1)), atol=1e-12)


@pytest.mark.parametrize("viscosity", ["riemann", "monaghan"])
def test_reconstructed_viscosity_leaves_linear_flow_alone_and_damps_a_step(viscosity):
    """Uniform depth in a linear compression u = -a (x - x0): reconstructed (MUSCL), the jump between two
    particles is what their gradients explain, so no viscous force (to round-off); plain, the viscosity
    decelerates. At a velocity step it still damps, with the plain one's sign, but less (measured 2/3:
    the kernel-averaged gradients at the step are not zero, so minmod removes part of the jump)."""
    state, domain = _jittered(1)
    far = Domain.interval(-1e4, 1e4)
    out = {}
    for recon in ("none", "muscl"):
        params = SPHParameters(initial_mass="area", viscosity=viscosity, reconstruction=recon, momentum="conservative")
        solver = SPHSolver(params, far, fields.Constant(0.0), 9.81, 1.0)
        s = ParticleState(1, state.position.copy(), np.zeros((state.n, 2)), state.volume.copy(), state.depth.copy(),
                          np.zeros(state.n), np.arange(state.n))
        solver.initialise(s)
        inviscid = solver.accelerations(s).copy()
        s.velocity[:, 0] = -0.1 * (s.position[:, 0] - 30.0)
        linear = solver.accelerations(s) - inviscid
        s.velocity[:, 0] = np.where(s.position[:, 0] < 30.0, 0.5, 0.0)
        step = solver.accelerations(s) - inviscid
        out[recon] = linear[:, 0], step[:, 0]
    interior = (state.position[:, 0] > 6.0) & (state.position[:, 0] < 54.0)
    assert np.max(np.abs(out["muscl"][0][interior])) <= 1e-12
    assert np.max(np.abs(out["none"][0][interior])) > 1e-3
    at_step = np.abs(state.position[:, 0] - 30.0) < 1.0
    ratio = out["muscl"][1][at_step] / out["none"][1][at_step]
    assert np.all((ratio > 0.5) & (ratio < 0.8))
    assert np.max(np.abs(out["none"][1][at_step])) > 1e-2


# --------------------------------------------------------------------------- 4. the channel dam break
MUSCL_RECIPE = ("sph.reconstruction=muscl", "sph.viscosity=riemann", "sph.alpha=0.4")   # on the default Wendland C4


def _channel(count, *overrides):
    case, prep, result, initial_volume = run_case("dambreak_channel", [
        "initial.depth.ramp=0", f"particles.count={count}", "time.output_interval=30", *overrides], method="sph")
    assert result.status == "completed", result.message
    assert prep.state.total_volume == pytest.approx(initial_volume, rel=1e-12)
    return reference_errors(case, prep.method, prep.state)


@pytest.mark.slow
@pytest.mark.parametrize("extra, e1_max", [(ACCURATE, 0.028), (ACCURATE + MUSCL_RECIPE, 0.024)])
def test_channel_dam_break_at_10k_particles(extra, e1_max):
    """Channel 1 m / 0.25 m against Stoker at 10k particles: the defaults (fit + graded, Wendland C4)
    measured E1 0.0262 (plain lattice 0.040), with the MUSCL recipe 0.0232; no new wiggles (TV_axis
    within 1.1 x exact)."""
    errors = _channel(10000, *extra)
    assert errors["E1_axis"] <= e1_max
    assert errors["TV_axis"] <= 1.1 * errors["TV_reference"]


# --------------------------------------------------------------------------- 5. the cylindrical dam break
def test_viscosity_switch_sharpens_the_cylinder_front():
    """The 1.0 m / 0.95 m column (r0 = 5 m, t = 5 s, polar layout) at ~2500 particles against the radial
    reference: with sph.viscosity_switch 0.02 the peer's perturbation L1 measured 0.985, the full viscosity
    1.071 (the 1 % front was smeared by it; at 10k particles 0.627 against 0.715). Volume exact."""
    case, prep, result, initial_volume = run_case("cylindrical", [
        "particles.count=2500", "time.output_interval=5", "sph.viscosity_switch=0.02"], method="sph")
    assert result.status == "completed", result.message
    assert prep.state.total_volume == pytest.approx(initial_volume, rel=1e-12)
    assert reference_errors(case, prep.method, prep.state)["perturbation_L1"] <= 1.03
