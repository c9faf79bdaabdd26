"""Analytic reference solutions (SPEC §6)."""
from __future__ import annotations

import hashlib
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from .compiled import njit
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


@dataclass(frozen=True)
class ThackerSolution:
    depth: np.ndarray           # (M,) at the points asked for, 0 on dry land
    free_surface: np.ndarray    # (M,) the planar surface w (below the bed on dry land)
    velocity: np.ndarray        # (2,) the same everywhere in the water
    centre: np.ndarray          # (2,) the centre of the wet disc, which is the water's centroid
    omega: float


def thacker_planar(points, t: float, center, h0: float, a: float, eta: float, g: float = 9.81) -> ThackerSolution:
    """Thacker's planar surface oscillating in the basin z = -h0 (1 - r^2 / a^2) (SPEC §6, SWASHES 2D):
    w = eta h0 / a^2 (2 x' cos wt + 2 y' sin wt - eta), u = -eta w sin wt, v = eta w cos wt,
    w = sqrt(2 g h0) / a; the water is the disc of radius a about the centre + eta (cos wt, sin wt)."""
    points = np.asarray(points, dtype=float)
    c = np.asarray(center, dtype=float)
    omega = math.sqrt(2.0 * g * h0) / a
    rel = points[:, :2] - c[None, :]
    w = eta * h0 / (a * a) * (2 * rel[:, 0] * math.cos(omega * t) + 2 * rel[:, 1] * math.sin(omega * t) - eta)
    z = -h0 * (1.0 - np.sum(rel * rel, axis=1) / (a * a))
    velocity = eta * omega * np.array([-math.sin(omega * t), math.cos(omega * t)])
    centre = c + eta * np.array([math.cos(omega * t), math.sin(omega * t)])
    return ThackerSolution(np.maximum(w - z, 0.0), w, velocity, centre, omega)


def normal_depth(q: float, n: float, slope: float) -> float:
    """Manning's normal depth of a wide channel: uniform flow of unit discharge q (m²/s) down a bed of
    slope S0 with Manning n, where friction balances gravity, g S0 = g n² u² / h^(4/3) with u = q / h:
    h_n = (n q / sqrt(S0))^(3/5)."""
    if not (q >= 0 and n > 0 and slope > 0):
        raise ValueError(f"need q >= 0, n > 0 and slope > 0, got q = {q}, n = {n}, slope = {slope}")
    return (n * q / math.sqrt(slope)) ** 0.6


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


def radial_dambreak_cached(t: float, radius: float, h_inside: float, h_outside: float, r_max: float,
                           cells: int = 4000, g: float = 9.81, cache_dir=None) -> RadialSolution:
    """`radial_dambreak`, computed once per parameter set: kept in memory and in an .npz file.

    The file goes to `cache_dir`, else $SHALLOWSIM_CACHE, else ~/.cache/shallowsim; a sweep points
    all its workers at one folder so the solution is computed a single time. A cache that cannot be
    written is skipped silently (the solution is then only kept in memory).
    """
    params = (float(t), float(radius), float(h_inside), float(h_outside), float(r_max), int(cells), float(g))
    key = "radial_" + hashlib.sha1(repr(tuple(f"{p:.12g}" for p in params)).encode()).hexdigest()[:16]
    if key in _RADIAL_MEMORY:
        return _RADIAL_MEMORY[key]
    folder = Path(cache_dir or os.environ.get("SHALLOWSIM_CACHE") or Path.home() / ".cache" / "shallowsim")
    path = folder / f"{key}.npz"
    solution = None
    try:
        with np.load(path) as data:
            solution = RadialSolution(data["r"], data["depth"], data["velocity"], float(data["t"]))
    except (OSError, KeyError, ValueError):
        pass
    if solution is None:
        solution = radial_dambreak(*params[:5], cells=params[5], g=params[6])
        try:
            folder.mkdir(parents=True, exist_ok=True)
            tmp = folder / f"{key}.{os.getpid()}.tmp.npz"
            np.savez(tmp, r=solution.r, depth=solution.depth, velocity=solution.velocity, t=solution.t)
            os.replace(tmp, path)
        except OSError:
            pass
    _RADIAL_MEMORY[key] = solution
    return solution


_RADIAL_MEMORY: dict = {}


# --------------------------------------------------------------------------- steady flow over a bump
#: The three flows of SPEC §5 over the parabolic bump (Goutal & Maurel 1997): unit discharge q (m²/s)
#: and the depth imposed at the outflow where the flow there is subcritical.
BUMP_FLOWS = {
    "subcritical": {"discharge": 4.42, "downstream": 2.0},
    "transcritical": {"discharge": 1.53, "downstream": 0.66},
    "shock": {"discharge": 0.18, "downstream": 0.33},
}


