"""Wet–dry fronts with SPH: dam breaks onto a dry bed (Ritter), run-up on a beach, a lake with a dry shoreline.

Dry cells get no particle, so a front is simply the last particle: every particle carries its fixed
volume, and its summed depth stays positive. The front is defined here as the farthest particle.

Why SPH fronts lag Ritter's tip x0 + 2 c_L t: the last particle carries the volume h_L dx of the
cell it was seeded in, and in Ritter's fan, where 3 sqrt(g h) = (x_f - x) / t, the water within
d of the tip holds d³ / (27 g t²). The material the last particle stands for (half its volume
ahead of it) therefore sits d_half = (27 g t² h_L dx / 2)^(1/3) behind the tip: a lag that falls
only as dx^(1/3) (0.79 per halving). The tests check that the SPH front is where that material
is in the exact solution (to a few % of the travel), which a wrong front speed would fail, and
that the lag shrinks at the predicted rate.
"""
import math

import numpy as np
import pytest

from shallowsim import simulation
from shallowsim.analysis import reference_errors
from shallowsim.case import load_case
from shallowsim.integrate import run_loop

G = 9.81


def material_lag(t, h_left, dx, g=G):
    """Distance behind a Ritter tip of the material point with h_left dx / 2 of water ahead of it."""
    return (27.0 * g * t * t * h_left * dx / 2.0) ** (1.0 / 3.0)


def run_case(name, overrides=(), on_output=None):
    case = load_case(name, list(overrides))
    prepared = simulation.prepare(case)
    seeded = prepared.state.position.copy(), prepared.state.volume.copy()
    result = run_loop(prepared.state, prepared.method, case.time, g=case.g, manning=case.manning,
                      on_output=on_output or (lambda s: None))
    assert result.status == "completed", result.message
    return case, prepared, seeded


def assert_sound(state, seeded_volume):
    """All finite, positive depths, no particle lost its water, the total volume unchanged."""
    assert np.all(np.isfinite(state.position)) and np.all(np.isfinite(state.velocity))
    assert np.all(np.isfinite(state.depth)) and np.all(state.depth > 0)
    assert np.array_equal(state.volume, seeded_volume) and np.all(state.volume > 0)
    assert state.total_volume == pytest.approx(seeded_volume.sum(), rel=1e-12)


# --------------------------------------------------------------------------- Ritter, 1D
def ritter_front(dx):
    case, prep, (seeded, volume) = run_case("dambreak_dry_1d_sph", [f"particles.spacing={dx}",
                                                                     "time.output_interval=20"])
    state = prep.state
    assert np.all(seeded[:, 0] < 500.0) and state.n == round(500 / dx)   # the dry half got no particle
    assert_sound(state, volume)
    t, c_left = state.time, math.sqrt(G * 10.0)
    travel = 2.0 * c_left * t                                           # 396 m
    tip = int(np.argmax(state.position[:, 0]))
    front = state.position[tip, 0]
    return dict(case=case, prep=prep, t=t, travel=travel, lag=500.0 + travel - front,
                material=500.0 + travel - material_lag(t, 10.0, dx) - front,
                invariant=state.velocity[tip, 0] + 2.0 * math.sqrt(G * state.depth[tip]),
                e1=reference_errors(case, prep.method, state)["E1_axis"], c_left=c_left)


@pytest.fixture(scope="module")
def ritter_runs():
    return {dx: ritter_front(dx) for dx in (2.0, 1.0)}


def test_ritter_front_is_where_its_material_is(ritter_runs):
    for dx, run in ritter_runs.items():
        # behind the analytic tip (measured 115 m at dx = 2, 91 m at dx = 1: 29 % and 23 % of the travel) ...
        assert 0.15 * run["travel"] < run["lag"] < {2.0: 0.33, 1.0: 0.27}[dx] * run["travel"]
        # ... because it carries h_L dx of water: it stands within 4 % of the travel of where that
        # material is in Ritter's solution (measured 13 m and 10 m behind it, 3.3 % and 2.5 %)
        assert abs(run["material"]) < 0.04 * run["travel"]
        # the tip obeys Ritter's Riemann invariant u + 2 sqrt(g h) = 2 c_L (measured 1.8 % and 1.5 % above)
        assert run["invariant"] == pytest.approx(2.0 * run["c_left"], rel=0.03)


