"""Analytic reference solutions (SPEC §6)."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit
from scipy.optimize import brentq


@dataclass(frozen=True)
class DamBreakSolution:
    """Depth and velocity of the 1D dam break at time t, with its wave speeds."""
    x: np.ndarray
    depth: np.ndarray
    velocity: np.ndarray
    head_speed: float       # rarefaction head, moving upstream (negative)
    tail_speed: float       # rarefaction tail (u2 - c2)
    front_speed: float      # shock speed S (Stoker) or dry front 2 c_L (Ritter)
    middle_depth: float     # h2 (0 for Ritter)
    middle_velocity: float


def stoker_shock_speed(h_left: float, h_right: float, g: float = 9.81) -> float:
    """Shock speed S of the wet-bed dam break: root of u2 + 2 c2 - 2 sqrt(g hL) = 0, (2.21)-(2.23)."""
    if not 0 < h_right < h_left:
        raise ValueError(f"need 0 < h_right < h_left, got {h_right}, {h_left}")
    c_left = math.sqrt(g * h_left)

    def residual(s):
        root = math.sqrt(1.0 + 8.0 * s * s / (g * h_right))
        h2 = 0.5 * h_right * (root - 1.0)
        u2 = s - g * h_right / (4.0 * s) * (1.0 + root)
        return u2 + 2.0 * math.sqrt(g * h2) - 2.0 * c_left

    lo = math.sqrt(g * h_right) * (1.0 + 1e-12)
    hi = lo
    while residual(hi) < 0:
        hi *= 2.0
    return brentq(residual, lo, hi, xtol=1e-14, rtol=1e-15, maxiter=200)


def stoker(x, t: float, h_left: float, h_right: float, x0: float = 0.0, g: float = 9.81) -> DamBreakSolution:
    """Stoker's wet-bed dam break at time t > 0 (h_left upstream, x < x0)."""
    x = np.asarray(x, dtype=float)
    c_left = math.sqrt(g * h_left)
    s = stoker_shock_speed(h_left, h_right, g)
    root = math.sqrt(1.0 + 8.0 * s * s / (g * h_right))
    h2 = 0.5 * h_right * (root - 1.0)
    u2 = s - g * h_right / (4.0 * s) * (1.0 + root)
    c2 = math.sqrt(g * h2)
    depth, velocity = _dam_break_profile(x, t, x0, g, c_left, h_left, u2 - c2, h2, u2, s, h_right)
    return DamBreakSolution(x, depth, velocity, -c_left, u2 - c2, s, h2, u2)


def ritter(x, t: float, h_left: float, x0: float = 0.0, g: float = 9.81) -> DamBreakSolution:
    """Ritter's dam break onto a dry bed: the fan reaches the front at x0 + 2 sqrt(g hL) t."""
    x = np.asarray(x, dtype=float)
    c_left = math.sqrt(g * h_left)
    front = 2.0 * c_left
    depth, velocity = _dam_break_profile(x, t, x0, g, c_left, h_left, front, 0.0, front, front, 0.0)
    return DamBreakSolution(x, depth, velocity, -c_left, front, front, 0.0, front)


def _dam_break_profile(x, t, x0, g, c_left, h_left, tail, h2, u2, front, h_right):
    if t <= 0:
        depth = np.where(x < x0, h_left, h_right)
        return depth, np.zeros_like(x)
    xi = (x - x0) / t
    depth = np.empty_like(x)
    velocity = np.zeros_like(x)
    left = xi <= -c_left
    fan = (xi > -c_left) & (xi <= tail)
    middle = (xi > tail) & (xi <= front)
    right = xi > front
    depth[left] = h_left
    depth[fan] = (2.0 * c_left - xi[fan]) ** 2 / (9.0 * g)
    velocity[fan] = 2.0 / 3.0 * (xi[fan] + c_left)
    depth[middle] = h2
    velocity[middle] = u2
    depth[right] = h_right
    return depth, velocity


def lake_at_rest(points, bed, level: float):
    """Depth max(level - z, 0) and zero velocity: the steady state a well-balanced scheme keeps."""
    z = bed(points)
    return np.maximum(level - z, 0.0), np.zeros((len(points), 2))


# --------------------------------------------------------------------------- radial dam break
@dataclass(frozen=True)
class RadialSolution:
    r: np.ndarray           # cell centres
    depth: np.ndarray
    velocity: np.ndarray    # radial velocity
    t: float


