"""Failures are failures, slow progress is said (issue 13 item 4, issue 14 item 7, issue 15 item 8).

A physically impossible state stops the run with exit 1 and a message naming the step, time and
particle, keeping what was written: speeds far above any signal of the initial state, energy growth
in a closed domain, a time step collapsing by orders of magnitude. A time step 100 x below its first
value, a projected wall time 10 x the first estimate and a fixed step above the stable one are
warned about with their cause. The console gives the open-edge balance and an ETA that does not
count the start-up. Wall-clock logic is tested with an injected clock.
"""
from __future__ import annotations

import json
import math
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

import shallowsim
from shallowsim import cli
from shallowsim.cli import main
from shallowsim.method import Method, MethodSpec, register, unregister
from shallowsim.monitor import ChecksSpec, InitialBounds, RunMonitor, energy
from shallowsim.state import ParticleState
from shallowsim.validation import option_number

REPRODUCER = ["dambreak_channel_sph", "--method", "nvm", "--set", "particles.count=2000", "--set", "time.dt=2"]


def invoke(*args):
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


def pvd_files(path: Path) -> list[str]:
    return [d.get("file") for d in ET.parse(path).getroot().iter("DataSet")]


# --------------------------------------------------------------------------- 13.4: the reproducer
def test_nvm_far_above_the_stable_step_fails_and_keeps_its_outputs(tmp_path):
    out = tmp_path / "out"
    result = invoke("run", *REPRODUCER, "--out", out, "--threads", "1")
    assert result.exit_code == 1, result.stderr
    assert "warning: time.dt = 2 s is" in result.stderr and "x the stable step at CFL 1" in result.stderr
    last = result.stderr.strip().splitlines()[-1]
    assert re.fullmatch(r"error: failed: step \d+, t = [\d.]+ s: particle \d+ at \(.+\): speed .* m/s \(depth .* m\), "
                        r"above [\d.e+]+ m/s = 10 x the fastest signal the initial state allows, [\d.]+ m/s: "
                        r"the run is unstable", last), last
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == last[len("error: "):]
    assert summary["checks"]["max_speed"] > summary["checks"]["speed_limit"]
    files = pvd_files(out / "dambreak_channel_sph.pvd")
    assert len(files) == len(summary["output_times"]) >= 1 and all((out / f).exists() for f in files)


def test_the_speed_limit_is_configurable(tmp_path):
    # the same run with a limit the blow-up stays under at first fails later, or on another check
    result = invoke("run", *REPRODUCER, "--set", "checks.max_speed=1e8", "--set", "time.end=4",
                    "--out", tmp_path / "out", "--quiet", "--threads", "1")
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["checks"]["speed_limit"] == 1e8
    assert result.exit_code in (0, 1)
    assert "above 198" not in result.stderr


# --------------------------------------------------------------------------- toy methods that misbehave
@dataclass
class RogueParameters:
    growth: float = option_number(0.0, minimum=0.0, help="a = growth x u: energy grows as exp(2 growth t)")
    shrink: float = option_number(1.0, exclusive_minimum=0.0, maximum=1.0, help="the stable dt shrinks by this per step")


class RogueSolver(Method):
    """Particles that accelerate along their velocity (energy out of nothing) and a stable step that
    shrinks geometrically: what an unstable scheme looks like to the time loop."""
    name = "rogue"

    def __init__(self, params, spacing):
        self.params, self.spacing, self.calls = params, spacing, 0

    def initialise(self, state):
        state.depth[:] = state.volume / self.spacing

    def accelerations(self, state, velocity):
        return self.params.growth * velocity

    def stable_dt(self, state, cfl):
        self.calls += 1
        return cfl * self.spacing / 10.0 * self.params.shrink ** self.calls

    def sample_depth(self, state, points):
        return np.interp(points[:, 0], state.position[:, 0], state.depth)


class RogueSpec(MethodSpec):
    name = "rogue"
    parameters = RogueParameters

    def build(self, case):
        return RogueSolver(case.parameters, case.particles.spacing)


@pytest.fixture
def rogue():
    register(RogueSpec())
    yield
    unregister("rogue")


LAKE = {"name": "lake", "method": "rogue", "time": {"end": 50.0, "cfl": 0.5, "output_interval": 10.0},
        "domain": {"interval": [0.0, 100.0]}, "particles": {"count": 50},
        "initial": {"depth": 1.0, "velocity": 0.5}}


def run_rogue(tmp_path, **rogue):
    from test_case import edit
    data = edit(LAKE, {f"rogue.{k}": v for k, v in rogue.items() if not k.startswith("checks")})
    data = edit(data, {k.replace("__", "."): v for k, v in rogue.items() if k.startswith("checks")})
    case = shallowsim.case.parse_case(data)
    warnings = []
    return shallowsim.run(case, out=tmp_path / "out", on_warning=warnings.append).summary, warnings


def test_energy_growth_in_a_closed_domain_fails(tmp_path, rogue):
    summary, _ = run_rogue(tmp_path, growth=0.2, checks__speed_factor=1e6)
    assert summary.status == "failed"
    assert re.match(r"step \d+, t = [\d.]+ s: the energy grew by [\d.]+ % in a closed domain "
                    r"\(checks.energy_growth 5 %", summary.message), summary.message
    assert "fastest particle" in summary.message
    assert summary.output_times and all((tmp_path / "out" / f).exists()
                                        for f in pvd_files(tmp_path / "out" / "lake.pvd"))
    # switched off, the same run goes on until the speed check stops it
    summary, _ = run_rogue(tmp_path, growth=0.2, checks__energy_growth=None)
    assert summary.status == "failed" and "speed" in summary.message and "energy" not in summary.message


