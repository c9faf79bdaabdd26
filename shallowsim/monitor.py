"""What the time loop watches between steps: states that are physically impossible (stop the run)
and progress that slows (say so). It knows a method only through the particle state's arrays and
the `method.Method` interface, like the loop itself.

Failures (the run stops with status failed, everything written so far kept):

* a particle faster than `speed_factor` x the fastest signal the initial state allows: no wave or
  flow of the initial state runs faster than |u|max + 2 sqrt(g (eta_max - z_min)) (a dam break of
  the deepest column onto the lowest bed, Ritter's front), plus what an inflow edge brings;
* in a closed domain (no open edges), the energy E = sum V (g (z + h/2) + |u|^2 / 2) (SPEC §7)
  grown by more than `energy_growth` of its initial value above the lowest bed: viscosity and
  friction only take energy out;
* with a CFL time step, the step fallen below `dt_failure` x its first value.

Warnings (said once each, through `on_warning`, and kept for summary.json): the time step below
`dt_warning` x its first value (again at every further factor of 10), with what limits it; the
projected wall time past `slow_warning` x the first estimate, with the cause; a fixed time step
above the stable one.
"""
from __future__ import annotations

import math
import time as _time
from collections import deque
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from .compiled import njit

from .durations import hms


@dataclass
class ChecksSpec:
    """The `checks:` section of a case: the failure checks' and warnings' thresholds."""
    speed_factor: float = 10.0            # x the fastest signal of the initial state
    max_speed: float | None = None        # m/s: replaces speed_factor x that signal when given
    energy_growth: float | None = 0.05    # relative growth allowed in a closed domain; None: not checked
    dt_warning: float = 0.01              # warn below this fraction of the first time step
    dt_failure: float = 1e-4              # stop below it
    slow_warning: float = 10.0            # warn when the projected wall time passes this x the first estimate


@dataclass
class InitialBounds:
    """What the initial state allows, computed once from the case before the loop (simulation.py)."""
    signal_speed: float                   # m/s: |u|max + 2 sqrt(g (eta_max - z_min)) + inflow speed
    lowest_bed: float                     # m: z_min over the domain (the energy's datum)
    closed: bool                          # no open edges: the energy may only fall


def energy(state, g: float, datum: float) -> float:
    """E = sum V (g (z - datum + h/2) + |u|^2 / 2) over the water in the domain (SPEC §7)."""
    return _energy(state.volume, state.bed, state.depth, state.velocity, state.fluid, g, datum)


@njit(cache=True)
def _energy(volume, bed, depth, velocity, fluid, g, datum):
    total = 0.0
    for i in range(len(volume)):
        if fluid[i]:
            total += volume[i] * (g * (bed[i] - datum + 0.5 * depth[i]) + 0.5 * _square(velocity, i))
    return total


@njit(cache=True, inline="always")
def _square(velocity, i):
    total = 0.0
    for d in range(velocity.shape[1]):
        total += velocity[i, d] * velocity[i, d]
    return total


@njit(cache=True)
def _fastest(velocity, fluid):
    """(index, speed^2) of the fastest particle in the domain; (-1, 0) when there is none."""
    best, fastest = -1, 0.0
    for i in range(velocity.shape[0]):
        if fluid[i]:
            s = _square(velocity, i)
            if best < 0 or s > fastest or s != s:   # a NaN speed is the fastest
                best, fastest = i, s
                if s != s:
                    break
    return best, fastest


def _where(state, i: int) -> str:
    x, y = state.position[i]
    return f"particle {int(state.particle_id[i])} at ({x:.6g}, {y:.6g})"