def radial_dambreak(t: float, radius: float, h_inside: float, h_outside: float, r_max: float,
                    cells: int = 4000, g: float = 9.81, cfl: float = 0.45) -> RadialSolution:
    """The cylindrical dam break by a fine 1D radial finite-volume solution (SPEC §6).

    Solves d(r h)/dt + d(r h u)/dr = 0 and d(r h u)/dt + d(r (h u^2 + g h^2/2))/dr = g h^2/2
    on [0, r_max] with HLL fluxes, minmod-limited linear reconstruction of h and u and
    Heun's (SSP-RK2) time stepping; a reflecting centre and a transmissive outer edge. With
    4000 cells to r_max the result is a reference for particle runs of any practical resolution.
    """
    if t <= 0:
        r = (np.arange(cells) + 0.5) * (r_max / cells)
        return RadialSolution(r, np.where(r < radius, h_inside, h_outside), np.zeros(cells), 0.0)
    return RadialSolution(*_radial_fv(float(t), float(radius), float(h_inside), float(h_outside), float(r_max),
                                      int(cells), float(g), float(cfl)), float(t))


@njit(cache=True)
def _radial_fv(t_end, radius, h_in, h_out, r_max, n, g, cfl):
    dr = r_max / n
    r = (np.arange(n) + 0.5) * dr
    faces = np.arange(n + 1) * dr
    h = np.where(r < radius, h_in, h_out)
    q = np.zeros(n)                        # h u
    t = 0.0
    while t < t_end:
        u = q / h
        smax = np.max(np.abs(u) + np.sqrt(g * h))
        dt = min(cfl * dr / smax, t_end - t)
        h1, q1 = _radial_stage(h, q, r, faces, dr, dt, g)
        h2, q2 = _radial_stage(h1, q1, r, faces, dr, dt, g)
        h = 0.5 * (h + h2)
        q = 0.5 * (q + q2)
        t += dt
    return r, h, q / h


@njit(cache=True)
def _minmod(a, b):
    if a * b <= 0.0:
        return 0.0
    return a if abs(a) < abs(b) else b


@njit(cache=True)
def _radial_stage(h, q, r, faces, dr, dt, g):
    n = h.shape[0]
    u = q / h
    dh = np.zeros(n)
    du = np.zeros(n)
    for i in range(1, n - 1):
        dh[i] = _minmod(h[i] - h[i - 1], h[i + 1] - h[i])
        du[i] = _minmod(u[i] - u[i - 1], u[i + 1] - u[i])
    fh = np.zeros(n + 1)
    fq = np.zeros(n + 1)
    for f in range(1, n + 1):          # face f between cells f - 1 and f; the centre face f = 0 carries nothing
        hl = h[f - 1] + 0.5 * dh[f - 1]
        ul = u[f - 1] + 0.5 * du[f - 1]
        if f < n:
            hr = h[f] - 0.5 * dh[f]
            ur = u[f] - 0.5 * du[f]
        else:                          # transmissive outer boundary
            hr, ur = hl, ul
        cl, cr = np.sqrt(g * hl), np.sqrt(g * hr)
        sl = min(ul - cl, ur - cr)
        sr = max(ul + cl, ur + cr)
        fl_h, fr_h = hl * ul, hr * ur
        fl_q, fr_q = hl * ul * ul + 0.5 * g * hl * hl, hr * ur * ur + 0.5 * g * hr * hr
        if sl >= 0.0:
            fh[f], fq[f] = fl_h, fl_q
        elif sr <= 0.0:
            fh[f], fq[f] = fr_h, fr_q
        else:
            fh[f] = (sr * fl_h - sl * fr_h + sl * sr * (hr - hl)) / (sr - sl)
            fq[f] = (sr * fl_q - sl * fr_q + sl * sr * (hr * ur - hl * ul)) / (sr - sl)
    hn = np.empty(n)
    qn = np.empty(n)
    for i in range(n):
        area = r[i] * dr               # cell volume per radian
        hn[i] = h[i] - dt / area * (faces[i + 1] * fh[i + 1] - faces[i] * fh[i])
        # pressure at the faces times the face "length" r, plus the hoop source g h^2/2 dr
        qn[i] = q[i] - dt / area * (faces[i + 1] * fq[i + 1] - faces[i] * fq[i]) + dt * 0.5 * g * h[i] * h[i] / r[i]
    return hn, qn
