"""The time loop (shallowsim/integrate.py, SPEC §4): orders of the integrators, output schedule,
implicit Manning friction and failure handling, on a mock method."""
import math

import numpy as np
import pytest

from shallowsim.case import TimeSpec
from shallowsim.integrate import (Euler, LoopResult, Newmark, apply_friction, check_state, make_integrator,
                                  run_loop)
from shallowsim.method import Method
from shallowsim.state import ParticleState

G = 9.81


def make_state(position, velocity=None, depth=None, ids=None):
    position = np.array(position, dtype=float)
    n = len(position)
    velocity = np.zeros((n, 2)) if velocity is None else np.array(velocity, dtype=float)
    depth = np.ones(n) if depth is None else np.array(depth, dtype=float)
    ids = np.arange(n) if ids is None else np.asarray(ids)
    return ParticleState(2, position, velocity, np.ones(n), depth, np.zeros(n), ids)


def spec(end, dt=None, cfl=None, interval=None, integrator="newmark", beta=0.0, gamma=0.5, max_steps=10**7,
         output_list=None):
    return TimeSpec(end=end, cfl=cfl, dt=dt, output_interval=interval if interval is not None else end,
                    integrator=integrator, newmark_beta=beta, newmark_gamma=gamma, max_steps=max_steps,
                    output_list=output_list)


class Mock(Method):
    """a = -omega^2 x - c u + a0, with a fixed or scripted stable time step: the loop needs nothing else."""

    def __init__(self, omega=0.0, damping=0.0, a0=(0.0, 0.0), dt=0.1):
        self.omega, self.damping, self.a0, self.dt = omega, damping, np.asarray(a0, dtype=float), dt
        self.evaluations = 0
        self.constrained = 0

    def accelerations(self, state, velocity):
        self.evaluations += 1
        return -self.omega**2 * state.position - self.damping * velocity + self.a0

    def stable_dt(self, state, cfl):
        return self.dt(state) if callable(self.dt) else self.dt

    def constrain(self, state, velocity):
        self.constrained += 1
        return 0

    def initialise(self, state):
        pass

    def sample_depth(self, state, points):
        return np.zeros(len(points))


def run(state, method, ts, manning=0.0, **kw):
    outputs = []
    result = run_loop(state, method, ts, g=G, manning=manning, on_output=lambda s: outputs.append(s.time), **kw)
    return result, outputs


# --------------------------------------------------------------------------- orders
OMEGA = 2.0


def damped_exact(t, x0, v0, c):
    """x(t) of x'' + c x' + omega^2 x = 0 (underdamped)."""
    a = c / 2
    wd = math.sqrt(OMEGA**2 - a * a)
    B = (v0 + a * x0) / wd
    x = math.exp(-a * t) * (x0 * math.cos(wd * t) + B * math.sin(wd * t))
    v = -a * x + math.exp(-a * t) * (-x0 * wd * math.sin(wd * t) + B * wd * math.cos(wd * t))
    return x, v


def oscillator_error(integrator, beta, dt, damping):
    x0 = np.array([[1.0, 0.0], [0.3, -0.7]])
    v0 = np.array([[0.0, 0.5], [-1.0, 0.2]])
    state = make_state(x0, v0)
    result, outputs = run(state, Mock(OMEGA, damping), spec(10.0, dt=dt, integrator=integrator, beta=beta))
    assert result.status == "completed" and state.time == 10.0
    exact = np.array([[damped_exact(10.0, x0[i, k], v0[i, k], damping) for k in range(2)] for i in range(2)])
    return max(np.max(np.abs(state.position - exact[..., 0])), np.max(np.abs(state.velocity - exact[..., 1])))


@pytest.mark.parametrize("damping", [0.0, 0.5], ids=["harmonic", "damped"])
@pytest.mark.parametrize("integrator,beta,order", [("newmark", 0.0, 2), ("newmark", 0.25, 2), ("euler", 0.0, 1)])
def test_observed_order(integrator, beta, order, damping):
    dts = [0.01, 0.005, 0.0025]
    errors = [oscillator_error(integrator, beta, dt, damping) for dt in dts]
    observed = [math.log2(a / b) for a, b in zip(errors, errors[1:])]
    assert observed[-1] == pytest.approx(order, abs=0.1), (errors, observed)
    assert observed[0] == pytest.approx(order, abs=0.15), (errors, observed)
    if order == 2:
        assert errors[-1] < 5e-5            # phase error ~ omega^3 dt^2 t / 24 = 2e-5


