"""Analytic dam-break references (shallowsim/reference.py, SPEC §6), checked from first principles."""
import math

import numpy as np
import pytest
from scipy.optimize import fsolve

from shallowsim.reference import lake_at_rest, ritter, stoker, stoker_shock_speed

G = 9.81


def independent_stoker(hl, hr, g=G):
    """(h2, u2, S) from the shock relations and the Riemann invariant, without the closed form for h2(S).

    Unknowns (h2, u2, S); right state (hr, 0) at rest:
      mass      S (h2 - hr) = h2 u2
      momentum  S h2 u2 = h2 u2^2 + g (h2^2 - hr^2) / 2
      invariant u2 + 2 sqrt(g h2) = 2 sqrt(g hl)      (through the rarefaction from the left state)
    """
    def f(v):
        h2, u2, s = v
        return [s * (h2 - hr) - h2 * u2,
                s * h2 * u2 - (h2 * u2**2 + 0.5 * g * (h2**2 - hr**2)),
                u2 + 2 * math.sqrt(g * abs(h2)) - 2 * math.sqrt(g * hl)]
    guess = [0.5 * (hl + hr), math.sqrt(g * hl) / 2, 2 * math.sqrt(g * hr)]
    sol, info, ier, msg = fsolve(f, guess, full_output=True, xtol=1e-14)
    assert ier == 1, msg
    assert np.max(np.abs(f(sol))) < 1e-10
    return sol


@pytest.mark.parametrize("hl,hr", [(10.0, 1.0), (1.0, 0.25), (1.0, 0.95), (2.5, 0.5), (1.0, 1e-3)])
def test_shock_matches_first_principles(hl, hr):
    h2_ref, u2_ref, s_ref = independent_stoker(hl, hr)
    s = stoker_shock_speed(hl, hr)
    assert s == pytest.approx(s_ref, rel=1e-10)
    sol = stoker(np.array([0.0]), 1.0, hl, hr)
    assert sol.front_speed == s
    assert sol.middle_depth == pytest.approx(h2_ref, rel=1e-10)
    assert sol.middle_velocity == pytest.approx(u2_ref, rel=1e-10)
    assert sol.head_speed == pytest.approx(-math.sqrt(G * hl), rel=1e-14)
    assert sol.tail_speed == pytest.approx(u2_ref - math.sqrt(G * h2_ref), rel=1e-9, abs=1e-12)
    # S solves the SPEC's equation (2.21)-(2.23)
    root = math.sqrt(1 + 8 * s * s / (G * hr))
    h2 = hr / 2 * (root - 1)
    u2 = s - G * hr / (4 * s) * (1 + root)
    assert abs(u2 + 2 * math.sqrt(G * h2) - 2 * math.sqrt(G * hl)) < 1e-12 * math.sqrt(G * hl)


def test_stoker_10_1_values():
    sol = stoker(np.linspace(-500, 500, 11), 30.0, 10.0, 1.0)
    assert sol.middle_depth == pytest.approx(3.9618, abs=1e-4)      # 3.96175
    h2, u2, s = independent_stoker(10.0, 1.0)
    assert sol.middle_velocity == pytest.approx(u2, rel=1e-10) and sol.front_speed == pytest.approx(s, rel=1e-10)
    assert s == pytest.approx(9.8193, abs=1e-4) and u2 == pytest.approx(7.3408, abs=1e-4)
    # a shock: supercritical ahead (S > sqrt(g hR)), subcritical behind (S - u2 < sqrt(g h2))
    assert s > math.sqrt(G * 1.0) and s - u2 < math.sqrt(G * h2)


def piecewise_integral(fn, cuts):
    """Integral of fn over [cuts[0], cuts[-1]] by 4-point Gauss-Legendre on each piece between cuts.

    The dam-break profiles are polynomials of x between their wave fronts (h quadratic and h u cubic
    in the fan), so with the fronts as cuts the result is exact to round-off; Gauss nodes never sit
    on a front, where the profile jumps.
    """
    nodes, weights = np.polynomial.legendre.leggauss(4)
    total = 0.0
    for a, b in zip(cuts[:-1], cuts[1:]):
        if b > a:
            x = 0.5 * (a + b) + 0.5 * (b - a) * nodes
            total += 0.5 * (b - a) * float(np.dot(weights, fn(x)))
    return total


