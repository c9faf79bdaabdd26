"""The time loop: integrators (Newmark predictor–corrector, forward Euler), CFL, output schedule.

The loop knows a method only through the `method.Method` interface: `accelerations(state,
velocity)`, `stable_dt(state, cfl)`, `constrain(state, velocity)` (keep particles inside after
a position update), `adapt(state)` (particles in, out, merged) and `check(state)`. Between steps
it reads the stop flag that signals set (interrupts.py) and asks the run monitor (monitor.py)
whether the state has become impossible or the progress slow. With `on_checkpoint` it hands out,
every `time.checkpoint_interval`, what it carries between steps (`LoopCarry`); a loop given that
back continues the run as if it had never stopped.
"""
from __future__ import annotations

import math
import time as _time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from .errors import OutputError


@dataclass
class Newmark:
    """Explicit Newmark predictor–corrector (SPEC §4, (5.41)/(5.42)).

    Predictor x~ = x + dt u + dt^2 (1/2 - beta) a, u~ = u + dt (1 - gamma) a; the
    acceleration a+ is evaluated at x~ and at the velocity predicted with a+ ~ a,
    u* = u~ + gamma dt a = u + dt a; corrector x+ = x~ + beta dt^2 a+,
    u+ = u~ + gamma dt a+. beta = 0, gamma = 1/2 (the default) is velocity Verlet:
    second order, one evaluation per step, and a+ belongs to the final positions.
    beta = 1/4 is the source's trapezoidal choice made explicit (a+ at the predictor).
    Evaluating a+ at u* (not at the half-step u~) keeps second order when the
    acceleration depends on the velocity (viscosity, damping): u* - u+ = O(dt^2),
    whereas u~ - u+ = O(dt) made such problems first order.
    """
    beta: float = 0.0
    gamma: float = 0.5

    def step(self, state, acc, dt, method):
        state.position += dt * state.velocity + (0.5 - self.beta) * dt * dt * acc
        u_pred = state.velocity + (1.0 - self.gamma) * dt * acc
        method.constrain(state, u_pred)
        acc_new = method.accelerations(state, u_pred + self.gamma * dt * acc)
        if self.beta != 0.0:
            state.position += self.beta * dt * dt * acc_new
        state.velocity[:] = u_pred + self.gamma * dt * acc_new
        return acc_new


@dataclass
class Euler:
    """Forward Euler: x+ = x + dt u, u+ = u + dt a(x, u). First order; for comparison."""

    def step(self, state, acc, dt, method):
        state.position += dt * state.velocity
        state.velocity += dt * acc
        method.constrain(state, state.velocity)
        return method.accelerations(state, state.velocity)


def make_integrator(spec):
    if spec.integrator == "euler":
        return Euler()
    return Newmark(spec.newmark_beta, spec.newmark_gamma)


def apply_friction(state, dt: float, manning, g: float) -> None:
    """Manning friction, implicit in time (SPEC §1): u <- u / (1 + dt g n^2 |u| / h^(4/3)).

    `manning` is Manning's n: a number, or a field of it (land-use regions, a raster) read at the
    particles' positions.

    This is the exact solution of du/dt = -g n^2 |u| u / h^(4/3) over dt with h frozen (1/|u|
    grows by dt g n^2 / h^(4/3); the direction is kept), so it is unconditionally stable and
    never reverses the flow. The loop applies it Strang-split, half a step on either side of
    the integrator step: second order in the coupling with the other terms (once per step
    after it, Lie splitting, the positions were first order).
    """
    n = manning(state.position) if callable(manning) else manning
    if np.all(n <= 0):
        return
    speed = np.linalg.norm(state.velocity, axis=1)
    factor = 1.0 + dt * g * n * n * speed / np.maximum(state.depth, 1e-12) ** (4.0 / 3.0)
    state.velocity /= factor[:, None]


@dataclass
class LoopResult:
    status: str                       # "completed", "failed" or "interrupted"
    message: str
    steps: int
    wall_seconds: float
    output_times: list = field(default_factory=list)
    particle_steps: int = 0
    startup_seconds: float = 0.0   # first evaluation and output, outside wall_seconds
    stop_signal: str | None = None   # the signal that interrupted the run (SIGINT, SIGTERM...)


@dataclass
class LoopCarry:
    """What the loop carries from one step to the next besides the particles and the method: with
    them, a run continued from it takes the same steps as one that never stopped."""
    acceleration: np.ndarray     # a(x, u*) of the last step: Newmark's next predictor uses it
    output_times: list           # the output times written so far


def next_checkpoint_time(time: float, interval: float) -> float:
    """The first multiple of `interval` after `time` (checkpoints never shorten a step)."""
    return (math.floor(time / interval + 1e-9) + 1) * interval


def check_state(state, method) -> str | None:
    """A one-line description of the first bad particle, or None when the state is sound."""
    sound = (math.isfinite(float(np.sum(state.position))) and math.isfinite(float(np.sum(state.velocity)))
             and state.n > 0 and float(np.min(state.depth)) > 0)   # sums carry any NaN or inf: one pass each
    problem = None if sound else _first_unsound(state)
    if problem is None:
        problem = method.check(state)
        if problem:
            problem = f"step {state.step}, t = {state.time:.6g} s: {problem}"
    return problem


