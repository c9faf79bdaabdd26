"""Open boundaries (SPH): inflow and outflow edges, steady flows over the bump, volume balance."""
import textwrap

import numpy as np
import pytest
from conftest import run_case

from shallowsim import reference, simulation
from shallowsim.analysis import bump_params
from shallowsim.case import load_case
from shallowsim.integrate import run_loop


def _steady_profile(case, prep):
    """Fluid particles sorted by x: position, depth, discharge, and the analytic steady solution."""
    state = prep.state
    fluid = state.fluid
    order = np.argsort(state.position[fluid, 0])
    x = state.position[fluid, 0][order]
    depth = state.depth[fluid][order]
    discharge = (state.depth * state.velocity[:, 0])[fluid][order]
    exact = reference.bump_steady(x, bump_params(case), case.g)
    return x, depth, discharge, exact


def _balance(prep, initial_volume):
    flow = prep.method.open_flow()
    return prep.state.total_volume - initial_volume - flow["volume_in"] + flow["volume_out"], flow


def _run(name, overrides=()):
    """(case, prepared, initial volume) of a completed in-memory run."""
    case, prep, result, initial_volume = run_case(name, list(overrides))
    assert result.status == "completed", result.message
    return case, prep, initial_volume


@pytest.mark.parametrize("name, end, depth_tolerance", [
    ("bump_subcritical", 40, 0.005),      # measured 0.0011 (0.1 m spacing)
    pytest.param("bump_transcritical", 60, 0.01, marks=pytest.mark.slow),   # measured 0.0037; 30-80 s
])
def test_bump_steady_states(name, end, depth_tolerance):
    case, prep, initial_volume = _run(name, [f"time.end={end}", f"time.output_interval={end}"])
    x, depth, discharge, exact = _steady_profile(case, prep)
    q = exact.discharge
    assert np.max(np.abs(discharge - q)) <= 0.02 * q            # measured 0.7 % / 1.2 %
    assert np.sum(np.abs(depth - exact.depth)) / np.sum(exact.depth) <= depth_tolerance
    balance, flow = _balance(prep, initial_volume)
    assert abs(balance) <= 1e-12 * (initial_volume + flow["volume_in"])
    assert flow["volume_in"] == pytest.approx(q * end, rel=0.01)  # the imposed discharge entered


LAKE = """
    name: open_lake
    method: sph
    time: {end: 20.0, cfl: 0.4}
    domain:
      interval: [0, 20]
      boundaries:
        - {edges: [0], kind: inflow, discharge: 0.0}
        - {edges: [1], kind: outflow, depth: 1.0}
    particles: {spacing: 0.1}
    initial: {depth: 1.0}
"""


def test_still_water_stays_still_between_open_edges(tmp_path):
    """No discharge in, the outflow's own depth imposed: nothing moves, nothing enters or leaves."""
    path = tmp_path / "lake.yaml"
    path.write_text(textwrap.dedent(LAKE))
    case = load_case(path, [])
    prep = simulation.prepare(case)
    state = prep.state
    start_depth = state.depth[state.fluid].copy()   # SPH sums a lattice 0.17 % high (1D): the start is the rest
    result = run_loop(state, prep.method, case.time, g=case.g, manning=0.0, on_output=lambda s: None)
    assert result.status == "completed", result.message
    assert np.max(np.abs(state.velocity[state.fluid, 0])) <= 1e-10
    assert np.max(np.abs(state.depth[state.fluid] - start_depth)) <= 1e-10
    flow = prep.method.open_flow()
    assert flow["particles_in"] == 0 and flow["particles_out"] == 0


def test_hydrograph_delivers_its_volume(tmp_path):
    """A rising then steady hydrograph into a channel with a free outflow: the volume in is its integral."""
    text = LAKE.replace("discharge: 0.0", "hydrograph: [[0, 0.0], [10, 1.0], [20, 1.0]]").replace(
        "depth: 1.0}\n    particles", "depth: free}\n    particles")
    path = tmp_path / "wave.yaml"
    path.write_text(textwrap.dedent(text))
    case, prep, initial_volume = _run(path)
    balance, flow = _balance(prep, initial_volume)
    # fitted masses hold the water over the lattice's kernel sum: the depths carry the integral, short by
    # 1.6 % (Wendland C4, l = 1.8; C2 at 1.6: 0.9 %)
    assert flow["volume_in"] * prep.method.lattice_sum == pytest.approx(0.5 * 10 * 1.0 + 10 * 1.0, rel=0.02)
    assert abs(balance) <= 1e-12 * (initial_volume + flow["volume_in"])
    assert np.all(prep.state.depth > 0) and np.all(np.isfinite(prep.state.velocity))