@pytest.mark.parametrize("hl,hr,t", [(10.0, 1.0, 30.0), (1.0, 0.25, 30.0), (1.0, 0.95, 5.0), (1.0, 1e-3, 10.0)])
def test_stoker_conserves_mass_and_momentum(hl, hr, t):
    x0 = 1000.0
    c = math.sqrt(G * hl)
    s = stoker_shock_speed(hl, hr)
    a, b = x0 - 1.5 * c * t, x0 + 1.5 * s * t
    initial_mass = hl * (x0 - a) + hr * (b - x0)
    impulse = 0.5 * G * (hl**2 - hr**2) * t       # net pressure force on the water between a and b, times t
    # fine grid, trapezoid rule (first order at the shock): 1e-6
    x = np.linspace(a, b, 2_000_001)
    sol = stoker(x, t, hl, hr, x0=x0)
    assert abs(np.trapezoid(sol.depth, x) - initial_mass) <= 1e-6 * initial_mass
    assert np.trapezoid(sol.depth * sol.velocity, x) == pytest.approx(impulse, rel=2e-6)
    # exact piecewise quadrature: round-off
    cuts = [a, x0 - c * t, x0 + sol.tail_speed * t, x0 + s * t, b]
    mass = piecewise_integral(lambda y: stoker(y, t, hl, hr, x0=x0).depth, cuts)
    momentum = piecewise_integral(lambda y: (lambda q: q.depth * q.velocity)(stoker(y, t, hl, hr, x0=x0)), cuts)
    assert mass == pytest.approx(initial_mass, rel=1e-13)
    assert momentum == pytest.approx(impulse, rel=1e-11)
    # the waves stay inside [a, b]: undisturbed states at both ends
    assert sol.depth[0] == hl and sol.depth[-1] == hr and sol.velocity[0] == 0 and sol.velocity[-1] == 0


def test_stoker_structure():
    hl, hr, t, x0 = 10.0, 1.0, 30.0, 500.0
    c = math.sqrt(G * hl)
    sol = stoker(np.array([0.0]), t, hl, hr, x0=x0)
    h2, u2, s = sol.middle_depth, sol.middle_velocity, sol.front_speed
    head, tail, shock = x0 - c * t, x0 + (u2 - math.sqrt(G * h2)) * t, x0 + s * t
    eps = 1e-6
    pts = np.array([head - eps, head + eps, 0.5 * (head + tail), tail - eps, tail + eps, shock - eps, shock + eps])
    p = stoker(pts, t, hl, hr, x0=x0)
    # rarefaction head at -sqrt(g hL) t: the depth leaves hL continuously there
    assert p.depth[0] == hl and p.velocity[0] == 0.0
    assert p.depth[1] == pytest.approx(hl, abs=1e-6) and p.depth[1] < hl
    # the fan: h = (2 c - xi)^2 / (9 g), u = 2/3 (xi + c), and there u - c(h) = xi (a C- characteristic fan)
    xi = (pts[2] - x0) / t
    assert p.depth[2] == pytest.approx((2 * c - xi) ** 2 / (9 * G), rel=1e-14)
    assert p.velocity[2] == pytest.approx(2 / 3 * (xi + c), rel=1e-14)
    assert p.velocity[2] + math.sqrt(G * p.depth[2]) == pytest.approx(xi + 2 * math.sqrt(G * p.depth[2]), rel=1e-12)
    assert p.velocity[2] - math.sqrt(G * p.depth[2]) == pytest.approx(xi, abs=1e-12)
    # the fan joins the middle state continuously at its tail
    assert p.depth[3] == pytest.approx(h2, abs=1e-6) and p.depth[4] == h2
    assert p.velocity[3] == pytest.approx(u2, abs=1e-6) and p.velocity[4] == u2
    # the shock: h2 then hR
    assert p.depth[5] == h2 and p.velocity[5] == u2
    assert p.depth[6] == hr and p.velocity[6] == 0.0
    # the Riemann invariant u + 2c is 2 c_L everywhere left of the shock
    left = stoker(np.linspace(head - 50, shock - 1e-3, 1001), t, hl, hr, x0=x0)
    assert np.allclose(left.velocity + 2 * np.sqrt(G * left.depth), 2 * c, rtol=1e-12, atol=0)


