"""Error measures against reference solutions.

The dam-break measure (issue 2): on the window spanned by the waves,
W = [x0 - 1.2 sqrt(g hL) t, x0 + 1.2 S t],

    E1 = int_W |h - h_ref| dx / int_W |h_ref - h_R| dx,

with h sampled along a line through the method's own depth field (`sample`).

Every reference also gives the norms of the depth error e = h - h_ref on its samples
(issue 5), weighted by the samples' share of the line, ray or particle area:
L1 = sum w |e|, L2 = sqrt(sum w e^2), Linf = max |e| (metres), with sum w = 1:

* stoker, ritter: the axis over the E1 window, and the total variation of the depth there
  (TV_axis; TV_reference is the exact profile's, h_L - h_R since it is monotone);
* lake_at_rest: the free surface against the level at the particles (weights: particle areas);
* radial: 8 rays from the column's centre to 0.95 of the nearest wall against the 1D radial
  solution, with E1 = sum int |h - h_ref| dr / sum int |h_ref - h_outside| dr and the rays'
  spread (largest L1 deviation of one ray from their mean, normalised as E1); and the Eulerian
  peer's measure (SPEC §7), `perturbation_L1`: the rays at 0 and 45 degrees, r in [0, 45 m] (at most
  0.95 of the wall distance), sum |h - h_ref| / sum |h_ref - h_outside|, the larger of the two;
* bump: the axis against the steady solution, with E1 = int |h - h_ref| / int h_ref;
* thacker (a moving shoreline, SPEC §6): at every output time, on a 200 x 200 grid over the domain,
  the depth L1 relative to the water, sum |h - h_ref| / sum h_ref (also E1); the particles' velocity
  error sum V |u - u_ref| / (sum V eta omega); the distance of the water's centroid sum V x / sum V
  from the exact one. The summary keeps the worst of the output times and every one in `history`.
"""
from __future__ import annotations

import math
from typing import Callable

import numpy as np

from . import reference
from .fields import Bump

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


TIME_RESOLVED = ("thacker",)   # references measured at every output time, not only at the end


def tracks_history(case) -> bool:
    return case.reference is not None and case.reference.kind in TIME_RESOLVED


def worst_of(history: list[dict]) -> dict:
    """The largest value of each figure over the output times, with the whole history."""
    keys = [k for k, v in history[0].items() if isinstance(v, float) and k != "time"]
    out = {k: max(h[k] for h in history) for k in keys}
    return {"reference": history[0].get("reference"), **out, "history": history}


def reference_errors(case, solver, state) -> dict:
    """The error figures of a finished run against the case's reference (empty when it has none)."""
    ref = case.reference
    if ref is None:
        return {}
    t = state.time
    if ref.kind == "thacker":
        return {"reference": "thacker", "time": float(t), **thacker_errors(lambda pts: solver.sample_depth(state, pts),
                                                                       state, case, t)}
    if ref.kind == "lake_at_rest":
        level = ref.params["level"]
        out = {"reference": "lake_at_rest", "max_speed": float(np.max(state.speed)),
               "max_free_surface_deviation": float(np.max(np.abs(state.free_surface - level)))}
        area = state.volume / np.maximum(state.depth, 1e-300)
        out.update(norms(state.free_surface - level, area))
        return out
    if t <= 0:
        return {}
    sample = solver.sample_depth
    sample_fn = lambda pts: sample(state, pts)  # noqa: E731
    if ref.kind == "radial":
        return {"reference": "radial", **radial_errors(sample_fn, case, t)}
    if ref.kind == "bump":
        x, points = axis_line(case, 2001)
        h, h_ref = sample_fn(points), reference_depth(case, t, points)
        return {"reference": "bump", "E1": float(np.trapezoid(np.abs(h - h_ref), x) / np.trapezoid(h_ref, x)),
                **norms(h - h_ref, trapezoid_weights(x))}
    lo, hi = case.domain.bounds
    y_axis = axis_y(case)
    out = {"reference": ref.kind, "E1_axis": e1_on_line(sample_fn, ref.kind, ref.params, case.g, t, y_axis)}
    if case.dim == 2:
        out["cross_channel_deviation"] = cross_channel_deviation(sample_fn, ref.kind, ref.params, case.g, t,
                                                                 (lo[1], hi[1]))
    w_lo, w_hi = dambreak_window(ref.kind, ref.params, case.g, t)
    x = np.linspace(w_lo, w_hi, 4001)           # the E1 samples
    h = sample_fn(np.column_stack([x, np.full(len(x), y_axis)]))
    exact = dambreak_solution(ref.kind, ref.params, case.g, t, x).depth
    out.update(norms(h - exact, trapezoid_weights(x)))
    # total variation on the axis: above the exact profile's, by twice the amplitude of any wiggle
    out["TV_axis"] = float(np.sum(np.abs(np.diff(h))))
    out["TV_reference"] = float(np.sum(np.abs(np.diff(exact))))
    return out


