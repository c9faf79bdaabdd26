"""Dry land with the NVM (issue 4, item 4): a dam break onto a dry bed (Ritter) in a channel.

Dry land has no nodes and no mass cells; the vertices the wet cells shared with the dropped dry
cells form the wet edge and move with the mean of their cells' nodes (solver docstring). The
front is the farthest wet-edge vertex; like SPH's last particle, the last cells carry a whole
cell of water, so the front lags Ritter's tip x0 + 2 sqrt(g h_L) t.
"""
import copy
import math

import numpy as np
import pytest
from click.testing import CliRunner

from conftest import run_case
from shallowsim import api
from shallowsim.analysis import reference_errors
from shallowsim.case import load_case
from shallowsim.cli import main
from shallowsim.geometry import Domain
from shallowsim.nvm import walls
from shallowsim.nvm.wetedge import remap_wet_edge
from shallowsim.reference import ritter

G = 9.81


@pytest.fixture(scope="module")
def ritter_channel():
    """dambreak_dry_channel_sph (10 m onto dry land at x = 500, 1000 m x 20 m, 2 m square lattice) with NVM."""
    case, prep, result, volume = run_case("dambreak_dry_channel_sph", ["time.output_interval=20"], method="nvm")
    return case, prep, result, volume


def test_ritter_front_and_profile(ritter_channel):
    """Measured: E1 0.013, cross-channel 0.005, front 13 % of the travel behind the tip, 0 volume change."""
    case, prep, result, volume = ritter_channel
    state, method = prep.state, prep.method
    assert result.status == "completed", result.message
    assert method.diagnostics()["wet_edge"] and method.diagnostics()["remaps"] == 0
    assert np.all(np.isfinite(state.depth)) and np.all(state.depth > 0) and np.all(state.volume > 0)
    assert state.total_volume == pytest.approx(volume, rel=1e-13)
    assert volume == pytest.approx(500 * 20 * 10, rel=2e-4)      # the wet cells end near the dam line
    errors = reference_errors(case, method, state)
    assert errors["E1_axis"] <= 0.02
    assert errors["cross_channel_deviation"] <= 0.02
    travel = 2.0 * math.sqrt(G * 10.0) * state.time                # 396 m
    front = method.mass.vertices[method.mass.free, 0].max()
    assert 0.0 < (500.0 + travel - front) / travel <= 0.15
    # the rarefaction's upstream part is where Ritter puts it, to 1 % of h_L
    x = np.linspace(320.0, 640.0, 33)
    h = method.sample_depth(state, np.column_stack([x, np.full_like(x, 10.0)]))
    assert np.max(np.abs(h - ritter(x, state.time, 10.0, 500.0).depth)) <= 0.1


def test_no_water_on_dry_land_and_cells_tile_the_wet_area(ritter_channel):
    """Samples beyond the wet edge are dry; every wet sample lies in exactly one mass cell."""
    case, prep, result, volume = ritter_channel
    state, mass = prep.state, prep.method.mass
    rng = np.random.default_rng(3)
    points = np.column_stack([rng.uniform(0, 1000, 5000), rng.uniform(0, 20, 5000)])
    owner = mass.owner_at(points)
    inside = np.zeros(len(points), dtype=int)
    for p in range(len(mass.poly_owner)):    # brute force: even-odd rule over every cell
        xy = mass.vertices[mass.vert_index[mass.poly_vert[p]:mass.poly_vert[p + 1]]]
        x, y = xy[:, 0][None], xy[:, 1][None]
        x1, y1 = np.roll(x, -1, axis=1), np.roll(y, -1, axis=1)
        px, py = points[:, :1], points[:, 1:]
        with np.errstate(divide="ignore", invalid="ignore"):
            crossing = ((y > py) != (y1 > py)) & (px < x + (py - y) * (x1 - x) / (y1 - y))
        hit = crossing.sum(axis=1) % 2 == 1
        assert np.all(owner[hit] == mass.poly_owner[p])
        inside += hit
    assert inside.max() == 1 and np.array_equal(inside == 1, owner >= 0)
    beyond = points[:, 0] > mass.vertices[mass.free, 0].max()
    assert np.all(prep.method.sample_depth(state, points[beyond]) == 0.0)
    assert np.sum(mass.polygon_areas()) == pytest.approx(np.mean(owner >= 0) * 20000, rel=0.03)