def test_a_collapsing_time_step_warns_then_fails(tmp_path, rogue):
    summary, warnings = run_rogue(tmp_path, shrink=0.7)
    assert summary.status == "failed"
    assert re.match(r"step \d+, t = .* s: the time step collapsed to .* s, .* x below its first value", summary.message)
    assert "fastest signal: particle" in summary.message and "depth 1 m" in summary.message
    falls = [w for w in warnings if "the time step fell to" in w]
    assert len(falls) == 2 and "x below its first value" in falls[0]   # at 100 x and again at 1000 x
    assert summary.warnings == warnings


def test_a_steady_toy_neither_warns_nor_fails(tmp_path, rogue):
    summary, warnings = run_rogue(tmp_path)
    assert summary.status == "completed" and warnings == [] and summary.checks["energy_growth_max"] <= 1e-12


# --------------------------------------------------------------------------- the monitor with a fake clock
class FakeClock:
    def __init__(self):
        self.now = 0.0

    def __call__(self):
        return self.now


class StubMethod:
    def __init__(self):
        self.counts = {"qhull_rebuilds": 0}

    def diagnostics(self):
        return dict(self.counts)

    def time_step_cause(self, state):
        return "fastest signal: particle 0"

    def stable_dt(self, state, cfl):
        return 1.0


def _state(n=10):
    pos = np.column_stack([np.arange(n, dtype=float), np.zeros(n)])
    return ParticleState(1, pos, np.zeros((n, 2)), np.ones(n), np.ones(n), np.zeros(n), np.arange(n))


def test_slow_progress_warns_once_with_the_cause():
    clock, method, state = FakeClock(), StubMethod(), _state()
    said = []
    monitor = RunMonitor(ChecksSpec(), InitialBounds(10.0, 0.0, True), 9.81, on_warning=said.append, clock=clock)
    monitor.start(state, method, type("T", (), {"dt": None})())
    cost = 1.0
    for step in range(1, 200):
        if step == 60:
            cost = 30.0                                     # each step now costs 30 x, same dt
            method.counts["qhull_rebuilds"] = 140
        clock.now += cost
        state.time += 0.1
        state.step = step
        assert monitor.after_step(state, method, end=100.0) is None
    assert len(said) == 1, said
    assert re.search(r"the projected wall time .* is [\d.]+ x the first estimate .*: a step costs [\d.]+ x what it "
                     r"did \(qhull_rebuilds 0 -> 140\)", said[0]), said[0]


def test_a_shrinking_step_is_named_as_the_cause_of_slow_progress():
    clock, method, state = FakeClock(), StubMethod(), _state()
    said = []
    monitor = RunMonitor(ChecksSpec(), InitialBounds(10.0, 0.0, True), 9.81, on_warning=said.append, clock=clock)
    monitor.start(state, method, type("T", (), {"dt": None})())
    dt = 0.1
    for step in range(1, 400):
        if step > 40:
            dt = 0.002
        clock.now += 1.0
        state.time += dt
        state.step = step
        monitor.after_step(state, method, end=100.0)
    assert len(said) == 1 and "the time step fell from 0.1 s to 0.002 s (fastest signal: particle 0)" in said[0], said


def test_energy_is_the_spec_formula():
    state = _state(3)
    state.velocity[:, 0] = [1.0, 2.0, 0.0]
    state.bed[:] = [0.5, 0.0, 1.0]
    state.depth[:] = [2.0, 1.0, 1.0]
    state.volume[:] = [3.0, 1.0, 2.0]
    expected = sum(v * (9.81 * (z + h / 2) + u * u / 2) for v, z, h, u in
                   zip([3.0, 1.0, 2.0], [0.5, 0.0, 1.0], [2.0, 1.0, 1.0], [1.0, 2.0, 0.0]))
    assert energy(state, 9.81, 0.0) == pytest.approx(expected)
    assert energy(state, 9.81, -1.0) == pytest.approx(expected + 9.81 * 6.0)


# --------------------------------------------------------------------------- 15.8: an honest console
def test_eta_leaves_out_the_start_up():
    clock = FakeClock()
    progress = cli.Progress(10.0, enabled=False, clock=clock)
    clock.now = 30.0                     # 30 s of compilation before the first step
    assert math.isnan(progress.eta(clock.now, 0.1, 1))
    clock.now = 30.2
    assert math.isnan(progress.eta(clock.now, 0.3, 3))   # the first steps settle the clock
    clock.now = 31.2                     # then 1 s per simulated second
    assert progress.eta(clock.now, 1.3, 4) == pytest.approx(8.7)


def test_open_edges_print_volume_in_out_and_balance(tmp_path):
    result = invoke("run", "bump_subcritical", "--set", "time.end=2", "--set", "particles.spacing=0.25",
                    "--out", tmp_path / "out", "--threads", "1")
    assert result.exit_code == 0, result.stderr
    line = next(l for l in result.stderr.splitlines() if l.startswith("water volume:"))
    assert re.fullmatch(r"water volume: [\d.]+ -> [\d.]+, in [\d.]+, out [\d.]+, balance [-\d.e]+ "
                        r"\(relative [-\d.e+]+\)", line), line
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert abs(summary["volume_balance"]) < 1e-10 * summary["initial_volume"]