def test_ritter_front_mass_and_continuity():
    hl, t, x0 = 1.0, 10.0, 100.0
    c = math.sqrt(G * hl)
    front = x0 + 2 * c * t
    sol = ritter(np.array([front - 1e-9, front + 1e-9, x0 - c * t - 1e-9]), t, hl, x0=x0)
    assert sol.front_speed == pytest.approx(2 * c, rel=1e-15)
    assert sol.depth[0] == pytest.approx(0.0, abs=1e-12) and sol.depth[0] > 0
    assert sol.depth[1] == 0.0 and sol.velocity[1] == 0.0
    assert sol.velocity[0] == pytest.approx(2 * c, rel=1e-9)      # the front moves at 2 c_L
    assert sol.depth[2] == hl and sol.middle_depth == 0.0
    # at the dam the depth is 4/9 hL and the velocity 2/3 c_L (the classic critical section)
    at_dam = ritter(np.array([x0]), t, hl, x0=x0)
    assert at_dam.depth[0] == pytest.approx(4 / 9 * hl, rel=1e-14)
    assert at_dam.velocity[0] == pytest.approx(2 / 3 * c, rel=1e-14)
    # mass: fan integral by quadrature on a fine grid (continuous profile: trapezoid error ~ dx^2)
    a, b = x0 - 2 * c * t, x0 + 3 * c * t
    x = np.linspace(a, b, 1_000_001)
    s = ritter(x, t, hl, x0=x0)
    initial_mass = hl * (x0 - a)
    assert abs(np.trapezoid(s.depth, x) - initial_mass) <= 1e-6 * initial_mass
    # momentum: the impulse g hL^2 / 2 t
    assert np.trapezoid(s.depth * s.velocity, x) == pytest.approx(0.5 * G * hl**2 * t, rel=1e-6)
    cuts = [a, x0 - c * t, front, b]
    assert piecewise_integral(lambda y: ritter(y, t, hl, x0=x0).depth, cuts) == pytest.approx(initial_mass, rel=1e-13)
    # depth continuous: no jump anywhere on the fine grid larger than the slope allows
    assert np.max(np.abs(np.diff(s.depth))) <= 2 * (4 * c / (9 * G * t)) * (x[1] - x[0]) + 1e-15


def test_time_zero_is_the_initial_step():
    x = np.array([-3.0, -1e-9, 0.0, 1e-9, 3.0]) + 7.0
    for sol, hr in ((stoker(x, 0.0, 2.0, 0.5, x0=7.0), 0.5), (ritter(x, 0.0, 2.0, x0=7.0), 0.0)):
        assert sol.depth.tolist() == [2.0, 2.0, hr, hr, hr]
        assert np.all(sol.velocity == 0.0)


def test_invalid_depths_raise():
    for hl, hr in ((1.0, 1.0), (1.0, 2.0), (1.0, 0.0), (1.0, -0.5), (-1.0, -2.0)):
        with pytest.raises(ValueError):
            stoker_shock_speed(hl, hr)
        with pytest.raises(ValueError):
            stoker(np.zeros(3), 1.0, hl, hr)


def test_lake_at_rest():
    pts = np.array([[0.0, 0.0], [50.0, 0.0], [100.0, 0.0]])
    h, u = lake_at_rest(pts, lambda p: np.array([5.0, 20.0, 25.0]), 21.0)
    assert h.tolist() == [16.0, 1.0, 0.0] and u.shape == (3, 2) and np.all(u == 0)