@pytest.mark.parametrize("setting, message", [
    ("nvm.momentum=source", "nvm.momentum: dry areas need the compatible form"),
    ("nvm.adapt=true", "nvm.adapt: not available with dry areas"),
])
def test_dry_land_refuses_what_it_cannot_do(setting, message, tmp_path):
    result = CliRunner().invoke(main, ["run", "dambreak_dry_channel_sph", "--method", "nvm", "--set", setting,
                                       "--out", str(tmp_path), "--quiet"])
    assert result.exit_code == 2 and message in result.output


def test_beach_runup_completes_and_conserves_volume():
    """beach_runup_sph with NVM (the 1D case as a channel whose cross-sections move as one): the bore
    runs up the 1/20 beach and back down with the volume exact. Measured: the wet edge reaches
    1.37 m up at t = 27.5 s (SPH at the same 0.5 m spacing 1.62 m, converged 1.68 m: NVM's edge lags
    as in Ritter's case) and is back at 0.96 m by 40 s (SPH 0.93 m)."""
    from shallowsim import simulation
    from shallowsim.case import load_case
    from shallowsim.integrate import run_loop

    case = load_case("beach_runup_sph", ["time.output_interval=0.5"], "nvm")
    prep = simulation.prepare(case)
    state, method = prep.state, prep.method
    volume = state.total_volume
    reach = []   # height on the beach of the wet edge (the mass cells' farthest vertex) at each output

    def on_output(s):
        points = method.cell_output(s)[0]
        reach.append(float(case.bed(points[np.argmax(points[:, 0])][None, :])[0]))

    result = run_loop(state, method, case.time, g=case.g, manning=0.0, on_output=on_output)
    assert result.status == "completed", result.message
    assert state.total_volume == pytest.approx(volume, rel=1e-13)
    assert np.all(state.depth > 0) and np.all(np.isfinite(state.velocity))
    assert np.max(np.abs(state.velocity[:, 1])) == 0.0       # the channel stands for a line
    assert reach[0] == pytest.approx(0.5, abs=0.03)           # the still shoreline at x = 110
    assert 1.2 <= max(reach) <= 1.8
    assert reach[-1] < max(reach) - 0.2                       # and it came back down


def _wet_edge_distance(points, mass):
    """Brute-force distance from each point to the old wet edge (the cells' edges used once, off the walls)."""
    from shallowsim.nvm.masscells import wet_edges
    _, a, b = wet_edges(mass.poly_vert, mass.vert_index, mass.vertices,
                         np.array([[0.0, 0.0], [1000.0, 0.0], [1000.0, 20.0], [0.0, 20.0]]))
    pa, pb = mass.vertices[a][None], mass.vertices[b][None]
    edge = pb - pa
    t = np.clip(np.sum((points[:, None] - pa) * edge, axis=2) / np.sum(edge * edge, axis=2), 0.0, 1.0)
    return np.min(np.linalg.norm(points[:, None] - (pa + t[..., None] * edge), axis=2), axis=1)


def remap(method, state):
    """The wet-edge remap of the solver's mass cells onto new ones, the volumes in `state` overlaid."""
    return remap_wet_edge(method.mass, method.mass.vertices.copy(), state, method.cells, method.domain,
                          method.packed, method.convex, method.spacing)