def thacker_errors(sample: Sampler, state, case, t: float, n: int = 200) -> dict:
    """Depth, velocity and centroid errors against Thacker's planar solution at time t."""
    p = case.reference.params
    lo, hi = case.domain.bounds
    xs = lo[0] + (np.arange(n) + 0.5) * (hi[0] - lo[0]) / n
    ys = lo[1] + (np.arange(n) + 0.5) * (hi[1] - lo[1]) / n
    grid = np.column_stack([np.repeat(xs, n), np.tile(ys, n)])
    exact = reference.thacker_planar(grid, t, p["center"], p["h0"], p["a"], p["eta"], case.g)
    h = sample(grid)
    water = state.fluid & (state.volume > 0)
    volume = state.volume[water]
    speed_scale = p["eta"] * exact.omega
    velocity_error = np.linalg.norm(state.velocity[water] - exact.velocity[None, :], axis=1)
    centroid = volume @ state.position[water] / np.sum(volume)
    return {"E1": float(np.sum(np.abs(h - exact.depth)) / np.sum(exact.depth)),
            "velocity_error": float(volume @ velocity_error / (np.sum(volume) * speed_scale)),
            "centroid_error": float(np.linalg.norm(centroid - exact.centre)),
            **norms(h - exact.depth)}


# --------------------------------------------------------------------------- norms and reference fields
def norms(error, weights=None) -> dict:
    """L1, L2 (weighted means, weights normalised to sum 1) and Linf of an error sample."""
    e = np.asarray(error, dtype=float)
    w = np.ones_like(e) if weights is None else np.asarray(weights, dtype=float)
    total = float(np.sum(w))
    w = w / total if total > 0 else np.full_like(e, 1.0 / max(len(e), 1))   # a window of zero width (t = 0+)
    return {"L1": float(np.sum(w * np.abs(e))), "L2": float(np.sqrt(np.sum(w * e * e))),
            "Linf": float(np.max(np.abs(e)))}


def trapezoid_weights(x) -> np.ndarray:
    """Weights of the trapezoidal rule on the increasing samples x."""
    x = np.asarray(x, dtype=float)
    w = np.zeros_like(x)
    dx = np.diff(x)
    w[:-1] += 0.5 * dx
    w[1:] += 0.5 * dx
    return w


def axis_y(case) -> float:
    """The y of the line the depth is compared on: reference.axis_y, else the domain's mid-height."""
    lo, hi = case.domain.bounds
    given = case.reference.params.get("axis_y") if case.reference is not None else None
    return float(given) if given is not None else 0.5 * (lo[1] + hi[1])


def axis_line(case, n: int = 2001):
    """x samples across the domain's extent on the comparison axis, and the (n, 2) points."""
    lo, hi = case.domain.bounds
    x = np.linspace(lo[0], hi[0], n)
    if case.reference is not None and case.reference.kind == "radial":
        y = case.reference.params["center"][1]
    else:
        y = axis_y(case) if case.dim == 2 else 0.0
    return x, np.column_stack([x, np.full(n, y)])


def _wall_distance(domain, point) -> float:
    v = np.asarray(domain.vertices, dtype=float)
    a, b = v, np.roll(v, -1, axis=0)
    ab = b - a
    s = np.clip(np.einsum("ij,ij->i", point[None, :] - a, ab) / np.einsum("ij,ij->i", ab, ab), 0.0, 1.0)
    return float(np.min(np.linalg.norm(a + s[:, None] * ab - point[None, :], axis=1)))


