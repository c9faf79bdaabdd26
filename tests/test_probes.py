"""Gauges, sections and envelopes (probes.py): against Stoker, against the water the particles carry,
against the bump's inflow; the files they write."""
import csv
import math

import numpy as np
import pytest
from click.testing import CliRunner

import shallowsim
from shallowsim.cli import main
from shallowsim.errors import CaseError
from shallowsim.probes import Section, crossing_sign
from shallowsim.reference import stoker

GAUGES = [{"name": f"G{x}", "point": x} for x in (300, 450, 550, 700)]


@pytest.fixture(scope="module")
def dambreak():
    """The 1D dam break (10 m / 1 m at x = 500), 1000 particles, 30 s, gauges every 0.5 s and the dam's section."""
    case = shallowsim.load_case("dambreak_1d_sph", {"particles.count": 1000, "gauges": GAUGES, "time.gauge_interval": 0.5,
                                                    "sections": [{"name": "dam", "x": 500.0}]})
    return shallowsim.run(case)


def test_gauges_follow_stoker(dambreak):
    """Every gauge's depth series (the first step after every 0.5 s) against Stoker's depth at its point: the
    mean error is a few centimetres (measured 0.01-0.03 m; the fan, the plateau and the bore pass these
    points), and the velocity at the gauge inside the fan follows Stoker's too."""
    rows = dambreak.gauges
    times = sorted({t for t, *_ in rows})
    assert len(rows) == 4 * len(times) and len(times) == 61 and times[-1] == 30.0
    late = np.array(times) - 0.5 * np.arange(61)   # each sample is the first step at or after k x 0.5 s
    assert np.all(late >= -1e-9) and np.all(late < 0.05)
    for gauge in GAUGES:
        series = np.array([(t, h, u) for t, name, h, _, u, _ in rows if name == gauge["name"] and t > 2.0])
        exact = np.array([stoker(np.array([float(gauge["point"])]), t, 10.0, 1.0, 500.0).depth[0] for t in series[:, 0]])
        assert np.mean(np.abs(series[:, 1] - exact)) < 0.05, gauge["name"]
    fan = np.array([(t, u) for t, name, _, _, u, _ in rows if name == "G450" and t > 5.0])
    u_exact = np.array([stoker(np.array([450.0]), t, 10.0, 1.0, 500.0).velocity[0] for t in fan[:, 0]])
    assert np.mean(np.abs(fan[:, 1] - u_exact)) < 0.1


def test_section_counts_the_water_exactly(dambreak):
    """The volume passed through the dam's section is the water that left x < 500 (to round-off), and
    within 0.2 % of Stoker's q t (x = 500 lies in the fan, where h u = (4/9) h_L (2/3) sqrt(g h_L))."""
    state, seeded = dambreak.state, shallowsim.api.prepare(dambreak.case).state   # seeding is deterministic
    left_now = state.volume[state.position[:, 0] < 500.0].sum()
    left_initially = seeded.volume[seeded.position[:, 0] < 500.0].sum()
    passed = dambreak.summary.probes["sections"]["dam"]
    assert passed == pytest.approx(left_initially - left_now, rel=1e-14)
    q = 4.0 / 9.0 * 10.0 * 2.0 / 3.0 * math.sqrt(9.81 * 10.0)
    # fitted masses carry the water / lattice_sum (1.0017): the depths are exact, the volumes that much low
    assert passed * dambreak.summary.diagnostics["lattice_sum"] == pytest.approx(q * 30.0, rel=2e-3)
    flux = [f for t, name, _, _, f in dambreak.sections if t > 5.0]
    assert np.mean(flux) == pytest.approx(q, rel=0.01)


def test_sections_see_the_bumps_inflow(tmp_path):
    """The subcritical bump (SPH, 0.25 m, 30 s): once the flow has settled (t = 10 to 30 s) the volume through
    sections near the inflow and the outflow grows at q = 4.42 m^2/s (within 1 %; over one 5 s interval a
    particle more or less is 2 %), and what went through the first section trails what came in through the
    edge by no more than the water between them (2 m of 2.2 m depth)."""
    case = shallowsim.load_case("bump_subcritical", {"particles.spacing": 0.25, "time.end": 30, "time.gauge_interval": 5,
                                                     "sections": [{"name": "in", "x": 2.0}, {"name": "out", "x": 23.0}]})
    result = shallowsim.run(case, out=tmp_path)
    volume = {(t, name): v for t, name, _, v, _ in result.sections}
    for name in ("in", "out"):
        assert (volume[(30.0, name)] - volume[(10.0, name)]) / 20.0 == pytest.approx(4.42, rel=0.01), name
    passed_in = result.summary.probes["sections"]["in"]
    assert 0 <= result.summary.open_flow["volume_in"] - passed_in <= 2.0 * 2.2
    with open(tmp_path / "sections.csv") as fh:
        table = list(csv.DictReader(fh))
    assert list(table[0]) == ["time", "section", "discharge", "volume", "flux"] and len(table) == 2 * 7
    assert float(table[-1]["volume"]) == pytest.approx(result.summary.probes["sections"]["out"])