def test_wet_edge_remap_keeps_the_edge_and_the_water(ritter_channel):
    """The remap of the mass cells at a wet edge (wetedge.remap_wet_edge), applied to the end state of the
    Ritter channel: the volume is conserved to round-off, every node keeps some water, the new cells
    tile an area within 1 % of the old wet area, the new wet edge follows the old one (it departs from
    it around the front nodes that ran out of their cells) and the depths are as close to Ritter's as
    before. A front node moved further out of its cell still gets water and its own cell."""
    case, prep, result, volume = ritter_channel
    method, state = copy.deepcopy(prep.method), copy.deepcopy(prep.state)
    old = copy.deepcopy(method.mass)
    new = remap(method, state)
    assert state.total_volume == pytest.approx(volume, rel=1e-13)
    assert np.all(state.volume > 0) and new.distorted() == 0
    assert new.polygon_areas().sum() == pytest.approx(old.polygon_areas().sum(), rel=0.01)
    distance = _wet_edge_distance(new.vertices[new.free], old) / case.particles.spacing
    assert np.median(distance) <= 0.75 and np.max(distance) <= 3.0     # measured 0.51, 2.8
    # the depths stay as close to Ritter's as they were (the overlay is second order: a constant depth
    # per stretched old cell doubles the largest error, 0.34 -> 0.61 m)
    exact = ritter(state.position[:, 0], state.time, 10.0, 500.0).depth
    before = np.abs(prep.state.depth - exact)
    after = np.abs(state.volume / new.node_areas(state.n) - exact)
    assert np.mean(after) <= 1.05 * np.mean(before) and np.max(after) <= 1.1 * np.max(before)

    method, state = copy.deepcopy(prep.method), copy.deepcopy(prep.state)
    front = int(np.argmax(state.position[:, 0]))
    state.position[front, 0] = method.mass.vertices[method.mass.free, 0].max() + 3 * case.particles.spacing
    assert method.mass.owner_at(state.position[front][None])[0] == -1
    new = remap(method, state)
    assert state.total_volume == pytest.approx(volume, rel=1e-13)
    assert np.all(state.volume > 0)
    assert new.owner_at(state.position[front][None])[0] == front


@pytest.mark.slow   # 40-60 s; the 2D beach run-up below exercises the remap in the default suite
def test_ritter_on_the_hex_lattice_remaps_its_wet_edge():
    """On the hex lattice the staggered front folds its cells (the first at t = 2.9 s, where the run used
    to stop); the mass cells are rebuilt at the wet edge each time and the run goes on. Measured at
    10 s: 3 remaps, volume change 3e-16, E1 0.018, cross-channel 0.010, total variation on the axis
    10.01 (exact 10). (To 20 s: 7 remaps, E1 0.028; the front nodes pile up behind Ritter's tip.)"""
    case, prep, result, volume = run_case("dambreak_dry_channel_sph", ["time.output_interval=10", "time.end=10",
                                                                       "particles.layout=hex"], method="nvm")
    state, method = prep.state, prep.method
    assert result.status == "completed", result.message
    assert method.diagnostics()["remaps"] >= 1
    assert np.all(state.depth > 0) and np.all(np.isfinite(state.velocity))
    assert state.total_volume == pytest.approx(volume, rel=1e-13)
    errors = reference_errors(case, method, state)
    assert errors["E1_axis"] <= 0.025 and errors["cross_channel_deviation"] <= 0.03
    assert errors["TV_axis"] <= 1.05 * errors["TV_reference"]
    # the rarefaction's upstream part is where Ritter puts it, to 3 % of h_L (measured 0.22 m, at the
    # rounded head of the fan)
    x = np.linspace(320.0, 600.0, 29)
    h = method.sample_depth(state, np.column_stack([x, np.full_like(x, 10.0)]))
    assert np.max(np.abs(h - ritter(x, state.time, 10.0, 500.0).depth)) <= 0.3


