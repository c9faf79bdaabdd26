"""Smoothing kernels (shallowsim/sph/kernels.py, SPEC §2): normalisation, support, derivative, shape."""
import math

import numpy as np
import pytest
from scipy.integrate import quad

from shallowsim.sph import kernels as K

ALL = ["gaussian", "gaussian_truncated", "cubic_spline", "wendland_c2", "wendland_c4"]
# (kernel, kappa): the Gaussians at the source's kappa = 2 and at kappa = 3; kappa is ignored by the compact kernels
CASES = [("gaussian", 2.0), ("gaussian", 3.0), ("gaussian_truncated", 2.0), ("gaussian_truncated", 3.0),
         ("cubic_spline", 2.0), ("wendland_c2", 2.0), ("wendland_c4", 2.0)]
L = 0.625  # smoothing length, not 1, but exact in binary so that r = kappa * L gives q = kappa exactly


def W(name, r, dim, kappa, l=L):
    return K.kernel_values(K.KERNELS[name], np.asarray(r, dtype=float), l, dim, kappa)


def expected_mass(name, dim, kappa):
    if name == "gaussian_truncated":           # the source's cut Gaussian, not renormalised
        return math.erf(kappa) if dim == 1 else 1.0 - math.exp(-kappa * kappa)
    return 1.0


def test_supports():
    assert K.support(K.GAUSSIAN, 2.0) == 2.0
    assert K.support(K.GAUSSIAN, 3.0) == 3.0
    assert K.support(K.GAUSSIAN_TRUNCATED, 3.0) == 3.0
    assert K.support(K.CUBIC_SPLINE, 3.0) == 2.0
    assert K.support(K.WENDLAND_C2, 3.0) == 2.0
    assert K.support(K.WENDLAND_C4, 3.0) == 2.0
    assert K.shift(K.GAUSSIAN, 2.0) == pytest.approx(math.exp(-4.0), rel=1e-15)
    assert K.shift(K.GAUSSIAN_TRUNCATED, 2.0) == 0.0
    assert K.shift(K.CUBIC_SPLINE, 2.0) == 0.0


@pytest.mark.parametrize("name,kappa", CASES)
@pytest.mark.parametrize("dim", [1, 2])
def test_integral(name, kappa, dim):
    sup = K.support(K.KERNELS[name], kappa) * L

    def f(r):
        w = float(W(name, [r], dim, kappa)[0][0])
        return 2.0 * w if dim == 1 else 2.0 * math.pi * r * w

    # split at q = 1 where the cubic spline changes branch
    pieces = [(0.0, min(L, sup)), (min(L, sup), sup)]
    total = sum(quad(f, a, b, epsabs=1e-14, epsrel=1e-13, limit=200)[0] for a, b in pieces)
    assert total == pytest.approx(expected_mass(name, dim, kappa), abs=1e-10)


def test_truncated_gaussian_underweights_by_the_tail():
    # the defect SPEC §2 attributes to the source's kernel: about 0.5 % of the mass missing in 1D at kappa = 2
    assert 1.0 - expected_mass("gaussian_truncated", 1, 2.0) == pytest.approx(math.erfc(2.0), rel=1e-12)
    r = np.array([0.0, 0.3, 1.1]) * L
    w_src = W("gaussian_truncated", r, 1, 2.0)[0]
    assert np.allclose(w_src, np.exp(-(r / L) ** 2) / (L * math.sqrt(math.pi)), rtol=1e-10, atol=0)


@pytest.mark.parametrize("name,kappa", CASES)
@pytest.mark.parametrize("dim", [1, 2])
def test_vanishes_at_and_beyond_support(name, kappa, dim):
    sup = K.support(K.KERNELS[name], kappa) * L
    w, dw = W(name, sup * np.array([1.0, 1.0 + 1e-12, 1.01, 1.5, 3.0]), dim, kappa)
    assert np.all(w == 0.0) and np.all(dw == 0.0)
    # just inside the support: W > 0
    w_in, _ = W(name, [sup * (1 - 1e-3)], dim, kappa)
    assert w_in[0] > 0.0


@pytest.mark.parametrize("kappa", [2.0, 3.0])
@pytest.mark.parametrize("dim", [1, 2])
def test_shifted_gaussian_is_continuous_at_cutoff(kappa, dim):
    sup = kappa * L
    w0 = W("gaussian", [0.0], dim, kappa)[0][0]
    eps = 1e-7
    w_in = W("gaussian", [sup * (1 - eps)], dim, kappa)[0][0]
    # W(sup - d) ~ |W'(sup)| d: goes to zero with the distance to the cut-off
    slope = 2 * kappa * math.exp(-kappa * kappa) * K.normalisation(K.GAUSSIAN, dim, kappa) / L ** (dim + 1)
    assert w_in == pytest.approx(slope * sup * eps, rel=1e-3)
    assert w_in < 1e-6 * w0
    # whereas the source's cut Gaussian jumps there by exp(-kappa^2) / (l sqrt(pi))^d
    jump = W("gaussian_truncated", [sup * (1 - 1e-12)], dim, kappa)[0][0]
    assert jump == pytest.approx(math.exp(-kappa * kappa) / (L * math.sqrt(math.pi)) ** dim, rel=1e-9)