@dataclass(frozen=True)
class BumpSolution:
    """Steady depth and velocity over the bump, with the quantities that define them."""
    x: np.ndarray
    depth: np.ndarray
    velocity: np.ndarray
    bed: np.ndarray
    regime: str                 # subcritical | transcritical | shock
    discharge: float
    critical_depth: float       # (q² / g)^(1/3)
    head_upstream: float        # Bernoulli head q²/(2 g h²) + h + z upstream of the crest (or jump)
    head_downstream: float      # ... downstream of the jump (= head_upstream without one)
    jump_position: float        # x of the hydraulic jump, nan without one


def bump_steady(x, flow="subcritical", g: float = 9.81) -> BumpSolution:
    """Steady shallow-water flow over the bump z = height (1 - ((x - center) / half_width)²) (SPEC §5, §6).

    `flow` is one of BUMP_FLOWS' names or a mapping with `discharge` (q), `downstream` (outflow depth,
    None for a free outflow) and optionally the bed's `center` (10), `height` (0.2), `half_width` (2)
    and the outflow position `length` (25). The discharge is constant and, on every smooth stretch,
    so is the Bernoulli head q²/(2 g h²) + h + z; each x's depth is the root of that cubic on the
    branch the flow is on (brentq):

    * subcritical everywhere when the head set by the outflow depth clears the crest
      (specific energy at the crest >= 1.5 h_c);
    * otherwise the crest controls the flow: critical depth h_c = (q²/g)^(1/3) at the crest, the
      subcritical branch upstream, the supercritical one downstream, and, where the outflow depth
      can be reached, a hydraulic jump to the subcritical branch of the outflow's head at the x where
      the momentum flux q²/h + g h²/2 is the same on both sides.
    """
    if isinstance(flow, str) and flow not in BUMP_FLOWS:
        raise ValueError(f"unknown bump flow {flow!r}; one of {', '.join(BUMP_FLOWS)}")
    params = dict(BUMP_FLOWS[flow]) if isinstance(flow, str) else dict(flow)
    q = float(params["discharge"])
    h_out = params.get("downstream")
    center = float(params.get("center", 10.0))
    height = float(params.get("height", 0.2))
    half_width = float(params.get("half_width", 2.0))
    length = float(params.get("length", 25.0))
    if not q > 0:
        raise ValueError(f"discharge must be > 0, got {q}")
    x = np.atleast_1d(np.asarray(x, dtype=float))

    def bed(xx):
        d = np.abs(np.asarray(xx, dtype=float) - center)
        return np.where(d < half_width, height * (1.0 - (d / half_width) ** 2), 0.0)

    hc = (q * q / g) ** (1.0 / 3.0)
    e_min = 1.5 * hc
    crest = max(height, 0.0)

    def head(h, z):
        return q * q / (2.0 * g * h * h) + h + z

    def depth(head_value, z, branch):
        energy = head_value - z
        if energy <= e_min * (1.0 + 1e-12):
            return hc
        f = lambda h: q * q / (2.0 * g * h * h) + h - energy  # noqa: E731
        if branch == "sub":
            return brentq(f, hc, energy, xtol=1e-14, rtol=1e-14, maxiter=200)
        return brentq(f, q / math.sqrt(2.0 * g * energy), hc, xtol=1e-14, rtol=1e-14, maxiter=200)

    def momentum(h):
        return q * q / h + 0.5 * g * h * h

    z = bed(x)
    h_down_head = head(float(h_out), float(bed(length))) if h_out is not None and h_out > hc else None
    jump = math.nan
    if h_down_head is not None and h_down_head - crest >= e_min:
        regime, h_up_head = "subcritical", h_down_head
        h = np.array([depth(h_up_head, zi, "sub") for zi in z])
    else:
        h_up_head = e_min + crest
        h_down = h_up_head
        regime = "transcritical"
        if h_down_head is not None and h_down_head >= e_min:
            # the subcritical branch of the outflow's head exists from x_a on (downstream of the crest)
            if crest - (h_down_head - e_min) > 0 and half_width > 0:
                x_a = center + half_width * math.sqrt(max(0.0, 1.0 - (h_down_head - e_min) / height))
            else:
                x_a = center
            gap = lambda xx: (momentum(depth(h_up_head, float(bed(xx)), "super"))  # noqa: E731
                              - momentum(depth(h_down_head, float(bed(xx)), "sub")))
            if x_a < length and gap(length) < 0:
                lo = x_a
                if gap(lo) < 0:       # only at round-off: the branches meet at x_a
                    lo = center
                jump = brentq(gap, lo, length, xtol=1e-12, rtol=1e-14, maxiter=200)
                regime, h_down = "shock", h_down_head
        h = np.empty_like(x)
        for i, (xi, zi) in enumerate(zip(x, z)):
            if xi <= center:
                h[i] = depth(h_up_head, zi, "sub")
            elif math.isnan(jump) or xi < jump:
                h[i] = depth(h_up_head, zi, "super")
            else:
                h[i] = depth(h_down, zi, "sub")
        h_down_head = h_down
    return BumpSolution(x, h, q / h, z, regime, q, hc, h_up_head, h_down_head, jump)