BEACH_CHANNEL = """
name: beach_channel
description: the run-up of beach_runup_sph in a 4 m wide channel, NVM (2D, its wet edge remapped)
method: nvm
time: {end: 40.0, cfl: 0.4, output_interval: 0.5}
domain:
  rectangle: {x: [0.0, 200.0], y: [0.0, 4.0]}
particles: {spacing: 1.0, layout: square}
bed: {type: profile, points: [[0, 0], [100, 0], [200, 5]]}
initial:
  free_surface: {type: dam_break, position: 50.0, upstream: 1.0, downstream: 0.5}
"""


@pytest.mark.slow   # 30-90 s; the plain beach run-up keeps the 2D wet-edge remap in make test
def test_beach_runup_in_a_channel_completes_and_conserves_volume(tmp_path):
    """The 1D beach run-up as a 2D channel with NVM's own wet edge (no cross-sections moving as one):
    the bore runs up the beach and back, the cells remapped each time one tangles. Measured at 1 m:
    46 remaps, volume change 0, the wet edge up to 1.57 m at t = 28 s (0.5 m spacing: 1.43 m; 1D NVM
    1.37 m, SPH 1.62 m), back to 0.92 m by 40 s; 17 s."""
    from shallowsim import simulation
    from shallowsim.case import load_case
    from shallowsim.integrate import run_loop

    path = tmp_path / "beach_channel.yaml"
    path.write_text(BEACH_CHANNEL)
    case = load_case(path, [])
    prep = simulation.prepare(case)
    state, method = prep.state, prep.method
    volume = state.total_volume
    reach = []

    def on_output(s):
        edge = method.mass.vertices[method.mass.free]
        reach.append(float(case.bed(edge[np.argmax(edge[:, 0])][None, :])[0]))

    result = run_loop(state, method, case.time, g=case.g, manning=0.0, on_output=on_output)
    assert result.status == "completed", result.message
    assert method.diagnostics()["remaps"] >= 1
    assert state.total_volume == pytest.approx(volume, rel=1e-13)
    assert np.all(state.depth > 0) and np.all(np.isfinite(state.velocity))
    assert reach[0] == pytest.approx(0.5, abs=0.05)           # the still shoreline at x = 110
    assert 1.2 <= max(reach) <= 1.8
    assert reach[-1] < max(reach) - 0.2                       # and it came back down


# --------------------------------------------------------------------------- dry valleys and walls
DRY_VALLEY = """\
name: {name}
method: nvm
time: {{end: {end}, cfl: 0.4, output_interval: {end}}}
domain: {{polygon: {polygon}}}
particles: {{spacing: 4.0}}
initial:
  depth: {{type: dam_break, position: 100.0, upstream: 10.0, downstream: 0.0}}
checks: {{energy_growth: 1.0e-9}}   # a closed domain: the energy may only fall
"""


def _dry_valley(tmp_path, name, polygon, end):
    path = tmp_path / f"{name}.yaml"
    path.write_text(DRY_VALLEY.format(name=name, polygon=polygon, end=end))
    case = load_case(path, [])
    prep = api.prepare(case)
    volume = prep.state.total_volume
    return prep, api.run(prep, threads=1), volume


def _sound_wet_edge_run(prep, result, volume):
    """Completed without the energy rising above its start, the time step within 20 x of its first value,
    the volume exact, every node in the domain."""
    summary, state = result.summary, prep.state
    assert summary.status == "completed", summary.message
    assert summary.checks["energy_growth_max"] == 0.0
    assert summary.checks["dt_min"] >= summary.checks["dt_first"] / 20
    assert state.total_volume == pytest.approx(volume, rel=1e-12)
    assert np.all(prep.method.domain.contains(state.position))
    assert np.all(state.depth > 0)


