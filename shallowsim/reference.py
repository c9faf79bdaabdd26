"""Analytic reference solutions (SPEC §6)."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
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
