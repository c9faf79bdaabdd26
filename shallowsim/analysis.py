"""Error measures against reference solutions.

The dam-break measure (issue 2): on the window spanned by the waves,
W = [x0 - 1.2 sqrt(g hL) t, x0 + 1.2 S t],

    E1 = int_W |h - h_ref| dx / int_W |h_ref - h_R| dx,

with h sampled along a line through the method's own depth field (`sample`).
"""
from __future__ import annotations

import math
from typing import Callable

import numpy as np

from . import reference

Sampler = Callable[[np.ndarray], np.ndarray]   # (M, 2) points -> (M,) depth


def dambreak_solution(kind: str, params: dict, g: float, t: float, x: np.ndarray):
    if kind == "stoker":
        return reference.stoker(x, t, params["upstream"], params["downstream"], params["position"], g)
    return reference.ritter(x, t, params["upstream"], params["position"], g)


def dambreak_window(kind: str, params: dict, g: float, t: float) -> tuple[float, float]:
    sol = dambreak_solution(kind, params, g, t, np.zeros(1))
    x0 = params["position"]
    return x0 - 1.2 * math.sqrt(g * params["upstream"]) * t, x0 + 1.2 * sol.front_speed * t


def e1_on_line(sample: Sampler, kind: str, params: dict, g: float, t: float, y: float = 0.0,
               n: int = 4001, window: tuple[float, float] | None = None) -> float:
    """Windowed, normalised L1 error of the depth along the line y = const."""
    lo, hi = window or dambreak_window(kind, params, g, t)
    x = np.linspace(lo, hi, n)
    h = sample(np.column_stack([x, np.full(n, y)]))
    ref = dambreak_solution(kind, params, g, t, x).depth
    return float(np.trapezoid(np.abs(h - ref), x) / np.trapezoid(np.abs(ref - params["downstream"]), x))


def cross_channel_deviation(sample: Sampler, kind: str, params: dict, g: float, t: float,
                            y_range: tuple[float, float], strips: int = 5, n: int = 2001) -> float:
    """Largest deviation of a strip's depth profile from the mean profile, normalised as E1.

    The width is cut into `strips` equal strips; each strip's profile is the depth on
    its centre line. A symmetric solution gives zero.
    """
    lo, hi = dambreak_window(kind, params, g, t)
    x = np.linspace(lo, hi, n)
    y0, y1 = y_range
    centres = y0 + (np.arange(strips) + 0.5) * (y1 - y0) / strips
    profiles = np.array([sample(np.column_stack([x, np.full(n, yc)])) for yc in centres])
    mean = profiles.mean(axis=0)
    ref = dambreak_solution(kind, params, g, t, x).depth
    scale = np.trapezoid(np.abs(ref - params["downstream"]), x)
    return float(max(np.trapezoid(np.abs(p - mean), x) for p in profiles) / scale)


def observed_order(spacings, errors) -> float:
    """Least-squares slope of log(error) against log(spacing)."""
    return float(np.polyfit(np.log(np.asarray(spacings)), np.log(np.asarray(errors)), 1)[0])


def reference_errors(case, solver, state) -> dict:
    """The error figures of a finished run against the case's reference (empty when it has none)."""
    ref = case.reference
    if ref is None:
        return {}
    t = state.time
    if ref.kind == "lake_at_rest":
        level = ref.params["level"]
        return {"reference": "lake_at_rest", "max_speed": float(np.max(state.speed)),
                "max_free_surface_deviation": float(np.max(np.abs(state.free_surface - level)))}
    if t <= 0:
        return {}
    lo, hi = case.domain.bounds
    y_axis = ref.params.get("axis_y")
    if y_axis is None:
        y_axis = 0.5 * (lo[1] + hi[1])
    sample = solver.sample_depth
    sample_fn = lambda pts: sample(state, pts)  # noqa: E731
    out = {"reference": ref.kind, "E1_axis": e1_on_line(sample_fn, ref.kind, ref.params, case.g, t, y_axis)}
    if case.dim == 2:
        out["cross_channel_deviation"] = cross_channel_deviation(sample_fn, ref.kind, ref.params, case.g, t,
                                                                 (lo[1], hi[1]))
    return out