@pytest.mark.slow
def test_bump_shock_jump_position():
    """The 200 s run to the steady jump (make test-slow): measured at 11.82 m against 11.666 m, L1 0.55 %."""
    case, prep, _ = _run("bump_shock")
    x, depth, discharge, exact = _steady_profile(case, prep)
    assert np.sum(np.abs(depth - exact.depth)) / np.sum(exact.depth) <= 0.01
    after = (x > 10.5) & (x < 20.0)
    xs, hs = x[after], depth[after]
    middle = 0.5 * (hs.min() + hs.max())
    rise = np.nonzero((hs[:-1] < middle) & (hs[1:] >= middle))[0]
    assert len(rise) == 1
    k = rise[0]
    jump = xs[k] + (middle - hs[k]) / (hs[k + 1] - hs[k]) * (xs[k + 1] - xs[k])
    assert abs(jump - exact.jump_position) <= 0.2
    upstream = x < 7.0
    assert np.max(np.abs(discharge[upstream] - exact.discharge)) <= 0.02 * exact.discharge


NORMAL_FLOW = """
    name: normal_flow
    method: sph
    time: {end: 600.0, cfl: 0.4}
    domain:
      interval: [0, 200]
      boundaries:
        - {edges: [0], kind: inflow, discharge: 0.5}
        - {edges: [1], kind: outflow, depth: DEPTH}
    particles: {spacing: 1.0}
    bed: {type: profile, points: [[0, 0.4], [200, 0.0]]}
    initial: {depth: 1.0}
    physics: {manning: 0.05}
"""


def test_uniform_flow_on_a_slope_reaches_normal_depth(tmp_path):
    """q = 0.5 m^2/s down a 1/500 slope with Manning n = 0.05: h_n = (n q / sqrt(S0))^(3/5) = 0.705 m.

    The outflow holds h_n, the start is 1 m deep and still; friction and gravity must balance at
    h_n all along (friction with exponent 1 instead of 4/3 would give 0.679 m)."""
    normal = reference.normal_depth(0.5, 0.05, 0.002)
    path = tmp_path / "normal.yaml"
    path.write_text(textwrap.dedent(NORMAL_FLOW.replace("DEPTH", f"{normal:.6f}")))
    case, prep, _ = _run(path)
    state = prep.state
    fluid = state.fluid
    depth, discharge = state.depth[fluid], (state.depth * state.velocity[:, 0])[fluid]
    assert np.max(np.abs(depth / normal - 1.0)) <= 0.01   # measured 0.39 % (SPH's lattice sum alone: 0.17 %)
    assert np.max(np.abs(discharge / 0.5 - 1.0)) <= 0.01  # measured 0.37 %


CHANNEL_2D = """
    name: channel_2d
    method: sph
    time: {end: 5.0, cfl: 0.4}
    domain:
      polygon: [[0, 0], [0, 1], [25, 1], [25, 0]]
      boundaries:
        - {edges: [0], kind: inflow, discharge: 4.42}
        - {edges: [2], kind: outflow, depth: 2.0}
    particles: {spacing: 0.25}
    bed: {type: bump, center: 10, height: 0.2, half_width: 2}
    initial: {free_surface: 2.0, velocity: [2.21, 0]}
"""


def test_open_edges_of_a_2d_channel(tmp_path):
    """Inflow and outflow on the short edges of a 25 m x 1 m channel (written clockwise): particles
    enter and leave by lanes, none crosses a wall, and the volume balance is round-off."""
    path = tmp_path / "channel.yaml"
    path.write_text(textwrap.dedent(CHANNEL_2D))
    case, prep, initial_volume = _run(path)
    state = prep.state
    balance, flow = _balance(prep, initial_volume)
    assert flow["particles_in"] > 50 and flow["particles_out"] > 50
    assert abs(balance) <= 1e-12 * (initial_volume + flow["volume_in"])
    assert flow["volume_in"] == pytest.approx(4.42 * 1.0 * 5.0, rel=0.02)
    fluid = state.position[state.fluid]
    assert np.all((fluid[:, 1] >= 0) & (fluid[:, 1] <= 1)) and np.all((fluid[:, 0] >= 0) & (fluid[:, 0] <= 25))
    buffered = state.position[~state.fluid]
    assert np.all((buffered[:, 0] < 0) | (buffered[:, 0] > 25))