@pytest.mark.parametrize("integrator,beta", [("newmark", 0.0), ("newmark", 0.25)])
def test_newmark_exact_for_constant_acceleration(integrator, beta):
    state = make_state([[0.0, 10.0]], [[3.0, 4.0]])
    run(state, Mock(a0=(0.0, -G)), spec(2.0, dt=0.1, integrator=integrator, beta=beta))
    t = 2.0
    assert np.allclose(state.position, [[3.0 * t, 10.0 + 4.0 * t - 0.5 * G * t * t]], rtol=0, atol=1e-12)
    assert np.allclose(state.velocity, [[3.0, 4.0 - G * t]], rtol=0, atol=1e-12)


def test_euler_is_forward_euler():
    state = make_state([[1.0, 0.0]], [[0.0, 0.0]])
    run(state, Mock(omega=1.0), spec(0.2, dt=0.1, integrator="euler"))
    # x1 = 1, u1 = -0.1; x2 = 1 - 0.01, u2 = -0.1 - 0.1
    assert np.allclose(state.position, [[0.99, 0.0]], atol=1e-15)
    assert np.allclose(state.velocity, [[-0.2, 0.0]], atol=1e-15)


def test_one_evaluation_per_step():
    method = Mock(omega=1.0)
    state = make_state([[1.0, 0.0]])
    result, _ = run(state, method, spec(1.0, dt=0.1))
    assert result.steps == 10 and method.evaluations == 11 and method.constrained == 10
    assert result.particle_steps == 10


def test_make_integrator():
    assert isinstance(make_integrator(spec(1.0, dt=0.1, integrator="euler")), Euler)
    nm = make_integrator(spec(1.0, dt=0.1, beta=0.25, gamma=0.6))
    assert isinstance(nm, Newmark) and nm.beta == 0.25 and nm.gamma == 0.6


# --------------------------------------------------------------------------- output schedule
@pytest.mark.parametrize("ts,expected", [
    (spec(3.5, cfl=0.4, interval=1.0), [0.0, 1.0, 2.0, 3.0, 3.5]),
    (spec(3.0, cfl=0.4, interval=0.7), [0.0, 0.7, 1.4, 2.1, 2.8, 3.0]),
    (spec(3.0, cfl=0.4, output_list=[2.5, 0.25, 1.0]), [0.0, 0.25, 1.0, 2.5, 3.0]),
    (spec(1.0, dt=0.3, interval=0.5), [0.0, 0.5, 1.0]),
], ids=["interval", "interval-not-dividing-end", "list", "fixed-dt"])
def test_every_output_time_is_hit_exactly(ts, expected):
    assert np.allclose(ts.output_times(), expected, rtol=0, atol=1e-15)
    steps = []
    state = make_state([[1.0, 0.0]], [[0.0, 1.0]])
    result, outputs = run(state, Mock(omega=1.0, dt=0.3), ts, on_progress=lambda t, end, k, dt: steps.append(dt))
    assert result.status == "completed", result.message
    times = list(ts.output_times())
    assert outputs == times                      # on_output at each, with state.time equal to it (exactly)
    assert result.output_times == times
    assert state.time == ts.end
    # every step is the stable 0.3 s except those cut to land on an output time
    assert all(0 < dt <= 0.3 * (1 + 1e-12) for dt in steps)
    assert math.fsum(steps) == pytest.approx(ts.end, abs=1e-12)
    assert sum(dt < 0.3 * (1 - 1e-9) for dt in steps) <= len(times) - 1


def test_cfl_is_passed_to_the_method():
    seen = []

    class Recording(Mock):
        def stable_dt(self, state, cfl):
            seen.append(cfl)
            return 0.25
    run(make_state([[0.0, 0.0]]), Recording(), spec(1.0, cfl=0.37))
    assert seen and set(seen) == {0.37}


# --------------------------------------------------------------------------- friction
def friction_exact(u0, h, n, t):
    return u0 / (1.0 + G * n * n * u0 * t / h ** (4.0 / 3.0))


