"""Open boundaries with NVM: buffer rows of nodes at inflow and outflow edges (a 1D case becomes a
channel four spacings wide), still water, uniform flow, the bump's steady states, the balance."""
import textwrap

import numpy as np
import pytest
from conftest import run_case

from shallowsim import reference, simulation
from shallowsim.analysis import bump_params
from shallowsim.case import CaseError, load_case
from shallowsim.state import BUFFER_IN, BUFFER_OUT

CHANNEL = """
    name: open_channel
    method: nvm
    time: {end: 10.0, cfl: 0.4}
    domain:
      interval: [0, 5]
      boundaries:
        - {edges: [0], kind: inflow, discharge: 0.0}
        - {edges: [1], kind: outflow, depth: 1.0}
    particles: {spacing: 0.25}
    initial: {free_surface: 1.0}
"""


def _write(tmp_path, text):
    path = tmp_path / "case.yaml"
    path.write_text(textwrap.dedent(text))
    return path


def _run(path_or_name, overrides=()):
    case, prep, result, initial_volume = run_case(path_or_name, list(overrides), "nvm")
    assert result.status == "completed", result.message
    flow = prep.method.open_flow()
    balance = prep.state.total_volume - initial_volume - flow["volume_in"] + flow["volume_out"]
    assert abs(balance) <= 1e-12 * (initial_volume + flow["volume_in"])   # measured 1e-14
    return case, prep, flow


def test_still_water_stays_still_between_open_edges(tmp_path):
    """No discharge in and the outflow's own depth, over a bump: the lake stays at rest to round-off
    (the buffer rows press with exactly the water's pressure)."""
    path = _write(tmp_path, CHANNEL + "    bed: {type: bump, center: 2.5, height: 0.2, half_width: 1.0}\n")
    case, prep, flow = _run(path)
    state = prep.state
    assert np.max(np.abs(state.velocity)) <= 1e-10                   # measured 2e-14
    assert np.max(np.abs(state.free_surface - 1.0)) <= 1e-10
    assert flow["particles_in"] == 0 and flow["particles_out"] == 0 and flow["rows_in"] == 0


def test_uniform_flow_passes_through(tmp_path):
    """1 m deep water at 1 m/s between an inflow of q = 1 m^2/s and an outflow holding 1 m: rows of
    nodes come in and leave, the flow stays uniform and the imposed discharge enters."""
    path = _write(tmp_path, CHANNEL.replace("discharge: 0.0", "discharge: 1.0")
                  .replace("free_surface: 1.0}", "free_surface: 1.0, velocity: [1.0, 0]}"))
    case, prep, flow = _run(path)
    state = prep.state
    fluid = state.fluid
    width = 4 * 0.25
    assert flow["rows_in"] >= 38 and flow["particles_out"] > 0
    # water is counted as a row joins: within one row's volume (h spacing width) of q width t
    assert abs(flow["volume_in"] - 1.0 * width * 10.0) <= 1.0 * 0.25 * width
    assert np.max(np.abs(state.depth[fluid] - 1.0)) <= 1e-10                 # measured 9e-14
    assert np.max(np.abs(state.velocity[fluid] - [1.0, 0.0])) <= 1e-10       # measured 1e-13
    inflow, outflow = state.boundary == BUFFER_IN, state.boundary == BUFFER_OUT
    assert np.all(state.position[inflow, 0] < 1.5 * 0.25 + 1e-9) and np.all(state.position[outflow, 0] > 5.0)
    assert np.all(state.position[fluid, 0] >= 0) and np.all(state.position[fluid, 0] <= 5.0 + 0.25)


def test_hydrograph_delivers_its_volume(tmp_path):
    path = _write(tmp_path, CHANNEL.replace("discharge: 0.0", "hydrograph: [[0, 0.0], [5, 0.5], [10, 0.5]]")
                  .replace("depth: 1.0}", "depth: free}"))
    case, prep, flow = _run(path)
    row = prep.method.buffers.frames[0].depth * 0.25 * 1.0     # the water of the row still to join
    assert abs(flow["volume_in"] - (0.5 * 5 * 0.5 + 5 * 0.5) * 1.0) <= row
    assert np.all(prep.state.depth > 0) and np.all(np.isfinite(prep.state.velocity))


def test_bump_subcritical_steady_state():
    """bump_subcritical at 0.2 m spacing, 40 s (the transients have left): discharge and depth."""
    case, prep, flow = _run("bump_subcritical", ["particles.spacing=0.2", "time.end=40", "time.output_interval=40"])
    state = prep.state
    fluid = state.fluid
    x = state.position[fluid, 0]
    exact = reference.bump_steady(x, bump_params(case), case.g)
    depth, discharge = state.depth[fluid], state.depth[fluid] * state.velocity[fluid, 0]
    assert np.max(np.abs(discharge - exact.discharge)) <= 0.02 * exact.discharge
    assert np.sum(np.abs(depth - exact.depth)) / np.sum(exact.depth) <= 0.005
    assert flow["volume_in"] == pytest.approx(exact.discharge * 4 * 0.2 * 40, rel=0.01)


def test_errors_name_the_problem(tmp_path):
    slanted = CHANNEL.replace("interval: [0, 5]", "polygon: [[0, 0], [5, 0], [5, 1], [1, 1]]") \
        .replace("edges: [0]", "edges: [3]")
    with pytest.raises(CaseError, match=r"^domain.boundaries: nvm needs the walls next to open edge 3 at right"):
        simulation.prepare(load_case(_write(tmp_path, slanted), []))
    with pytest.raises(CaseError, match=r"^nvm.adapt: not available with open edges"):
        simulation.prepare(load_case(_write(tmp_path, CHANNEL + "    nvm: {adapt: true}\n"), []))
    with pytest.raises(CaseError, match=r"^nvm.momentum: open edges need the compatible form"):
        simulation.prepare(load_case(_write(tmp_path, CHANNEL + "    nvm: {momentum: source}\n"), []))