def radial_solution(case, t: float):
    """The 1D radial reference of a case with reference radial, at time t (computed once, cached)."""
    p = case.reference.params
    center = np.asarray(p["center"], dtype=float)
    r_max = p.get("r_max")
    if r_max is None:
        r_max = float(np.max(np.linalg.norm(np.asarray(case.domain.vertices) - center[None, :], axis=1)))
    return reference.radial_dambreak_cached(t, p["radius"], p["inside"], p["outside"], r_max,
                                            cells=p.get("cells", 4000), g=case.g)


def radial_errors(sample: Sampler, case, t: float, rays: int = 8, n: int = 801) -> dict:
    p = case.reference.params
    center = np.asarray(p["center"], dtype=float)
    sol = radial_solution(case, t)
    r = np.linspace(0.0, 0.95 * _wall_distance(case.domain, center), n)
    ref = np.interp(r, sol.r, sol.depth)
    angles = 2.0 * np.pi * np.arange(rays) / rays
    profiles = np.array([sample(center[None, :] + r[:, None] * np.array([[math.cos(a), math.sin(a)]]))
                         for a in angles])
    scale = rays * np.trapezoid(np.abs(ref - p["outside"]), r)
    mean = profiles.mean(axis=0)
    w = trapezoid_weights(r)
    return {"E1": float(sum(np.trapezoid(np.abs(h - ref), r) for h in profiles) / scale),
            "ray_spread": float(rays * max(np.trapezoid(np.abs(h - mean), r) for h in profiles) / scale),
            "perturbation_L1": perturbation_l1(sample, case, sol, center, r[-1]),
            **norms((profiles - ref[None, :]).ravel(), np.tile(w, rays))}


def perturbation_l1(sample: Sampler, case, sol, center: np.ndarray, r_limit: float, n: int = 600) -> float:
    """The peer's cylinder measure: rays at 0 and 45 degrees to 45 m, sum |h - h_ref| / sum |h_ref - h_out|."""
    r = np.linspace(0.0, min(45.0, r_limit), n)
    ref = np.interp(r, sol.r, sol.depth)
    scale = np.sum(np.abs(ref - case.reference.params["outside"]))
    out = 0.0
    for angle in (0.0, 0.25 * math.pi):
        h = sample(center[None, :] + r[:, None] * np.array([[math.cos(angle), math.sin(angle)]]))
        out = max(out, float(np.sum(np.abs(h - ref)) / scale))
    return out


def bump_params(case) -> dict:
    """The bump reference's parameters with the case's bed (a `bump` bed) and outflow position."""
    p = dict(case.reference.params)
    bed = case.bed
    if isinstance(bed, Bump) and np.atleast_1d(bed.center).size == 1:
        p.update(center=float(np.atleast_1d(bed.center)[0]), height=bed.height, half_width=bed.half_width)
    p["length"] = float(case.domain.bounds[1][0])
    return p


def reference_depth(case, t: float, points) -> np.ndarray | None:
    """The reference depth of the case at (N, 2) points and time t; None without a reference."""
    ref = case.reference
    if ref is None:
        return None
    points = np.asarray(points, dtype=float)
    if ref.kind in ("stoker", "ritter"):
        return dambreak_solution(ref.kind, ref.params, case.g, t, points[:, 0]).depth
    if ref.kind == "lake_at_rest":
        return np.maximum(ref.params["level"] - case.bed(points), 0.0)
    if ref.kind == "radial":
        sol = radial_solution(case, t)
        r = np.linalg.norm(points - np.asarray(ref.params["center"], dtype=float)[None, :], axis=1)
        return np.interp(r, sol.r, sol.depth)
    if ref.kind == "bump":
        return reference.bump_steady(points[:, 0], bump_params(case), case.g).depth
    if ref.kind == "thacker":
        p = ref.params
        return reference.thacker_planar(points, t, p["center"], p["h0"], p["a"], p["eta"], case.g).depth
    return None