def _first_unsound(state) -> str | None:
    """The first particle whose position or velocity is not finite or whose depth is not positive."""
    bad = ~np.isfinite(state.position).all(axis=1)
    what = "position is not finite"
    if not bad.any():
        bad = ~np.isfinite(state.velocity).all(axis=1)
        what = "velocity is not finite"
    if not bad.any():
        bad = ~np.isfinite(state.depth) | (state.depth <= 0)
        what = "depth is not positive"
    if bad.any():
        i = int(np.argmax(bad))
        x, y = state.position[i]
        value = state.depth[i] if what.startswith("depth") else None
        detail = f" (depth {value:.6g} m)" if value is not None else ""
        return (f"step {state.step}, t = {state.time:.6g} s: particle {int(state.particle_id[i])} "
                f"at ({x:.6g}, {y:.6g}): {what}{detail}")
    return None   # a sum overflowed, every value finite


def run_loop(state, method, time_spec, *, g: float, manning,
             on_output: Callable[[object], None],
             on_progress: Callable[[float, float, int, float], None] | None = None,
             monitor=None, stop=None, carry: LoopCarry | None = None,
             on_checkpoint: Callable[[object, LoopCarry], None] | None = None) -> LoopResult:
    """Advance `state` to time_spec.end, calling `on_output(state)` at every output time.

    `stop` (an interrupts.StopRequest) ends the run after the step in progress once a signal set
    it; `monitor` (a monitor.RunMonitor) stops it when the state becomes impossible and says when
    progress slows. `carry` continues a run from a checkpoint (no first evaluation, no output at
    its time); `on_checkpoint(state, carry)` is called after the step that passes each multiple of
    time_spec.checkpoint_interval, and when a signal stops the run."""
    integrator = make_integrator(time_spec)
    times = time_spec.output_times()
    written = [] if carry is None else list(carry.output_times)
    interval = time_spec.checkpoint_interval if on_checkpoint is not None else None
    next_checkpoint = next_checkpoint_time(state.time, interval) if interval else math.inf
    start = _time.perf_counter()
    particle_steps = 0
    startup = 0.0
    cfl = time_spec.dt is None

    def result(status, message, stop_signal=None):
        wall = _time.perf_counter() - start - startup
        return LoopResult(status, message, state.step, wall, written, particle_steps, startup, stop_signal)

    def interrupted(name, between_steps=True):
        if interval and between_steps:   # the state is whole between steps: resuming loses nothing
            on_checkpoint(state, LoopCarry(acc.copy(), list(written)))
        return result("interrupted", f"interrupted by {name} at step {state.step}, t = {state.time:.6g} s", name)

    acc = None
    try:
        if carry is None:
            acc = method.accelerations(state, state.velocity)
            problem = check_state(state, method)
            if problem:
                return result("failed", problem)
            if monitor is not None:
                monitor.start(state, method, time_spec)
            on_output(state)
            written.append(float(state.time))
            next_out = 1
        else:
            acc = np.array(carry.acceleration)
            next_out = int(np.searchsorted(times, state.time * (1.0 + 1e-12), side="right"))
        startup = _time.perf_counter() - start   # first evaluation (compiles on a cold cache) and output
        end = time_spec.end
        while next_out < len(times):
            if stop is not None and stop.requested:   # between steps: the state and the files are whole
                return interrupted(stop.name)
            if state.step >= time_spec.max_steps:
                return result("failed", f"step {state.step}, t = {state.time:.6g} s: reached time.max_steps "
                              f"({time_spec.max_steps}) before time.end")
            dt = time_spec.dt if not cfl else method.stable_dt(state, time_spec.cfl)
            if not np.isfinite(dt) or dt <= 1e-12 * end:
                return result("failed", f"step {state.step}, t = {state.time:.6g} s: time step collapsed "
                              f"to {dt:.3g} s; {method.time_step_cause(state)}")
            if monitor is not None:
                problem = monitor.step_size(state, method, dt, cfl)
                if problem:
                    return result("failed", problem)
            target = times[next_out]
            hit = state.time + dt * (1.0 + 1e-9) >= target
            if hit:
                dt = target - state.time
            apply_friction(state, 0.5 * dt, manning, g)    # Strang splitting: half ...
            acc = integrator.step(state, acc, dt, method)
            apply_friction(state, 0.5 * dt, manning, g)    # ... and half, at the new depths
            state.step += 1
            state.time = float(target) if hit else state.time + dt
            particle_steps += state.n
            if method.adapt(state):   # particles in, out, merged or split: the accelerations anew
                acc = method.accelerations(state, state.velocity)
            problem = check_state(state, method)
            if problem is None and monitor is not None:
                problem = monitor.after_step(state, method, end)
            if problem:
                return result("failed", problem)
            if hit:
                on_output(state)
                written.append(float(state.time))
                next_out += 1
            if state.time >= next_checkpoint * (1.0 - 1e-12) and next_out < len(times):
                on_checkpoint(state, LoopCarry(acc.copy(), list(written)))
                next_checkpoint = next_checkpoint_time(state.time, interval)
            if on_progress is not None:
                on_progress(state.time, end, state.step, dt)
        if interval:   # at the end too: `resume --set time.end=...` takes the run further
            on_checkpoint(state, LoopCarry(acc.copy(), list(written)))
    except OutputError as err:   # the files so far stay indexed; the run cannot go on without its outputs
        return result("failed", f"step {state.step}, t = {state.time:.6g} s: {err}")
    except KeyboardInterrupt:   # no stop flag in this thread, or a caller that raises it on purpose
        return interrupted("SIGINT", between_steps=False)
    return result("completed", "completed")
