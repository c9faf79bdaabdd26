"""Dry land with the NVM (issue 4, item 4): a dam break onto a dry bed (Ritter) in a channel.

Dry land has no nodes and no mass cells; the vertices the wet cells shared with the dropped dry
cells form the wet edge and move with the mean of their cells' nodes (solver docstring). The
front is the farthest wet-edge vertex; like SPH's last particle, the last cells carry a whole
cell of water, so the front lags Ritter's tip x0 + 2 sqrt(g h_L) t.
"""
import math

import numpy as np
import pytest
from click.testing import CliRunner

from conftest import run_case
from shallowsim.analysis import reference_errors
from shallowsim.cli import main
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
    from shallowsim.cli import resolve_case
    from shallowsim.integrate import run_loop

    case = load_case(resolve_case("beach_runup_sph"), ["time.output_interval=0.5"], "nvm")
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
