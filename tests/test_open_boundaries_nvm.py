"""Open boundaries with NVM: buffer rows of nodes at inflow and outflow edges (a 1D case becomes a
channel four spacings wide), still water, uniform flow, the bump's steady states, the balance."""
import textwrap

import numpy as np
import pytest
from conftest import run_case
from test_open_boundaries import CHANNEL_2D, _balance, _steady_profile

from shallowsim import reference, simulation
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
    balance, flow = _balance(prep, initial_volume)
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
    assert flow["rows_in"] >= 37 and flow["particles_out"] > 0   # 40 spacings of travel, less the buffer's (measured 37-38)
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


@pytest.mark.slow   # 50-150 s; make test keeps NVM's open edges in the uniform-flow, hydrograph and channel tests
def test_bump_subcritical_steady_state():
    """bump_subcritical at 0.25 m, 30 s (the issue's 0.1 m, 200 s run is in the slow suite):
    measured L1 0.25 %, discharge within 0.85 %."""
    case, prep, flow = _run("bump_subcritical", ["particles.spacing=0.25", "time.end=30", "time.output_interval=30"])
    x, depth, discharge, exact = _steady_profile(case, prep)
    assert np.max(np.abs(discharge - exact.discharge)) <= 0.02 * exact.discharge
    assert np.sum(np.abs(depth - exact.depth)) / np.sum(exact.depth) <= 0.005
    assert flow["volume_in"] == pytest.approx(exact.discharge * 4 * 0.25 * 30, rel=0.01)


@pytest.mark.slow
@pytest.mark.parametrize("name, depth_tolerance", [
    ("bump_subcritical", 0.005),     # measured 0.084 % (SPH 0.24 %), discharge within 0.29 %
    ("bump_transcritical", 0.01),    # measured 0.059 % (SPH 0.37 %), discharge within 0.49 %
    ("bump_shock", 0.01),            # measured 0.41 % (SPH 0.55 %), jump at 11.79 m (exact 11.666)
])
def test_bump_steady_states_at_the_issue_resolution(name, depth_tolerance):
    """The bump cases as bundled (0.1 m, 200 s) with NVM (make test-slow; 8 to 17 minutes each)."""
    case, prep, flow = _run(name)
    x, depth, discharge, exact = _steady_profile(case, prep)
    assert np.sum(np.abs(depth - exact.depth)) / np.sum(exact.depth) <= depth_tolerance
    assert flow["volume_in"] == pytest.approx(exact.discharge * 4 * 0.1 * 200, rel=0.01)
    if not np.isfinite(exact.jump_position):
        assert np.max(np.abs(discharge - exact.discharge)) <= 0.02 * exact.discharge
        return
    assert np.max(np.abs(discharge[x < 7.0] - exact.discharge)) <= 0.02 * exact.discharge
    # the jump: where the cross-sections' mean depth first rises through the middle of its range after the crest
    sections, at = np.unique(np.round(x / 1e-3), return_inverse=True)
    xs = np.bincount(at, x) / np.bincount(at)
    hs = np.bincount(at, depth) / np.bincount(at)
    after = (xs > 10.5) & (xs < 20.0)
    xs, hs = xs[after], hs[after]
    middle = 0.5 * (hs.min() + hs.max())
    k = np.nonzero((hs[:-1] < middle) & (hs[1:] >= middle))[0][0]
    jump = xs[k] + (middle - hs[k]) / (hs[k + 1] - hs[k]) * (xs[k + 1] - xs[k])
    assert abs(jump - exact.jump_position) <= 0.2


