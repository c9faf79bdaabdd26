"""Smoothing kernels W(r, l) in 1D and 2D (SPEC §2).

Every kernel is written as W(r, l) = norm_d * f(q) / l**d with q = r / l and
compact support q < support. `kernel_q2` returns (f, f'(q)/q) from q^2; the
normalisation constants are computed here once, so the compiled loops only multiply.
"""
from __future__ import annotations

import math

import numpy as np
from ..compiled import njit

GAUSSIAN = 0            # Gaussian shifted to zero at q = kappa and renormalised
GAUSSIAN_TRUNCATED = 1  # the source's Gaussian (5.32), cut at kappa, not renormalised
CUBIC_SPLINE = 2        # standard normalised M4 cubic spline, support 2 (SPEC §2 [resolved])
WENDLAND_C2 = 3         # Wendland C2, support 2
WENDLAND_C4 = 4         # Wendland C4, support 2

KERNELS = {
    "gaussian": GAUSSIAN,
    "gaussian_truncated": GAUSSIAN_TRUNCATED,
    "cubic_spline": CUBIC_SPLINE,
    "wendland_c2": WENDLAND_C2,
    "wendland_c4": WENDLAND_C4,
}


def support(kind: int, kappa: float) -> float:
    """Support radius in units of the smoothing length."""
    return kappa if kind in (GAUSSIAN, GAUSSIAN_TRUNCATED) else 2.0


def normalisation(kind: int, dim: int, kappa: float) -> float:
    """norm_d such that the integral of norm_d f(|x|) over R^d is one (except the truncated Gaussian)."""
    if kind == GAUSSIAN:
        tail = math.exp(-kappa * kappa)
        if dim == 1:
            return 1.0 / (math.sqrt(math.pi) * math.erf(kappa) - 2.0 * kappa * tail)
        return 1.0 / (math.pi * (1.0 - (1.0 + kappa * kappa) * tail))
    if kind == GAUSSIAN_TRUNCATED:
        return 1.0 / math.sqrt(math.pi) ** dim
    if kind == CUBIC_SPLINE:
        return 2.0 / 3.0 if dim == 1 else 10.0 / (7.0 * math.pi)
    if kind == WENDLAND_C2:
        return 5.0 / 8.0 if dim == 1 else 7.0 / (4.0 * math.pi)
    if kind == WENDLAND_C4:
        return 3.0 / 4.0 if dim == 1 else 9.0 / (4.0 * math.pi)
    raise ValueError(f"unknown kernel {kind}")


# exp(-s) = exp(-k/256) exp(-d), d < 1/256: a table lookup and a cubic, relative error < 2e-11,
# about twice as fast as libm's exp in the pair loops (s <= 25 covers kappa <= 5)
_EXP_STEP = 256.0
_EXP_TABLE = np.exp(-np.arange(int(25 * _EXP_STEP) + 2) / _EXP_STEP)


@njit(cache=True, inline="always")
def exp_neg(s):
    """exp(-s) for 0 <= s <= 25."""
    t = s * _EXP_STEP
    k = int(t)
    d = (t - k) * (1.0 / _EXP_STEP)
    return _EXP_TABLE[k] * (1.0 - d * (1.0 - d * (0.5 - d * (1.0 / 6.0))))


def shift(kind: int, kappa: float) -> float:
    """Constant subtracted from the Gaussian so that it vanishes at its cut-off."""
    return float(exp_neg(kappa * kappa)) if kind == GAUSSIAN else 0.0  # same exp as W: exactly 0 at the cut


@njit(cache=True, inline="always")
def kernel_q2(kind, q2, dim, support, shift):
    """Kernel shape from q^2: (f(q), f'(q) / q), zero outside the support.

    Written in q^2 so the Gaussian needs no square root at all: the gradient is
    grad_i W = norm / l^(dim + 2) * (f'/q) * (x_i - x_j), and q f' = q^2 (f'/q).
    `shift` is exp(-kappa^2) for the shifted Gaussian, 0 otherwise.
    """
    if kind == GAUSSIAN or kind == GAUSSIAN_TRUNCATED:
        if q2 >= support * support:
            return 0.0, 0.0
        e = exp_neg(q2)
        return e - shift, -2.0 * e
    if q2 >= 4.0:
        return 0.0, 0.0
    q = math.sqrt(q2)
    if kind == CUBIC_SPLINE:
        if q < 1.0:
            return 1.0 - 1.5 * q2 + 0.75 * q2 * q, -3.0 + 2.25 * q
        t = 2.0 - q
        return 0.25 * t * t * t, -0.75 * t * t / q
    return _wendland(kind, 1.0 - 0.5 * q, q, dim)


@njit(cache=True, inline="always")
def _wendland(kind, t, q, dim):
    """Wendland C2 / C4 from t = 1 - q/2 >= 0: (f(q), f'(q) / q)."""
    if kind == WENDLAND_C4:   # 1D t^5 (1 + 5q/2 + 2q^2), 2D t^6 (1 + 3q + 35q^2/12)
        t2 = t * t
        t4 = t2 * t2
        if dim == 1:
            return t4 * t * (1.0 + q * (2.5 + 2.0 * q)), -3.5 * t4 * (1.0 + 2.0 * q)
        return t4 * t2 * (1.0 + q * (3.0 + (35.0 / 12.0) * q)), -(14.0 / 3.0) * t4 * t * (1.0 + 2.5 * q)
    if dim == 1:
        return t * t * t * (1.5 * q + 1.0), -3.0 * t * t
    t3 = t * t * t
    return t3 * t * (2.0 * q + 1.0), -5.0 * t3


@njit(cache=True, inline="always")
def kernel_f_qdf(kind, q2, dim, support, shift):
    """(f(q), q f'(q)) from q^2 without branches on q, zero outside the support: the summation's
    inner loop, which then vectorises (see pairs._gather_sums)."""
    if kind == GAUSSIAN or kind == GAUSSIAN_TRUNCATED:
        inside = 1.0 if q2 < support * support else 0.0
        e = exp_neg(min(q2, 25.0))
        return inside * (e - shift), inside * (-2.0 * q2 * e)
    q = math.sqrt(q2)
    if kind == CUBIC_SPLINE:   # 0.25 (2 - q)+^3 - (1 - q)+^3
        outer = max(2.0 - q, 0.0)
        inner = max(1.0 - q, 0.0)
        return (0.25 * outer * outer * outer - inner * inner * inner,
                q * (3.0 * inner * inner - 0.75 * outer * outer))
    f, df_q = _wendland(kind, max(1.0 - 0.5 * q, 0.0), q, dim)
    return f, df_q * q2


def kernel_values(kind: int, r: np.ndarray, l: float, dim: int, kappa: float = 2.0):
    """W(r, l) and dW/dr for an array of distances, through the compiled kernel (for tests)."""
    norm = normalisation(kind, dim, kappa)
    sup, sh = support(kind, kappa), shift(kind, kappa)
    q = np.asarray(r, dtype=float).ravel() / l
    w = np.empty_like(q)
    dw = np.empty_like(q)
    for k, qk in enumerate(q):
        f, g_over_q = kernel_q2(kind, qk * qk, dim, sup, sh)
        w[k] = f
        dw[k] = g_over_q * qk      # f'(q)
    shape = np.shape(r)
    return (norm * w / l**dim).reshape(shape), (norm * dw / l ** (dim + 1)).reshape(shape)