def test_dry_bed_dam_break_in_an_l_shaped_valley(tmp_path):
    """10 m of water at the closed end of a dry L-shaped valley (400 m x 40 m, then 160 m up a 100 m arm).
    A wet-edge node's Voronoi cell there meets both convex pieces of the domain: its edges towards its
    neighbours on the front are cut in two by the pieces' diagonal (capped piece by piece, the coupling
    through them was twice the whole edge's and the energy grew 6 % in 0.6 s), and a node on the top wall
    met the far arm beyond the re-entrant corner as well, a polygon out of its sight that a remap made a
    mass cell of (geometry._connected_parts). Measured: the energy falls by 2 % over the first 10 s, the
    time step stays within 2.6 x of its first value, the front 23 % of its travel behind Ritter's tip."""
    prep, result, volume = _dry_valley(tmp_path, "l_valley", [[0, 0], [400, 0], [400, 200], [300, 200],
                                                              [300, 40], [0, 40]], 10.0)
    _sound_wet_edge_run(prep, result, volume)
    front = prep.method.mass.vertices[prep.method.mass.free, 0].max()
    travel = 2.0 * math.sqrt(G * 10.0) * 10.0                       # Ritter's tip: 198 m from the dam
    assert 0.0 <= (100.0 + travel - front) / travel <= 0.3       # measured 0.23 (4 m spacing)


def test_dry_bed_front_meets_the_end_wall(tmp_path):
    """The front runs into the closed end of a dry 400 m x 40 m channel at about 17 s and comes back. The
    wall nodes sliding along the side walls reach the end corners, dry at the start and without nodes:
    the first takes the corner (kept off it, the nodes of the two walls met there and the run blew up at
    20.7 s, 226 m/s), and the wet-edge vertices reaching the end wall slide along it instead of running
    through it (measured: the time step within 9 x of its first value, the energy down 22 % by 30 s)."""
    prep, result, volume = _dry_valley(tmp_path, "dry_channel", [[0, 0], [400, 0], [400, 40], [0, 40]], 30.0)
    _sound_wet_edge_run(prep, result, volume)
    assert result.summary.checks["max_speed"] <= 2.5 * 2.0 * math.sqrt(G * 10.0)   # measured 39.5 m/s
    mass = prep.method.mass
    assert np.all(mass.vertices[:, 0] <= 400.0 + 1e-9)
    corner_nodes = prep.state.position[prep.state.arrays["node_kind"] == walls.CORNER_NODE]
    assert any(np.allclose(c, [400.0, 0.0]) for c in corner_nodes)   # taken by the water when it got there


def test_wall_nodes_take_a_dry_corner_then_stop_short_of_it():
    """keep_on_walls at the end of a wall: the first wall node to reach a corner nobody holds becomes its
    corner node (at rest, on the corner); the next stops CORNER_GAP spacings short of it, its velocity
    into the corner removed; moving away from the corner, it is left alone."""
    domain = Domain(2, np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 4.0], [0.0, 4.0]]))
    position = np.array([[9.99, 0.0], [9.0, 0.0]])
    velocity = np.array([[3.0, 0.0], [3.0, 0.0]])
    kind = np.array([0, 0])                      # both slide along the bottom wall (edge 0)
    corner = position.copy()
    position += 0.5 * velocity                   # a step past the corner at (10, 0)
    walls.keep_on_walls(position, velocity, kind, corner, domain, spacing=1.0)
    assert kind[0] == walls.CORNER_NODE and np.array_equal(position[0], [10.0, 0.0])
    assert np.array_equal(velocity[0], [0.0, 0.0]) and np.array_equal(corner[0], [10.0, 0.0])
    assert kind[1] == 0 and position[1] == pytest.approx([10.0 - walls.CORNER_GAP, 0.0])
    assert np.array_equal(velocity[1], [0.0, 0.0])
    position[1] = [9.5, 0.0]
    velocity[1] = [-2.0, 0.0]                    # moving away from the corner: kept
    walls.keep_on_walls(position, velocity, kind, corner, domain, spacing=1.0)
    assert np.array_equal(position[1], [9.5, 0.0]) and np.array_equal(velocity[1], [-2.0, 0.0])
