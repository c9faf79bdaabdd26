"""Manning friction (SPEC §1: S_f = n² u |u| / h^(4/3), implicit in time) through both methods.

A uniform velocity u0 over a flat bed of uniform depth h decays as

    du/dt = -k |u| u,  k = g n² / h^(4/3)   =>   1/|u(t)| = 1/u0 + k t,  direction kept,

and a particle moves by ln(1 + k u0 t) / k. The box is closed, so the walls send waves in
((sqrt(g h) + |u|) t = 83 m at t = 20 s, 165 m at 40 s); the measured particles start within
20-100 m of the centre of a box 1000 m wide, 380 m or more from any wall, where the flow
stays uniform to round-off (checked by the depth and the direction).

Time discretisation: the friction update u <- u / (1 + dt k |u|) is the exact solution of
the friction ODE over dt with h frozen, and h is constant here, so the velocity has no time
error at all: the only error is round-off (measured 5e-13). The positions are integrated by
the loop's Strang splitting (half a friction step, the Newmark step, half a friction step):
x advances by dt u(t + dt/2), the midpoint rule, whose error after time t is
dt² k (u0² - u(t)²) / 24 (1.7e-6 m for dt = 0.1 s, 6.7e-6 m for 0.2 s).
"""
import math

import numpy as np
import pytest

from shallowsim import simulation
from shallowsim.case import parse_case
from shallowsim.integrate import apply_friction, run_loop
from shallowsim.method import Method
from shallowsim.reference import normal_depth
from shallowsim.state import ParticleState

G = 9.81
N = 0.03          # Manning n: k u0 = 0.0088 /s for h = 1 m, u0 = 1 m/s, so u(40 s) = 0.74 u0
H = 1.0


def friction_case(method, domain, velocity, spacing, end, dt=None):
    data = {"name": "friction_box", "method": method,
            "time": {"end": end, **({"dt": dt} if dt else {"cfl": 0.4}), "output_interval": end},
            "domain": domain, "particles": {"spacing": spacing},
            "initial": {"depth": {"type": "constant", "value": H}, "velocity": velocity},
            "physics": {"g": G, "manning": N}}
    case = parse_case(data)
    prepared = simulation.prepare(case)
    start = prepared.state.position.copy()
    result = run_loop(prepared.state, prepared.method, case.time, g=case.g, manning=case.manning,
                      on_output=lambda s: None)
    assert result.status == "completed", result.message
    return prepared.state, start


def decay_errors(state, start, centre, radius, u0):
    """Relative speed errors at the particles that started within `radius` of `centre`: against the
    analytic law with each particle's own (constant) depth, and with the nominal depth H."""
    sel = np.linalg.norm(start - centre, axis=1) < radius
    assert sel.sum() >= 20
    speed0 = np.linalg.norm(u0)
    speed = np.linalg.norm(state.velocity[sel], axis=1)
    depth = state.depth[sel]
    own = speed0 / (1.0 + G * N * N * speed0 * state.time / depth ** (4.0 / 3.0))
    nominal = speed0 / (1.0 + G * N * N * speed0 * state.time / H ** (4.0 / 3.0))
    direction = state.velocity[sel] / speed[:, None] - np.asarray(u0) / speed0
    return sel, np.max(np.abs(speed / own - 1)), np.max(np.abs(speed / nominal - 1)), np.max(np.abs(direction)), depth


def test_sph_1d_uniform_flow_decays_as_manning_law():
    state, start = friction_case("sph", {"interval": [0, 1000]}, [1.0, 0.0], 1.0, 40.0)
    sel, err_own, err_nominal, _, depth = decay_errors(state, start, np.array([500.0, 0.0]), 20.0, [1.0, 0.0])
    speed = np.linalg.norm(state.velocity[sel], axis=1)
    assert 0.73 < speed.mean() < 0.75                       # it did decay: u(40) = 0.739 u0
    assert np.ptp(depth) < 1e-12                            # still uniform: no wall signal here
    assert err_own < 1e-10                                  # measured 5e-13: exact up to round-off
    # the summed SPH depth of a uniform lattice is 1.0017 H (kernel sum), which shifts k by 0.23 %:
    assert err_nominal < 1e-3                               # measured 5.9e-4


@pytest.mark.parametrize("dt", [0.15, 0.1])   # 0.2 s is past Wendland C4's limit here (0.185 runs, 0.2 not)
def test_sph_1d_positions_are_second_order_in_dt(dt):
    """Strang splitting: the displacement error is the midpoint rule's, dt² k (u0² - u²) / 24. (With
    the friction applied once after the step it was dt (u0 - u) / 2: 0.013 m at dt = 0.1 s, 8000x more.)"""
    state, start = friction_case("sph", {"interval": [0, 1000]}, [1.0, 0.0], 1.0, 40.0, dt=dt)
    sel = np.abs(start[:, 0] - 500.0) < 20.0
    k = G * N * N / state.depth[sel] ** (4.0 / 3.0)
    t = state.time
    exact = np.log1p(k * t) / k
    u = 1.0 / (1.0 + k * t)
    predicted = dt * dt * k * (1.0 - u * u) / 24.0
    error = np.abs(state.position[sel, 0] - start[sel, 0] - exact)
    assert np.all(error < 1.05 * predicted) and np.all(error > 0.95 * predicted)   # measured ratio 1.0000