def test_open_edges_of_a_2d_channel(tmp_path):
    """Inflow and outflow on the short edges of a 25 m x 1 m channel written clockwise (the edges are
    renumbered), over the bump: rows come in and leave, nodes stay in their channel, balance exact."""
    case, prep, flow = _run(_write(tmp_path, CHANNEL_2D))   # SPH's case, run with method nvm
    state = prep.state
    assert case.particles.layout == "square"                  # the default with open edges
    assert flow["rows_in"] >= 40 and flow["particles_out"] > 100
    row = prep.method.buffers.frames[0].depth * 0.25 * 1.0
    assert abs(flow["volume_in"] - 4.42 * 1.0 * 5.0) <= row   # measured 0.08, a row 0.5
    fluid = state.position[state.fluid]
    assert np.all((fluid[:, 1] >= 0) & (fluid[:, 1] <= 1)) and np.all((fluid[:, 0] >= 0) & (fluid[:, 0] <= 25.25))
    assert np.all(state.depth > 0) and np.all(np.isfinite(state.velocity))


def test_errors_name_the_problem(tmp_path):
    slanted = CHANNEL.replace("interval: [0, 5]", "polygon: [[0, 0], [5, 0], [5, 1], [1, 1]]") \
        .replace("edges: [0]", "edges: [3]")
    with pytest.raises(CaseError, match=r"^domain.boundaries: nvm needs the walls next to open edge 3 at right"):
        simulation.prepare(load_case(_write(tmp_path, slanted), []))
    with pytest.raises(CaseError, match=r"^nvm.adapt: not available with open edges"):
        simulation.prepare(load_case(_write(tmp_path, CHANNEL + "    nvm: {adapt: true}\n"), []))
    with pytest.raises(CaseError, match=r"^particles.layout: nvm's open edges need the square lattice"):
        hexagons = CHANNEL.replace("interval: [0, 5]", "rectangle: {x: [0, 5], y: [0, 1]}") \
            .replace("edges: [0]", "edges: [3]").replace("spacing: 0.25}", "spacing: 0.25, layout: hex}")
        simulation.prepare(load_case(_write(tmp_path, hexagons), []))
    dry_outflow = CHANNEL.replace("initial: {free_surface: 1.0}",
                                  "initial: {depth: {type: dam_break, position: 2.5, upstream: 1.0, downstream: 0}}")
    with pytest.raises(CaseError, match=r"^domain.boundaries: nvm needs water along open edge 1 at t = 0"):
        simulation.prepare(load_case(_write(tmp_path, dry_outflow), []))
    dry_inflow = dry_outflow.replace("upstream: 1.0, downstream: 0", "upstream: 0, downstream: 1.0")
    with pytest.raises(CaseError, match=r"^domain.boundaries: nvm needs water along open edge 0 at t = 0"):
        simulation.prepare(load_case(_write(tmp_path, dry_inflow), []))
    with pytest.raises(CaseError, match=r"^nvm.momentum: open edges need the compatible form"):
        simulation.prepare(load_case(_write(tmp_path, CHANNEL + "    nvm: {momentum: source}\n"), []))


@pytest.mark.slow
def test_uniform_flow_on_a_slope_reaches_normal_depth(tmp_path):
    """Manning friction with NVM's open edges (make test-slow, about a minute): q = 0.5 m^2/s down a
    1/500 slope with n = 0.05 from 1 m of still water settles at h_n = (n q / sqrt(S0))^(3/5) = 0.705 m.
    Measured at 2 m spacing: depth within 0.17 %, discharge within 0.28 % along the 200 m."""
    normal = reference.normal_depth(0.5, 0.05, 0.002)
    text = f"""
        name: normal_flow
        method: nvm
        time: {{end: 600.0, cfl: 0.4}}
        domain:
          interval: [0, 200]
          boundaries:
            - {{edges: [0], kind: inflow, discharge: 0.5}}
            - {{edges: [1], kind: outflow, depth: {normal:.6f}}}
        particles: {{spacing: 2.0}}
        bed: {{type: profile, points: [[0, 0.4], [200, 0.0]]}}
        initial: {{depth: 1.0}}
        physics: {{manning: 0.05}}
    """
    case, prep, flow = _run(_write(tmp_path, text))
    state = prep.state
    fluid = state.fluid
    assert np.max(np.abs(state.depth[fluid] / normal - 1.0)) <= 0.01
    assert np.max(np.abs(state.depth[fluid] * state.velocity[fluid, 0] / 0.5 - 1.0)) <= 0.01