@dataclass
class RunMonitor:
    checks: ChecksSpec
    bounds: InitialBounds
    g: float
    on_warning: Callable[[str], None] | None = None
    clock: Callable[[], float] = _time.perf_counter
    warnings: list = field(default_factory=list)
    settle_steps: int = 10                # steps before the first wall-time estimate (compilation, start-up)
    window: int = 20                      # steps over which the current pace is measured

    def __post_init__(self):
        self.speed_limit = (self.checks.max_speed if self.checks.max_speed is not None
                            else self.checks.speed_factor * self.bounds.signal_speed)
        self.energy0 = None
        self.energy_peak = 0.0
        self.dt0 = None
        self.dt_min = math.inf
        self.dt_level = 0                 # decades below dt_warning already warned about
        self.max_speed = 0.0
        self.first_estimate = None        # (projected wall seconds, dt, seconds per step, particles, diagnostics)
        self.slow_warned = False
        self.recent = deque(maxlen=self.window)   # (wall, simulated time) of the latest steps

    # ------------------------------------------------------------------ messages
    def warn(self, message: str) -> None:
        self.warnings.append(message)
        if self.on_warning is not None:
            self.on_warning(message)

    # ------------------------------------------------------------------ the checks
    def start(self, state, method, time_spec) -> None:
        """After the first evaluation: the reference energy, and a word on a fixed step beyond the stable one."""
        self.energy0 = energy(state, self.g, self.bounds.lowest_bed)
        self.recent.append((self.clock(), state.time))
        if time_spec.dt is not None:
            stable = method.stable_dt(state, 1.0)
            if np.isfinite(stable) and time_spec.dt > stable:
                self.warn(f"time.dt = {time_spec.dt:g} s is {time_spec.dt / stable:.3g} x the stable step at "
                          f"CFL 1 ({stable:.3g} s): the run is likely to blow up")

    _CARRIED = ("bounds", "speed_limit", "energy0", "energy_peak", "dt0", "dt_min", "dt_level", "max_speed", "slow_warned")

    def carried(self) -> dict:
        """What a checkpoint keeps: the references and extremes so far (the pace is measured anew)."""
        return {name: getattr(self, name) for name in self._CARRIED}

    def carry_on(self, carried: dict, state) -> None:
        """Continue from a checkpoint's record instead of `start`."""
        for name in self._CARRIED:
            setattr(self, name, carried[name])
        self.recent.append((self.clock(), state.time))

    def step_size(self, state, method, dt: float, cfl: bool) -> str | None:
        """Before a step of `dt`: a failure message when a CFL step has collapsed, else None (warnings said)."""
        if not cfl:
            return None
        if self.dt0 is None:
            self.dt0 = dt
        self.dt_min = min(self.dt_min, dt)
        ratio = dt / self.dt0
        if ratio < self.checks.dt_failure:
            return (f"step {state.step}, t = {state.time:.6g} s: the time step collapsed to {dt:.3g} s, "
                    f"{self.dt0 / dt:.3g} x below its first value {self.dt0:.3g} s (checks.dt_failure "
                    f"{self.checks.dt_failure:g}); {method.time_step_cause(state)}")
        level = 0
        while ratio < self.checks.dt_warning / 10 ** level:
            level += 1
        if level > self.dt_level:
            self.dt_level = level
            self.warn(f"step {state.step}, t = {state.time:.6g} s: the time step fell to {dt:.3g} s, "
                      f"{self.dt0 / dt:.3g} x below its first value {self.dt0:.3g} s; "
                      f"{method.time_step_cause(state)}")
        return None

    def after_step(self, state, method, end: float) -> str | None:
        """After a step: a failure message when the state is impossible, else None (warnings said)."""
        i, speed2 = _fastest(state.velocity, state.fluid)
        if i >= 0:
            fastest = math.sqrt(speed2)
            self.max_speed = max(self.max_speed, fastest)
            if fastest > self.speed_limit:
                basis = ("checks.max_speed" if self.checks.max_speed is not None else
                         f"{self.checks.speed_factor:g} x the fastest signal the initial state allows, "
                         f"{self.bounds.signal_speed:.3g} m/s")
                return (f"step {state.step}, t = {state.time:.6g} s: {_where(state, i)}: speed {fastest:.3g} m/s "
                        f"(depth {state.depth[i]:.3g} m), above {self.speed_limit:.3g} m/s = {basis}: "
                        "the run is unstable")
        if self.bounds.closed and self.checks.energy_growth is not None and self.energy0:
            e = energy(state, self.g, self.bounds.lowest_bed)
            growth = (e - self.energy0) / self.energy0
            self.energy_peak = max(self.energy_peak, growth)
            if growth > self.checks.energy_growth:
                return (f"step {state.step}, t = {state.time:.6g} s: the energy grew by {100 * growth:.3g} % in a "
                        f"closed domain (checks.energy_growth {100 * self.checks.energy_growth:g} %; viscosity and "
                        f"friction only take energy out): the run is unstable; fastest {_where(state, i)}, "
                        f"speed {math.sqrt(float(state.velocity[i] @ state.velocity[i])):.3g} m/s")
        self._pace(state, method, end)
        return None

    # ------------------------------------------------------------------ slow progress
    def _pace(self, state, method, end: float) -> None:
        now = self.clock()
        self.recent.append((now, state.time))
        (wall0, t0), (wall1, t1) = self.recent[0], self.recent[-1]
        if t1 <= t0 or len(self.recent) < 2:
            return
        per_second = (wall1 - wall0) / (t1 - t0)             # wall seconds per simulated second, lately
        per_step = (wall1 - wall0) / (len(self.recent) - 1)
        if self.first_estimate is None:
            if state.step >= self.settle_steps:
                projected = per_second * (end - state.time)
                self.first_estimate = (projected, self._last_dt(), per_step, state.n, dict(method.diagnostics()))
                self.started_at = now
            return
        if self.slow_warned:
            return
        projected = (now - self.started_at) + per_second * (end - state.time)
        first, dt_first, step_first, n_first, diag_first = self.first_estimate
        if first > 0 and projected > self.checks.slow_warning * first:
            self.slow_warned = True
            causes = []
            dt_now = self._last_dt()
            if dt_first and dt_now and dt_now < 0.5 * dt_first:
                causes.append(f"the time step fell from {dt_first:.3g} s to {dt_now:.3g} s "
                              f"({method.time_step_cause(state)})")
            if step_first > 0 and per_step > 2 * step_first:
                grown = f"a step costs {per_step / step_first:.3g} x what it did"
                if state.n > 1.2 * n_first:
                    grown += f" (particles {n_first} -> {state.n})"
                else:
                    changed = [f"{k} {diag_first.get(k, 0)} -> {v}" for k, v in method.diagnostics().items()
                               if isinstance(v, (int, float)) and not isinstance(v, bool)
                               and v != diag_first.get(k, 0)]
                    if changed:
                        grown += f" ({', '.join(changed)})"
                causes.append(grown)
            self.warn(f"step {state.step}, t = {state.time:.6g} s: the projected wall time {hms(projected)} is "
                      f"{projected / first:.3g} x the first estimate {hms(first)}: "
                      + ("; ".join(causes) if causes else "the machine is busier"))

    def _last_dt(self) -> float | None:
        """The median time step over the latest steps (a step shortened to hit an output time is no trend)."""
        if len(self.recent) < 2:
            return None
        times = np.array([t for _, t in self.recent])
        return float(np.median(np.diff(times)))

    def report(self) -> dict:
        """For summary.json: the limits used and what the run reached."""
        out = {"speed_limit": self.speed_limit, "max_speed": self.max_speed,
               "signal_speed": self.bounds.signal_speed}
        if self.bounds.closed and self.checks.energy_growth is not None:
            out["energy_growth_max"] = self.energy_peak
        if self.dt0 is not None:
            out["dt_first"], out["dt_min"] = self.dt0, self.dt_min
        return out