def test_ritter_lag_shrinks_as_dx_to_the_third(ritter_runs):
    ratio = ritter_runs[1.0]["lag"] / ritter_runs[2.0]["lag"]
    assert ratio == pytest.approx(2.0 ** (-1.0 / 3.0), abs=0.05)        # measured 0.792 (theory 0.794)


def test_ritter_depth_error(ritter_runs):
    """E1 on the window of analysis.dambreak_window, normalised by the integral of |h_Ritter - 0|."""
    assert ritter_runs[1.0]["e1"] < 0.025                                 # measured 0.0157
    assert ritter_runs[1.0]["e1"] < 0.7 * ritter_runs[2.0]["e1"]          # measured 0.0299 at dx = 2


def test_ritter_front_particles_keep_sane_smoothing_lengths(ritter_runs):
    """The thin tip particles' l = smoothing x m / h grows (about 57 m at the tip at dx = 1), but stays finite
    and follows their spacing: the neighbour list and the time step cope (the run completes, dt > 0)."""
    prep = ritter_runs[1.0]["prep"]
    l = prep.state.arrays["smoothing_length"]
    smoothing = prep.method.params.smoothing
    assert np.all(np.isfinite(l)) and l.min() == pytest.approx(smoothing, rel=0.05) and l.max() < 100.0
    assert prep.method.stable_dt(prep.state, 0.4) > 0.01


# --------------------------------------------------------------------------- Ritter, 2D channel
def test_ritter_channel_2d_stays_one_dimensional():
    case, prep, (seeded, volume) = run_case("dambreak_dry_channel_sph", ["time.end=10", "time.output_interval=10"])
    state = prep.state
    assert_sound(state, volume)
    x, y = state.position.T
    rows = np.round((y - 1.0) / 2.0).astype(int)
    fronts = [x[rows == k].max() for k in np.unique(rows)]
    assert len(fronts) == 10 and np.ptp(fronts) < 1e-6                  # every row's front alike
    errors = reference_errors(case, prep.method, state)
    assert errors["cross_channel_deviation"] < 1e-6                      # measured 7e-15
    travel = 2.0 * math.sqrt(G * 10.0) * state.time                      # 198 m
    lag = 500.0 + travel - max(fronts)
    # measured 82 m = 41 % of the travel: in 2D a stretched front row keeps its y spacing (2 m) while
    # its x spacing grows (9 m); the isotropic kernel then over-estimates the tip depth (2.2 m
    # against 0.4 m in 1D at the same time and spacing) and, by the invariant, slows the tip
    assert 0.2 * travel < lag < 0.5 * travel
    assert errors["E1_axis"] < 0.1                                       # measured 0.076


def test_ritter_channel_2d_stays_one_dimensional_to_the_end():
    """The whole 20 s of the bundled dry channel: rows stay alike to 1e-6 (measured 4e-9). The smoothing
    lengths' Newton iteration must converge tightly for that: stopped at 1e-7 of l with h taken from its
    slope (the grad-h sums left at the old l), the deviation grew to 6e-3 (and to 3e-4 in a one-thread
    run summing again at the last l, the code before)."""
    case, prep, (seeded, volume) = run_case("dambreak_dry_channel_sph", ["time.output_interval=20"])
    assert_sound(prep.state, volume)
    errors = reference_errors(case, prep.method, prep.state)
    assert errors["cross_channel_deviation"] < 1e-6
    assert errors["E1_axis"] < 0.08                                      # measured 0.071


# --------------------------------------------------------------------------- run-up on a beach
def shoreline_history(name, overrides):
    rows = []

    def record(s):
        i = int(np.argmax(s.position[:, 0]))
        rows.append((s.time, s.position[i, 0], s.bed[i]))

    case, prep, (seeded, volume) = run_case(name, overrides, record)
    assert_sound(prep.state, volume)
    return case, prep, np.array(rows)


@pytest.mark.parametrize("settings", [[], ["sph.reconstruction=muscl", "sph.viscosity=riemann", "sph.alpha=0.4"]],
                         ids=["default", "muscl_riemann"])
