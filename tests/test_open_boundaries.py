"""Open boundaries (SPH): inflow and outflow edges, steady flows over the bump, volume balance."""
import textwrap

import numpy as np
import pytest
from conftest import run_in_memory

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
    case, prep, result = run_in_memory(name, list(overrides))
    assert result.status == "completed", result.message
    return case, prep


@pytest.mark.parametrize("name, end, depth_tolerance", [
    ("bump_subcritical", 40, 0.005),      # measured 0.0011 (0.1 m spacing)
    ("bump_transcritical", 60, 0.01),     # measured 0.0037
])
def test_bump_steady_states(name, end, depth_tolerance):
    case = load_case(f"cases/{name}.yaml", [f"time.end={end}", f"time.output_interval={end}"])
    initial_volume = simulation.prepare(case).state.total_volume
    case, prep = _run(name, [f"time.end={end}", f"time.output_interval={end}"])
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
    case = load_case(path, [])
    initial_volume = simulation.prepare(case).state.total_volume
    case, prep = _run(path)
    balance, flow = _balance(prep, initial_volume)
    assert flow["volume_in"] == pytest.approx(0.5 * 10 * 1.0 + 10 * 1.0, rel=0.01)
    assert abs(balance) <= 1e-12 * (initial_volume + flow["volume_in"])
    assert np.all(prep.state.depth > 0) and np.all(np.isfinite(prep.state.velocity))