def test_crossings_are_signed_and_stay_on_the_segment():
    s = Section("s", np.array([0.0, 0.0]), np.array([0.0, 2.0]))       # normal +x
    before = np.array([[-1.0, 1.0], [1.0, 1.0], [-1.0, 3.0], [-1.0, 1.0], [0.5, 0.5]])
    after = np.array([[1.0, 1.0], [-1.0, 1.0], [1.0, 3.0], [-0.5, 1.0], [0.7, 0.5]])
    assert list(crossing_sign(before, after, s)) == [1.0, -1.0, 0.0, 0.0, 0.0]


def test_envelopes_gauge_and_section_files_through_the_cli(tmp_path):
    """A 2D channel dam break: envelopes.vti (read back with pyvista) holds the upstream depth behind the dam
    and the arrival time of a dry reach growing downstream; gauges.csv has its columns."""
    import pyvista as pv
    out = tmp_path / "run"
    result = CliRunner().invoke(main, [
        "run", "dambreak_dry_channel_sph", "--quiet", "--out", str(out), "--set", "particles.spacing=5",
        "--set", "time.end=20", "--set", "envelopes={spacing: 10}",
        "--set", "gauges=[{name: G1, point: [600, 10]}]",
        "--set", "sections=[{name: S1, line: [[700, 0], [700, 20]]}]"])
    assert result.exit_code == 0, result.output
    image = pv.read(out / "envelopes.vti")
    nx, ny, _ = image.dimensions
    depth = np.asarray(image["max_depth"]).reshape(ny, nx)
    arrival = np.asarray(image["arrival_time"]).reshape(ny, nx)
    x = image.origin[0] + image.spacing[0] * np.arange(nx)
    assert np.all(np.abs(depth[:, x < 400] - 10.0) < 0.3)          # upstream stays 10 m deep for a while
    reached = np.isfinite(arrival[1]) & (x > 520)
    assert np.all(np.diff(arrival[1][reached]) >= 0) and np.any(reached)   # the front arrives later further out
    assert np.all(np.isnan(arrival[1][x > 500 + 2 * math.sqrt(9.81 * 10) * 20 + 50]))   # beyond Ritter's tip: dry
    with open(out / "gauges.csv") as fh:
        assert fh.readline().strip() == "time,gauge,depth,free_surface,velocity_x,velocity_y"
    assert (out / "sections.csv").exists()


@pytest.mark.parametrize("changes, key, fragment", [
    ({"gauges": [{"name": "G1", "point": [5000, 0]}]}, "gauges[0].point", "outside the domain"),
    ({"gauges": [{"name": "G1", "point": 10}, {"name": "G1", "point": 20}]}, "gauges[1].name", "used twice"),
    ({"gauges": [{"name": "a b", "point": 10}]}, "gauges[0].name", "must be a word"),
    ({"gauges": [{"name": "G", "pont": 10}]}, "gauges[0].pont", "did you mean 'point'"),
    ({"sections": [{"name": "S", "x": 2000}]}, "sections[0].x", "must lie inside"),
    ({"sections": [{"name": "S", "line": [[1, 0], [1, 1]]}]}, "sections[0].line", "a 1D section is a point"),
    ({"envelopes": {"spacing": 0}}, "envelopes.spacing", "must be > 0"),
    ({"time.gauge_interval": -1}, "time.gauge_interval", "must be > 0"),
])
def test_bad_probes_are_one_line_errors(changes, key, fragment):
    with pytest.raises(CaseError, match="^" + key.replace("[", r"\[").replace("]", r"\]") + ": ") as info:
        shallowsim.load_case("dambreak_1d_sph", changes)
    assert fragment in str(info.value) and "\n" not in str(info.value)