def test_beach_runup_bore_climbs_and_returns(settings):
    """The bundled case: a 1 m reservoir (x < 50) released into still water 0.5 m deep that meets a
    1/20 beach at x = 110. The shoreline (the farthest particle) waits, climbs, and runs back. With the
    Riemann viscosity too: the case's quadratic term (beta 2) keeps the backwash's light particles off
    the heavier water (without it, as before the term applied to Riemann, dt collapsed at t = 20.8 s)."""
    case, prep, h = shoreline_history("beach_runup_sph", settings)
    t, z = h[:, 0], h[:, 2]
    assert case.dim == 1 and prep.method.momentum == "balanced"
    before = t < 18.0                                            # the bore arrives at about 20 s
    assert np.max(np.abs(z[before] - z[0])) < 0.02               # still water: measured drift 6 mm
    k = int(np.argmax(z))
    # maximum run-up 1.62 m at dx = 0.5 (1.681 at 0.25, 1.679 at 0.125: converged to 1.68 +- 0.2 %)
    assert 1.55 < z[k] < 1.75 and 28.0 < t[k] < 34.0
    # the fastest water of a dam break moves at 2 sqrt(g h_L); no shoreline can climb above
    # (2 sqrt(g h_L))^2 / 2g = 2 h_L = 2 m
    assert z.max() < 2.0
    assert z[-1] < z[k] - 0.5                                    # back down: measured 0.93 m at 40 s


@pytest.mark.parametrize("dx, tolerance", [(0.5, 3.0), (0.25, 1.5)])
def test_dam_break_on_a_slope_follows_the_exact_solution(dx, tolerance):
    """On a uniform slope S the shallow-water equations in the frame x + g S t² / 2 are the flat-bed ones,
    so a dam break on it is Ritter's solution carried along: the front runs x0 + 2 c_L t - g S t² / 2
    up to 2 h_L above the dam's bed at t = 2 c_L / (g S) = 12.8 s and slides back. The SPH front must
    follow the exact trajectory of the material it carries (see the module docstring), all the way up
    and back down, and so run up as high as that material does."""
    slope, x0, h_left = 0.05, 60.0, 1.0
    case, prep, h = shoreline_history("beach_runup_sph", [
        "bed.points=[[0, 0], [200, 10]]", "initial.depth={type: dam_break, position: 60, upstream: 1, downstream: 0}",
        "time.end=20", "time.output_interval=0.25", f"particles.spacing={dx}"])
    t, x = h[1:, 0], h[1:, 1]
    c_left = math.sqrt(G * h_left)
    exact_front = x0 + 2.0 * c_left * t - 0.5 * G * slope * t * t
    material = exact_front - material_lag(t, h_left, dx)
    # measured max 2.1 m (dx = 0.5) and 1.1 m (0.25) while the front travels 40 m up and back
    assert np.max(np.abs(x - material)) < tolerance
    assert np.all(x < exact_front)
    runup = (x.max() - x0) * slope
    tt = np.linspace(0.05, 20.0, 4000)
    material_runup = (np.max(x0 + 2.0 * c_left * tt - 0.5 * G * slope * tt * tt - material_lag(tt, h_left, dx))
                      - x0) * slope
    assert runup < 2.0 * h_left                                   # measured 0.87 (dx = 0.5), 1.15 (0.25)
    assert runup == pytest.approx(material_runup, rel=0.12)       # material: 0.97, 1.17 (10 %, 1.4 % off)


# --------------------------------------------------------------------------- lake at rest, dry shoreline
def test_lake_at_rest_with_a_dry_shoreline():
    """Still water 1 m over the beach case's bed: the shoreline is at x = 120 on the 1/20 slope.

    Not at rest to round-off: with the fitted masses (sph.initial_mass: fit) the summed depth matches
    1 - z at every particle except the last, where the kernel sum of its deeper neighbours alone already
    exceeds its depth (the fit would need a negative mass; it ends at ~0). The free surface is off by
    1.2e-3 m there at t = 0; the last particles settle by 0.085 dx within ~20 s, then the lake stays at
    rest: at 80 s, max |u| = 6e-10 m/s and max |eta - 1| = 8e-9 m (dx = 0.5; 0.25 gives 4e-10 / 4e-9).
    The thresholds keep 100x headroom on those figures; with plain cell volumes the lake moves at 2e-3 m/s.
    """
    case, prep, h = shoreline_history("beach_runup_sph", ["initial.free_surface=1.0", "sph.initial_mass=fit",
                                                          "time.end=80", "time.output_interval=20"])
    state = prep.state
    assert np.max(state.speed) < 1e-7
    assert np.max(np.abs(state.free_surface - 1.0)) < 1e-6
    assert np.max(np.abs(h[:, 1] - h[0, 1])) < 0.15 * case.particles.spacing     # measured 0.085 dx