@pytest.mark.parametrize("dt", [1e6, 10.0, 0.5, 0.05, 0.005])
def test_friction_decay_matches_the_analytic_law(dt):
    """du/dt = -g n^2 |u| u / h^(4/3): u(t) = u0 / (1 + g n^2 u0 t / h^(4/3)).

    The implicit update u <- u / (1 + dt g n^2 |u| / h^(4/3)) is exact for this ODE (1/u grows by
    dt g n^2 / h^(4/3) each step), so it matches at any dt, to round-off; and it never reverses or
    overshoots, even with a step a million times the friction time scale.
    """
    n, end = 0.03, 20.0 if dt < 1e6 else 1e6
    depth = np.array([0.05, 1.0, 3.0])
    u0 = np.array([[2.0, 0.0], [-1.2, 1.6], [0.0, -5.0]])
    state = make_state(np.zeros((3, 2)), u0, depth)
    speeds = []
    result, _ = run(state, Mock(dt=dt), spec(end, dt=dt), manning=n,
                    on_progress=lambda *a: speeds.append(np.linalg.norm(state.velocity, axis=1)))
    assert result.status == "completed"
    s0 = np.linalg.norm(u0, axis=1)
    expected = friction_exact(s0, depth, n, end)
    got = np.linalg.norm(state.velocity, axis=1)
    assert np.allclose(got, expected, rtol=1e-11, atol=0)
    # direction kept (no sign change), speed decreasing monotonically, never below zero
    assert np.allclose(state.velocity / got[:, None], u0 / s0[:, None], atol=1e-12)
    speeds = np.array([s0] + speeds)
    assert np.all(np.diff(speeds, axis=0) <= 0) and np.all(speeds > 0)


def test_friction_balances_gravity_at_manning_velocity_second_order():
    """A constant driving acceleration a = g S0 against friction: the velocity tends to Manning's normal
    velocity V = h^(2/3) sqrt(S0) / n. With the friction Strang-split around the step (half, step, half)
    the discrete steady state solves k u^2 = a (1 - (k u dt / 2)^2), k = g n^2 / h^(4/3), i.e.
    u = V / sqrt(1 + a k dt^2 / 4): second order (applied once after the step it was V - a dt / 2)."""
    n, h, slope = 0.03, 2.0, 1e-2         # V = 5.3 m/s, relaxation time 1 / (2 g n^2 V / h^(4/3)) = 27 s
    v_manning = h ** (2 / 3) * math.sqrt(slope) / n
    k, a = G * n * n / h ** (4.0 / 3.0), G * slope
    errors = []
    for dt in (0.4, 0.2, 0.1):
        state = make_state([[0.0, 0.0]], [[0.0, 0.0]], [h])
        run(state, Mock(a0=(a, 0.0), dt=dt), spec(600.0, dt=dt), manning=n)
        errors.append(abs(state.velocity[0, 0] - v_manning))
        assert state.velocity[0, 0] < v_manning and state.velocity[0, 1] == 0.0
        assert state.velocity[0, 0] == pytest.approx(v_manning / math.sqrt(1 + a * k * dt * dt / 4), rel=1e-9)
    ratios = [a / b for a, b in zip(errors, errors[1:])]
    assert ratios == pytest.approx([4.0, 4.0], rel=0.01)
    assert errors[-1] < 1e-5 * v_manning


def test_apply_friction_directly():
    state = make_state(np.zeros((2, 2)), [[3.0, 4.0], [0.0, 0.0]], [1.0, 1e-20])
    before = state.velocity.copy()
    apply_friction(state, 0.1, 0.0, G)                       # no friction: untouched
    assert np.array_equal(state.velocity, before)
    apply_friction(state, 0.1, 0.05, G)
    factor = 1 + 0.1 * G * 0.05**2 * 5.0 / 1.0
    assert np.allclose(state.velocity[0], before[0] / factor, rtol=1e-14)
    assert np.all(state.velocity[1] == 0.0) and np.all(np.isfinite(state.velocity))
    # a dry particle (depth ~ 0) is stopped, not blown up
    state = make_state(np.zeros((1, 2)), [[1.0, 0.0]], [1e-20])
    apply_friction(state, 0.1, 0.05, G)
    assert 0.0 <= state.velocity[0, 0] < 1e-6