def test_sph_2d_oblique_flow_decays_with_the_speed_not_a_component():
    """u0 = (0.6, 0.8): the friction acts on |u| = 1 and keeps the direction (a component-wise
    law would decay each component at its own rate and turn the flow)."""
    state, start = friction_case("sph", {"rectangle": {"x": [0, 1000], "y": [0, 1000]}}, [0.6, 0.8], 10.0, 20.0)
    sel, err_own, err_nominal, turn, depth = decay_errors(state, start, np.array([500.0, 500.0]), 100.0,
                                                          [0.6, 0.8])
    assert err_own < 1e-10                                  # measured 4e-14
    assert turn < 1e-10
    assert err_nominal < 1e-3                               # summed depth 1.0042 H in 2D: measured 8e-4


def test_nvm_2d_oblique_flow_decays_as_manning_law():
    state, start = friction_case("nvm", {"polygon": [[0, 0], [1000, 0], [1000, 1000], [0, 1000]]},
                                 [0.6, 0.8], 20.0, 20.0)
    sel, err_own, err_nominal, turn, depth = decay_errors(state, start, np.array([500.0, 500.0]), 100.0,
                                                          [0.6, 0.8])
    speed = np.linalg.norm(state.velocity[sel], axis=1)
    assert 0.84 < speed.mean() < 0.86                       # u(20) = 0.850 u0
    assert np.max(np.abs(depth - H)) < 1e-11                # NVM depth = V / A: the cells only translate
    assert err_own < 1e-10 and err_nominal < 1e-10          # measured 1.3e-13
    assert turn < 1e-10


def test_friction_stops_a_thin_film_without_reversing_it():
    """Where h -> 0 the friction time scale h^(4/3) / (g n² |u|) -> 0: the implicit update still
    leaves a small velocity of the same sign (explicit friction would reverse and blow up)."""
    depth = np.array([1e-6, 1e-3, 1.0])
    state = ParticleState(1, np.zeros((3, 2)), np.array([[5.0, 0.0], [-5.0, 0.0], [5.0, 0.0]]), np.ones(3),
                          depth, np.zeros(3), np.arange(3))
    apply_friction(state, 0.05, 0.05, G)
    u = state.velocity[:, 0]
    assert u[0] > 0 and u[1] < 0 and u[2] > 0
    assert abs(u[0]) < 1e-5 and abs(u[1]) < 0.1 and u[2] > 4.0      # 8.2e-6, 0.080, 4.97 m/s


# --------------------------------------------------------------------------- normal depth
def test_normal_depth_balances_gravity_and_friction():
    """Uniform flow down a wide channel: g S0 = g n² u² / h^(4/3) with u = q / h."""
    for q, n, slope in [(1.0, 0.03, 1e-3), (4.42, 0.02, 5e-4), (0.18, 0.05, 1e-2), (10.0, 0.012, 2e-4)]:
        h = normal_depth(q, n, slope)
        u = q / h
        assert n * n * u * u / h ** (4.0 / 3.0) == pytest.approx(slope, rel=1e-12)
    assert normal_depth(1.0, 0.03, 1e-3) == pytest.approx((0.03 / math.sqrt(1e-3)) ** 0.6, rel=1e-15)
    assert normal_depth(1.0, 0.03, 1e-3) == pytest.approx(0.96888, abs=1e-5)
    assert normal_depth(0.0, 0.03, 1e-3) == 0.0
    for bad in [(-1.0, 0.03, 1e-3), (1.0, 0.0, 1e-3), (1.0, 0.03, 0.0)]:
        with pytest.raises(ValueError):
            normal_depth(*bad)


def test_normal_depth_is_the_loops_uniform_flow():
    """A particle of depth h_n driven by g S0 (a flat-bed stand-in for the slope) relaxes to the normal
    velocity q / h_n under the loop's friction: the reference and the friction law agree."""
    q, slope = 2.0, 1e-3
    h = normal_depth(q, N, slope)

    class Slope(Method):
        def initialise(self, state):
            pass

        def accelerations(self, state, velocity):
            return np.tile([G * slope, 0.0], (state.n, 1))

        def stable_dt(self, state, cfl):
            return 0.5

        def sample_depth(self, state, points):
            return np.full(len(points), h)

    state = ParticleState(1, np.zeros((1, 2)), np.zeros((1, 2)), np.ones(1), np.array([h]), np.zeros(1),
                          np.arange(1))
    case = parse_case({"name": "x", "method": "sph", "time": {"end": 2000.0, "dt": 0.5, "output_interval": 2000.0},
                       "domain": {"interval": [0, 1]}, "particles": {"count": 1},
                       "initial": {"depth": {"type": "constant", "value": 1.0}}})
    run_loop(state, Slope(), case.time, g=G, manning=N, on_output=lambda s: None)
    # the Strang-split steady state is V / sqrt(1 + a k dt² / 4) (see test_integrate): 1.6e-6 below q / h_n
    a, k, dt = G * slope, G * N * N / h ** (4.0 / 3.0), 0.5
    assert state.velocity[0, 0] == pytest.approx(q / h / math.sqrt(1.0 + a * k * dt * dt / 4.0), rel=1e-9)
    assert state.velocity[0, 0] == pytest.approx(q / h, rel=1e-5)