@pytest.mark.parametrize("name,kappa", CASES)
@pytest.mark.parametrize("dim", [1, 2])
def test_derivative_matches_finite_difference(name, kappa, dim):
    sup = K.support(K.KERNELS[name], kappa) * L
    # avoid q = 1 (cubic spline third derivative jump is harmless, but keep away from branch points) and r = 0
    r = np.linspace(0.02, 0.98, 37) * sup
    r = r[np.abs(r - L) > 5e-3 * L]
    # fourth-order central difference; h not too small: exp_neg is a table + cubic with ~1e-11 relative jumps
    h = 1e-3 * L
    _, dw = W(name, r, dim, kappa)
    w1p, w1m, w2p, w2m = (W(name, r + s, dim, kappa)[0] for s in (h, -h, 2 * h, -2 * h))
    fd = (8 * (w1p - w1m) - (w2p - w2m)) / (12 * h)
    scale = W(name, [0.0], dim, kappa)[0][0] / L
    assert np.max(np.abs(dw - fd)) <= 1e-8 * scale
    # a kernel-independent sanity check of the test itself: the derivative is not identically zero
    assert np.max(np.abs(dw)) > 0.1 * scale
    # dW/dr = 0 at r = 0 (smooth kernels)
    assert W(name, [0.0], dim, kappa)[1][0] == 0.0


@pytest.mark.parametrize("name,kappa", CASES)
@pytest.mark.parametrize("dim", [1, 2])
def test_positive_and_decreasing_inside(name, kappa, dim):
    sup = K.support(K.KERNELS[name], kappa) * L
    r = np.linspace(0.0, sup, 2001)[:-1]
    w, dw = W(name, r, dim, kappa)
    assert np.all(w > 0.0)
    assert np.all(np.diff(w) < 0.0)
    assert np.all(dw[1:] < 0.0)


def test_closed_forms():
    """Spot values against the textbook formulas (M4 spline, Wendland C2, shifted Gaussian)."""
    q = np.array([0.0, 0.5, 1.0, 1.5, 1.9])
    r = q * L
    m4 = np.where(q < 1, 1 - 1.5 * q**2 + 0.75 * q**3, 0.25 * (2 - q) ** 3)
    assert np.allclose(W("cubic_spline", r, 1, 2.0)[0], 2 / 3 * m4 / L, rtol=1e-13, atol=0)
    assert np.allclose(W("cubic_spline", r, 2, 2.0)[0], 10 / (7 * math.pi) * m4 / L**2, rtol=1e-13, atol=0)
    t = 1 - q / 2
    assert np.allclose(W("wendland_c2", r, 1, 2.0)[0], 5 / 8 * t**3 * (1.5 * q + 1) / L, rtol=1e-13, atol=0)
    assert np.allclose(W("wendland_c2", r, 2, 2.0)[0], 7 / (4 * math.pi) * t**4 * (2 * q + 1) / L**2,
                       rtol=1e-13, atol=0)
    # Wendland C4 in s = r / (2 l): 3 / (2 H) (1 - s)^5 (1 + 5 s + 8 s^2) in 1D, 9 / (pi H^2) (1 - s)^6
    # (1 + 6 s + 35 s^2 / 3) in 2D, H = 2 l
    s = q / 2
    assert np.allclose(W("wendland_c4", r, 1, 2.0)[0], 3 / (4 * L) * (1 - s)**5 * (1 + 5 * s + 8 * s**2),
                       rtol=1e-13, atol=0)
    assert np.allclose(W("wendland_c4", r, 2, 2.0)[0],
                       9 / (4 * math.pi * L**2) * (1 - s)**6 * (1 + 6 * s + 35 / 3 * s**2), rtol=1e-13, atol=0)
    g = np.exp(-q**2) - math.exp(-4.0)
    n1 = 1 / (math.sqrt(math.pi) * math.erf(2.0) - 4 * math.exp(-4.0))
    assert np.allclose(W("gaussian", r, 1, 2.0)[0], n1 * g / L, rtol=1e-9, atol=0)


def test_kernel_values_keeps_shape():
    r = np.linspace(0, 2, 12).reshape(3, 4)
    w, dw = W("wendland_c2", r, 2, 2.0)
    assert w.shape == (3, 4) and dw.shape == (3, 4)


def test_unknown_kernel_raises():
    with pytest.raises(ValueError):
        K.normalisation(99, 1, 2.0)


def test_exp_neg_accuracy():
    s = np.concatenate([np.linspace(0.0, 25.0, 200_001), [0.0, 1 / 256, 1e-300, 24.999999, 25.0],
                        np.random.default_rng(1).uniform(0, 25, 20_000)])
    got = np.array([K.exp_neg(v) for v in s])
    ref = np.array([math.exp(-v) for v in s])
    assert np.max(np.abs(got / ref - 1.0)) <= 1e-10
    assert K.exp_neg(0.0) == 1.0


@pytest.mark.parametrize("name,kappa", CASES)
@pytest.mark.parametrize("dim", [1, 2])
def test_branch_free_form_matches_the_kernel(name, kappa, dim):
    """kernel_f_qdf (the summation's vectorised loop) gives f and q f' of kernel_q2 to round-off, zero at
    and beyond the support, including q = 0 and the cubic spline's knot at q = 1."""
    kind = K.KERNELS[name]
    sup, sh = K.support(kind, kappa), K.shift(kind, kappa)
    q = np.concatenate([np.linspace(0.0, sup + 1.0, 2001), [1.0, sup, sup * (1 - 1e-12), 5.5]])
    for qk in q:
        f, g_over_q = K.kernel_q2(kind, qk * qk, dim, sup, sh)
        f2, q_df = K.kernel_f_qdf(kind, qk * qk, dim, sup, sh)
        assert f2 == pytest.approx(f, rel=1e-12, abs=1e-14)
        assert q_df == pytest.approx(qk * qk * g_over_q, rel=1e-12, abs=1e-14)
        if qk >= sup:
            assert f2 == 0.0 and q_df == 0.0