# --------------------------------------------------------------------------- failures
def test_check_state_messages():
    state = make_state([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]], ids=[10, 42, 7])
    state.step, state.time = 17, 1.25
    assert check_state(state, Mock()) is None
    state.position[1, 0] = np.nan
    msg = check_state(state, Mock())
    assert "step 17" in msg and "t = 1.25 s" in msg and "particle 42" in msg and "position" in msg
    state.position[1, 0] = 3.0
    state.velocity[2, 1] = np.inf
    msg = check_state(state, Mock())
    assert "step 17" in msg and "t = 1.25 s" in msg and "particle 7" in msg and "velocity" in msg
    state.velocity[2, 1] = 0.0
    for bad in (0.0, -0.5, np.nan):
        state.depth[0] = bad
        msg = check_state(state, Mock())
        assert "step 17" in msg and "particle 10" in msg and "depth" in msg
    state.depth[0] = 1.0

    class Checked(Mock):
        def check(self, state):
            return "mass cell 3 inverted"
    msg = check_state(state, Checked())
    assert msg == "step 17, t = 1.25 s: mass cell 3 inverted"


def test_nan_acceleration_fails_and_stops():
    class Blows(Mock):
        def accelerations(self, state, velocity):
            a = super().accelerations(state, velocity)
            if state.time >= 0.45:            # the evaluation inside step 5 (time still 0.4 before it)
                a[1] = np.nan
            return a
    state = make_state([[0.0, 0.0], [1.0, 0.0]], ids=[100, 101])
    result, outputs = run(state, Blows(dt=0.1), spec(10.0, dt=0.1, interval=0.2))
    assert result.status == "failed"
    assert "particle 101" in result.message and "not finite" in result.message
    assert f"step {result.steps}" in result.message
    assert result.steps < 10 and state.time < 1.0
    assert outputs == result.output_times and outputs[-1] < 0.5     # no output after the failure


def test_nan_at_start_fails_before_any_output():
    state = make_state([[0.0, 0.0]], depth=[-1.0])
    result, outputs = run(state, Mock(), spec(1.0, dt=0.1))
    assert result.status == "failed" and "depth" in result.message and outputs == [] and result.steps == 0


@pytest.mark.parametrize("dt_rule", [lambda s: 0.5 ** s.step, lambda s: 0.1 if s.step < 3 else float("nan"),
                                     lambda s: 0.0], ids=["halving", "nan", "zero"])
def test_collapsing_time_step_fails(dt_rule):
    state = make_state([[0.0, 0.0]])
    result, _ = run(state, Mock(dt=dt_rule), spec(10.0, cfl=0.5))
    assert result.status == "failed"
    assert "time step collapsed" in result.message and f"step {result.steps}" in result.message
    assert result.steps < 100


@pytest.mark.parametrize("where", ["accelerations", "output", "progress"])
def test_keyboard_interrupt(where):
    class Interrupting(Mock):
        def accelerations(self, state, velocity):
            if where == "accelerations" and state.step == 4:
                raise KeyboardInterrupt
            return super().accelerations(state, velocity)

    def on_output(s):
        if where == "output" and s.time > 0:
            raise KeyboardInterrupt

    def on_progress(t, end, k, dt):
        if where == "progress" and k == 6:
            raise KeyboardInterrupt
    state = make_state([[0.0, 0.0]])
    result = run_loop(state, Interrupting(), spec(10.0, dt=0.1, interval=1.0), g=G, manning=0.0,
                      on_output=on_output, on_progress=on_progress)
    assert isinstance(result, LoopResult)
    assert result.status == "interrupted" and "interrupted" in result.message
    assert result.steps == {"accelerations": 4, "output": 10, "progress": 6}[where]


def test_max_steps_fails():
    state = make_state([[0.0, 0.0]])
    result, outputs = run(state, Mock(), spec(1.0, dt=0.01, max_steps=25, interval=0.1))
    assert result.status == "failed" and "max_steps" in result.message and "(25)" in result.message
    assert result.steps == 25 and state.step == 25
    assert state.time == pytest.approx(0.25, abs=1e-12)
    assert outputs == pytest.approx([0.0, 0.1, 0.2], abs=1e-15)


def test_completed_result():
    state = make_state([[0.0, 0.0], [1.0, 1.0]])
    result, _ = run(state, Mock(), spec(1.0, dt=0.1, interval=0.5))
    assert result.status == "completed" and result.message == "completed"
    assert result.steps == 10 and result.particle_steps == 20
    assert result.wall_seconds >= 0 and result.startup_seconds >= 0
