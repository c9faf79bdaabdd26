"""Case-file validation: every malformed or inconsistent input is one `CaseError` line naming the key.

These tests call `parse_case(dict)` / `load_case(path, overrides)` directly; nothing here runs the solver.
"""
import copy
import re

import numpy as np
import pytest

from shallowsim import fields
from shallowsim.case import CaseError, apply_overrides, load_case, parse_case
from shallowsim.sph.parameters import SOURCE_PRESET, SPHParameters

DELETE = object()


def dambreak_1d(**changes):
    """A small valid 1D dam break, with `changes` {"dotted.key": value} applied (see `edit`)."""
    data = {
        "name": "t1d",
        "method": "sph",
        "time": {"end": 2.0, "cfl": 0.4, "output_interval": 1.0},
        "domain": {"interval": [0.0, 100.0]},
        "particles": {"count": 100},
        "initial": {"depth": {"type": "dam_break", "position": 50.0, "upstream": 10.0, "downstream": 1.0}},
    }
    return edit(data, changes)


def column_2d(**changes):
    """A small valid 2D case: a water column in a 10 m x 10 m box."""
    data = {
        "name": "t2d",
        "method": "sph",
        "time": {"end": 1.0, "output_interval": 0.5},
        "domain": {"rectangle": {"x": [0.0, 10.0], "y": [0.0, 10.0]}},
        "particles": {"spacing": 0.5},
        "initial": {"depth": {"type": "column", "center": [5.0, 5.0], "radius": 2.0,
                              "inside": 2.0, "outside": 0.5}},
    }
    return edit(data, changes)


def edit(data, changes):
    """Apply {"a.b.c": value} edits to a deep copy of `data` (value DELETE removes the key)."""
    data = copy.deepcopy(data)
    for dotted, value in changes.items():
        node = data
        *parents, last = dotted.split(".")
        for part in parents:
            node = node.setdefault(part, {})
        if value is DELETE:
            node.pop(last, None)
        else:
            node[last] = value
    return data


def expect_error(data, key, *fragments):
    """parse_case(data) raises a one-line CaseError starting with 'key: ' and containing `fragments`."""
    with pytest.raises(CaseError, match="^" + re.escape(key) + ": ") as info:
        parse_case(data)
    message = str(info.value)
    assert "\n" not in message and "\r" not in message, message
    for fragment in fragments:
        assert fragment in message, f"{fragment!r} not in {message!r}"
    return message


# --------------------------------------------------------------------------- valid input
def test_small_cases_parse_with_expected_values():
    case = parse_case(dambreak_1d())
    assert case.dim == 1 and case.method == "sph"
    assert case.particles.spacing == pytest.approx(1.0)
    assert case.particles.count_requested == 100
    assert isinstance(case.initial.depth, fields.DamBreak)
    np.testing.assert_allclose(case.time.output_times(), [0.0, 1.0, 2.0])

    case = parse_case(column_2d())
    assert case.dim == 2 and case.domain.area == pytest.approx(100.0)
    assert case.particles.spacing == 0.5 and case.particles.count_requested is None
    assert case.time.cfl == 0.4 and case.time.dt is None        # neither cfl nor dt: CFL 0.4


BUNDLED = {"cylindrical_sph", "dambreak_1d_sph", "dambreak_channel_sph", "stagnation",
           "dambreak_channel", "channel_converging", "channel_diverging", "channel_contraction_slight",
           "channel_contraction_sudden", "cylindrical", "cylindrical_square",
           "dambreak_dry_1d_sph", "dambreak_dry_channel_sph", "beach_runup_sph",
           "bump_subcritical", "bump_transcritical", "bump_shock", "thacker_planar"}


def test_all_bundled_cases_parse(cases_dir):
    files = sorted(cases_dir.glob("*.yaml"))
    assert {f.stem for f in files} == BUNDLED
    for f in files:
        case = load_case(f)
        assert case.name == f.stem
        assert case.description and "\n" not in case.description
        assert case.time.output_times()[-1] == pytest.approx(case.time.end)


# --------------------------------------------------------------------------- missing / wrong type
@pytest.mark.parametrize("key", ["name", "method", "time", "time.end", "domain", "particles", "initial"])
def test_missing_required_key(key):
    expect_error(dambreak_1d(**{key: DELETE}), key, "is required")


@pytest.mark.parametrize("key, value, problem", [
    ("time.end", "ten", "must be a number, got the text 'ten'"),
    ("time.cfl", "0.4s", "must be a number, got the text '0.4s'"),
    ("initial.depth.upstream", "deep", "must be a number"),
    ("particles.count", "many", "must be a number"),
    ("time.end", True, "must be a number, got a boolean (True)"),
    ("particles.count", False, "must be a number, got a boolean (False)"),
    ("physics.g", True, "must be a number, got a boolean"),
    ("time", [1, 2], "must be a mapping, got a list"),
    ("particles", [100], "must be a mapping, got a list"),
    ("initial", [{"depth": 1}], "must be a mapping, got a list"),
    ("physics", [9.81], "must be a mapping, got a list"),
    ("sph", ["wendland_c2"], "must be a mapping, got a list"),
    ("time", None, "must be a mapping, got nothing"),
    ("domain.interval", [0, "x"], "must be a list of numbers, got the text 'x' at position 1"),
    ("domain.interval", {"start": 0, "end": 1}, "must be a list of numbers, got a mapping"),
    ("domain.interval", [0, 1, 2], "must have 2 numbers, got 3"),
    ("particles.count", 2.5, "must be a whole number, got 2.5"),
    ("initial.depth.direction", "east", "must be [dx, dy]"),
    ("initial.velocity", "fast", "must be a list of numbers"),
    ("description", ["a", "b"], "must be text, got a list"),
    ("name", "two words", "must be a word"),
])
def test_wrong_type(key, value, problem):
    expect_error(dambreak_1d(**{key: value}), key, problem)


def test_non_finite_and_out_of_range_numbers():
    expect_error(dambreak_1d(**{"time.end": -1}), "time.end", "must be > 0, got -1")
    expect_error(dambreak_1d(**{"time.cfl": float("nan")}), "time.cfl", "must be finite")
    expect_error(dambreak_1d(**{"time.cfl": 3}), "time.cfl", "must be <= 2")
    expect_error(dambreak_1d(**{"particles.count": 0}), "particles.count", "must be >= 1, got 0")
    expect_error(dambreak_1d(**{"physics.manning": 2}), "physics.manning", "must be <= 1")
    expect_error(dambreak_1d(**{"initial.depth": float("inf")}), "initial.depth", "must be finite")
    expect_error(dambreak_1d(**{"domain.interval": [10, 0]}), "domain.interval", "end > start")


# --------------------------------------------------------------------------- depths
@pytest.mark.parametrize("base, key, value", [
    (dambreak_1d, "initial.depth", -1),                                         # a plain number
    (dambreak_1d, "initial.depth", {"type": "constant", "value": -2}),          # constant field
    (dambreak_1d, "initial.depth.upstream", -1),
    (dambreak_1d, "initial.depth.downstream", -0.5),
    (column_2d, "initial.depth.inside", -1),
    (column_2d, "initial.depth.outside", -0.1),
])
def test_negative_depth(base, key, value):
    data = base(**{key: value})
    named = key if not isinstance(value, dict) else key + ".value"
    expect_error(data, named, "must be >= 0, got")


def test_negative_depth_in_regions():
    square = [[1, 1], [4, 1], [4, 4], [1, 4]]
    regions = {"type": "regions", "default": 1.0, "regions": [{"polygon": square, "value": -3}]}
    msg = expect_error(column_2d(**{"initial.depth": regions}), "initial.depth.regions[0].value", "must be >= 0")
    assert msg == "initial.depth.regions[0].value: must be >= 0, got -3"
    regions = {"type": "regions", "default": -1.0, "regions": [{"polygon": square, "value": 3}]}
    expect_error(column_2d(**{"initial.depth": regions}), "initial.depth.default", "must be >= 0, got -1")
    # a free surface is an elevation and may be negative, but a missing value names the region
    regions = {"type": "regions", "default": 1.0, "regions": [{"polygon": square}]}
    expect_error(column_2d(**{"initial.depth": DELETE, "initial.free_surface": regions}),
                 "initial.free_surface.regions[0].value", "is required")


def test_exact_message_format():
    with pytest.raises(CaseError) as info:
        parse_case(dambreak_1d(**{"initial.depth.upstream": -1}))
    assert str(info.value) == "initial.depth.upstream: must be >= 0, got -1"


def test_whole_domain_dry():
    expect_error(dambreak_1d(**{"initial.depth.upstream": 0, "initial.depth.downstream": 0}),
                 "initial.depth", "dry")


# --------------------------------------------------------------------------- polygons
@pytest.mark.parametrize("polygon, key, problem", [
    ([[0, 0], [1, 0]], "domain.polygon", "needs at least 3 points, got 2"),
    ([[0, 0], [1, 0], [0, 0]], "domain.polygon", "at least 3 distinct vertices"),
    ([[0, 0], [5, 0], [10, 0]], "domain.polygon", "zero area"),
    ([[0, 0], [10, 0], [10, 0], [10, 10], [0, 10]], "domain.polygon[1]", "repeats the next vertex"),
    ([[0, 0], [10, 10], [10, 0], [0, 10]], "domain.polygon", "self-intersecting"),      # symmetric bow-tie
    ([[0, 0], [20, 20], [20, 0], [0, 10]], "domain.polygon", "self-intersecting"),      # lopsided bow-tie
    ([[0, 0], [10, 0], [10, "a"]], "domain.polygon[2]", "must be a list of numbers"),
    ([[0, 0], [10, 0], [10]], "domain.polygon[2]", "must have 2 numbers, got 1"),
    ("square", "domain.polygon", "must be a list of [x, y] pairs"),
])
def test_bad_polygon(polygon, key, problem):
    expect_error(column_2d(**{"domain": {"polygon": polygon}}), key, problem)


def test_closed_polygon_accepted():
    case = parse_case(column_2d(**{"domain": {"polygon": [[0, 0], [10, 0], [10, 10], [0, 10], [0, 0]]}}))
    assert case.domain.vertices.shape == (4, 2) and case.domain.area == pytest.approx(100.0)


def test_bad_region_polygon():
    regions = {"type": "regions", "default": 1.0,
               "regions": [{"polygon": [[1, 1], [4, 4], [4, 1], [1, 4]], "value": 2.0}]}
    expect_error(column_2d(**{"initial.depth": regions}), "initial.depth.regions[0].polygon", "self-intersecting")


def test_domain_needs_exactly_one_shape():
    expect_error(dambreak_1d(**{"domain.rectangle": {"x": [0, 1], "y": [0, 1]}}), "domain",
                 "exactly one of interval", "got interval and rectangle")
    expect_error(dambreak_1d(**{"domain": {}}), "domain", "exactly one of interval")
    expect_error(column_2d(**{"domain.rectangle": {"x": [0, 10]}}), "domain.rectangle.y", "is required")


# --------------------------------------------------------------------------- unknown keys, choices
@pytest.mark.parametrize("key, suggestion", [
    ("tiem", "time"),
    ("partciles", "particles"),
    ("time.ned", "end"),
    ("sph.kernal", "kernel"),
    ("initial.depth.upstrem", "upstream"),
    ("domain.rectangel", "rectangle"),
])
def test_unknown_key_suggests_closest(key, suggestion):
    expect_error(dambreak_1d(**{key: 1}), key, f"unknown key (did you mean '{suggestion}'?)")


def test_unknown_key_without_close_match_lists_valid_keys():
    msg = expect_error(dambreak_1d(zzzz=1), "zzzz", "unknown key", "valid keys:", "time", "particles")
    assert "did you mean" not in msg
    expect_error(dambreak_1d(**{"output.format": "vtu"}), "output.format", "unknown key")


@pytest.mark.parametrize("key, value, suggestion", [
    ("method", "sphh", "sph"),
    ("particles.layout", "hexx", "hex"),
    ("sph.kernel", "wendlnd_c2", "wendland_c2"),
    ("sph.viscosity", "monagan", "monaghan"),
    ("sph.correction", "partal", "partial"),
    ("sph.smoothing_length", "fixd", "fixed"),
    ("sph.preset", "sorce", "source"),
    ("time.integrator", "newmrk", "newmark"),
    ("initial.depth.type", "dambreak", "dam_break"),
    ("reference", "stokr", "stoker"),
])
def test_bad_choice_suggests_closest(key, value, suggestion):
    shown = "reference.type" if key == "reference" else key
    expect_error(dambreak_1d(**{key: value}), shown, "must be one of", f"did you mean '{suggestion}'?")


def test_bad_choice_lists_the_choices():
    expect_error(dambreak_1d(**{"method": 7}), "method", "must be one of nvm, sph, got a number (7)")
    expect_error(dambreak_1d(**{"sph.viscosity": "zzz"}), "sph.viscosity", "monaghan, riemann")


# --------------------------------------------------------------------------- exclusive pairs
@pytest.mark.parametrize("changes, key, problem", [
    ({"particles.spacing": 1.0}, "particles", "exactly one of spacing or count"),
    ({"particles.count": DELETE}, "particles", "exactly one of spacing or count"),
    ({"time.dt": 0.01}, "time", "either cfl or dt, not both"),
    ({"initial.free_surface": 2.0}, "initial", "exactly one of depth or free_surface"),
    ({"initial.depth": DELETE}, "initial", "exactly one of depth or free_surface"),
    ({"time.output_times": [1.0]}, "time", "either output_interval or output_times, not both"),
])
def test_exclusive_pairs(changes, key, problem):
    expect_error(dambreak_1d(**changes), key, problem)


def test_dt_instead_of_cfl():
    case = parse_case(dambreak_1d(**{"time.cfl": DELETE, "time.dt": 0.02}))
    assert case.time.dt == 0.02 and case.time.cfl is None
    expect_error(dambreak_1d(**{"time.cfl": DELETE, "time.dt": 1e-9}), "time.dt", "time.max_steps")


# --------------------------------------------------------------------------- output times
def test_output_interval_longer_than_end_writes_start_and_end():
    case = parse_case(dambreak_1d(**{"time.output_interval": 5.0}))
    assert list(case.time.output_times()) == [0.0, 2.0]


@pytest.mark.parametrize("times, bad", [([0.5, 3.0], "3"), ([0.0, 1.0], "0"), ([-1.0], "-1")])
def test_output_times_out_of_range(times, bad):
    data = dambreak_1d(**{"time.output_interval": DELETE, "time.output_times": times})
    expect_error(data, "time.output_times", "must lie in (0, time.end = 2]", f"got {bad}")


def test_output_times_valid_and_malformed():
    case = parse_case(dambreak_1d(**{"time.output_interval": DELETE, "time.output_times": [1.5, 0.5]}))
    np.testing.assert_allclose(case.time.output_times(), [0.0, 0.5, 1.5, 2.0])
    expect_error(dambreak_1d(**{"time.output_interval": DELETE, "time.output_times": "1, 2"}),
                 "time.output_times", "must be a list of numbers")


# --------------------------------------------------------------------------- bed profiles, rasters
@pytest.mark.parametrize("points, key, problem", [
    ([[0, 0], [60, 1], [40, 2]], "bed.points[2]", "x must increase, got 40 after 60"),
    ([[0, 0], [0, 1]], "bed.points[1]", "x must increase, got 0 after 0"),
    ([[0, 0]], "bed.points", "needs at least 2 points"),
])
def test_bad_profile(points, key, problem):
    expect_error(dambreak_1d(bed={"type": "profile", "points": points}), key, problem)


def raster_case(tmp_path, filename):
    """A 2D case file in tmp_path whose bed is the raster `filename` (relative to the case file)."""
    path = tmp_path / "case.yaml"
    path.write_text(
        "name: r\nmethod: sph\ntime: {end: 1.0}\n"
        "domain: {rectangle: {x: [0, 10], y: [0, 10]}}\nparticles: {spacing: 1.0}\n"
        f"bed: {{type: raster, file: {filename}}}\n"
        "initial: {free_surface: 5.0}\n")
    return path


def expect_raster_error(tmp_path, filename, *fragments):
    with pytest.raises(CaseError, match=r"^bed\.file: ") as info:
        load_case(raster_case(tmp_path, filename))
    assert "\n" not in str(info.value)
    for fragment in fragments:
        assert fragment in str(info.value), str(info.value)


def test_raster_valid_relative_to_case_file(tmp_path):
    (tmp_path / "bed.asc").write_text("ncols 3\nnrows 2\nxllcorner 0\nyllcorner 0\ncellsize 10\n"
                                      "1 2 3\n4 5 6\n")
    case = load_case(raster_case(tmp_path, "bed.asc"))
    assert isinstance(case.bed, fields.Raster)
    np.savez(tmp_path / "bed.npz", x=np.array([0.0, 10.0]), y=np.array([0.0, 10.0]), z=np.zeros((2, 2)))
    assert isinstance(load_case(raster_case(tmp_path, "bed.npz")).bed, fields.Raster)


def test_raster_missing_file(tmp_path):
    expect_raster_error(tmp_path, "nowhere.asc", "no such file", "nowhere.asc")


def test_raster_asc_header_lacks_ncols(tmp_path):
    (tmp_path / "bed.asc").write_text("nrows 2\ncellsize 1\n1 2\n3 4\n")
    expect_raster_error(tmp_path, "bed.asc", "bed.asc", "lacks ncols")


def test_raster_asc_wrong_value_count(tmp_path):
    (tmp_path / "bed.asc").write_text("ncols 2\nnrows 2\ncellsize 1\n1 2 3\n")
    expect_raster_error(tmp_path, "bed.asc", "has 3 values, header says 2 x 2")


def test_raster_asc_with_nodata_is_rejected(tmp_path):
    (tmp_path / "bed.asc").write_text("ncols 2\nnrows 2\ncellsize 1\nNODATA_value -9999\n1 2\n-9999 4\n")
    expect_raster_error(tmp_path, "bed.asc", "bed.asc")


def test_raster_smaller_than_the_domain(tmp_path):
    """(NODATA, now read as missing and checked where the domain reads it, is tested in test_dem.py.)"""
    (tmp_path / "bed.asc").write_text("ncols 2\nnrows 2\ncellsize 1\nNODATA_value -9999\n1 2\n-9999 4\n")
    expect_raster_error(tmp_path, "bed.asc", "the domain reaches (10, 0), outside bed.asc's extent [0, 2] x [0, 2]")


def test_raster_npz_missing_arrays(tmp_path):
    np.savez(tmp_path / "bed.npz", x=np.arange(3.0), y=np.arange(3.0))
    expect_raster_error(tmp_path, "bed.npz", "missing array(s) z")


def test_raster_npz_not_an_archive(tmp_path):
    np.save(tmp_path / "grid.npy", np.zeros((2, 2)))
    (tmp_path / "grid.npy").rename(tmp_path / "bed.npz")     # a single array, not an archive
    expect_raster_error(tmp_path, "bed.npz", "bed.npz")
    (tmp_path / "junk.npz").write_text("not numpy")
    expect_raster_error(tmp_path, "junk.npz", "junk.npz")


def test_raster_wrong_suffix_and_not_for_depth(tmp_path):
    (tmp_path / "bed.txt").write_text("1 2 3")
    expect_raster_error(tmp_path, "bed.txt", ".asc", ".npz")
    expect_error(dambreak_1d(**{"initial.depth": {"type": "raster", "file": "x.asc"}}),
                 "initial.depth.type", "must be one of")


# --------------------------------------------------------------------------- references
def test_stoker_needs_a_wet_downstream():
    expect_error(dambreak_1d(**{"initial.depth.downstream": 0, "reference": "stoker"}), "reference",
                 "stoker needs 0 < downstream < upstream", "ritter")


def test_ritter_needs_a_dry_downstream():
    expect_error(dambreak_1d(reference="ritter"), "reference", "downstream depth must be 0")
    case = parse_case(dambreak_1d(**{"initial.depth.downstream": 0, "reference": "ritter"}))
    assert case.reference.kind == "ritter" and case.reference.params["upstream"] == 10.0


def test_reference_needs_a_dam_break():
    expect_error(column_2d(reference="stoker"), "reference", "dam_break")
    expect_error(dambreak_1d(**{"reference": {"type": "stoker", "leval": 1}}), "reference.leval",
                 "did you mean 'level'?")


def test_stoker_reference_takes_the_dam():
    case = parse_case(dambreak_1d(reference="stoker"))
    assert case.reference.params == {"position": 50.0, "upstream": 10.0, "downstream": 1.0}


# --------------------------------------------------------------------------- sph settings, boundaries
def test_sph_preset_source_gives_the_source_settings():
    case = parse_case(dambreak_1d(sph={"preset": "source"}))
    for key, value in SOURCE_PRESET.items():
        assert getattr(case.options["sph"], key) == value, key
    # keys given next to the preset override it
    case = parse_case(dambreak_1d(sph={"preset": "source", "viscosity": "monaghan"}))
    assert case.options["sph"].viscosity == "monaghan" and case.options["sph"].kernel == SOURCE_PRESET["kernel"]
    assert parse_case(dambreak_1d(sph={"preset": "default"})).options["sph"] == SPHParameters()


def test_truncated_gaussian_needs_fixed_smoothing_length():
    expect_error(dambreak_1d(sph={"kernel": "gaussian_truncated"}), "sph.kernel", "smoothing_length: fixed")
    assert parse_case(dambreak_1d(sph={"kernel": "gaussian_truncated", "smoothing_length": "fixed"}))


def test_open_boundaries_parse():
    data = column_2d(**{"domain.boundaries": [{"edges": [3], "kind": "inflow", "discharge": 1.5, "depth": 0.4},
                                              {"edges": [1], "kind": "outflow", "depth": 2.0}]})
    case = parse_case(data)
    assert case.domain.edge_kinds == ["wall", "outflow", "wall", "inflow"]
    inflow, outflow = sorted(case.domain.open_edges, key=lambda e: e.kind)
    assert (inflow.index, inflow.discharge, inflow.depth) == (3, 1.5, 0.4)
    assert (outflow.index, outflow.depth) == (1, 2.0)
    free = parse_case(column_2d(**{"domain.boundaries": [{"edges": [1], "kind": "outflow"}]}))
    assert free.domain.open_edges[0].depth is None
    table = parse_case(column_2d(**{"domain.boundaries": [{"edges": [3], "kind": "inflow",
                                                           "hydrograph": [[0, 0.0], [10, 2.0]]}]}))
    edge = table.domain.open_edges[0]
    assert edge.discharge_at(5.0) == 1.0 and edge.inflow_volume(0.0, 10.0) == pytest.approx(10.0)


def test_open_edges_follow_a_clockwise_polygon():
    """Edges are numbered as written; a clockwise polygon is stored reversed, its kinds with it."""
    clockwise = [[0, 0], [0, 10], [10, 10], [10, 0]]         # edge 0: x = 0 (left), edge 2: x = 10 (right)
    case = parse_case(column_2d(**{"domain.rectangle": DELETE, "domain.polygon": clockwise,
                                   "domain.boundaries": [{"edges": [0], "kind": "inflow", "discharge": 1.0},
                                                         {"edges": [2], "kind": "outflow"}]}))
    v = case.domain.vertices
    for edge in case.domain.open_edges:
        a, b = v[edge.index], v[(edge.index + 1) % len(v)]
        assert a[0] == b[0] == (0.0 if edge.kind == "inflow" else 10.0)
        assert case.domain.edge_kinds[edge.index] == edge.kind


def test_bad_open_boundaries():
    def boundary(**item):
        return column_2d(**{"domain.boundaries": [{"edges": [3], **item}]})
    expect_error(boundary(kind="inflow"), "domain.boundaries[0]", "exactly one of discharge")
    expect_error(boundary(kind="inflow", discharge=1.0, hydrograph=[[0, 1], [1, 1]]), "domain.boundaries[0]",
                 "exactly one of discharge")
    expect_error(boundary(kind="inflow", discharge=-1.0), "domain.boundaries[0].discharge", ">= 0")
    expect_error(boundary(kind="inflow", hydrograph=[[0, 1], [0, 2]]), "domain.boundaries[0].hydrograph",
                 "times must increase")
    expect_error(boundary(kind="inflow", hydrograph=[[0, 1]]), "domain.boundaries[0].hydrograph", "two [t, q]")
    expect_error(boundary(kind="outflow", discharge=1.0), "domain.boundaries[0].discharge", "inflow edges")
    expect_error(boundary(kind="outflow", depth=-2), "domain.boundaries[0].depth", "> 0")
    expect_error(boundary(kind="wall", depth=1.0), "domain.boundaries[0].depth", "not walls")
    twice = column_2d(**{"domain.boundaries": [{"edges": [3], "kind": "outflow"},
                                               {"edges": [3], "kind": "inflow", "discharge": 1.0}]})
    expect_error(twice, "domain.boundaries[1].edges", "edge 3 is given twice")


def test_bad_boundary_entries():
    expect_error(column_2d(**{"domain.boundaries": [{"edges": [4], "kind": "wall"}]}),
                 "domain.boundaries[0].edges", "0..3")
    expect_error(column_2d(**{"domain.boundaries": [{"kind": "wall"}]}),
                 "domain.boundaries[0].edges", "is required")
    expect_error(column_2d(**{"domain.boundaries": {"edges": [0]}}), "domain.boundaries", "must be a list")
    expect_error(column_2d(**{"domain.boundaries": [{"edges": [0], "kind": "wal"}]}),
                 "domain.boundaries[0].kind", "did you mean 'wall'?")
    case = parse_case(column_2d(**{"domain.boundaries": [{"edges": [0, 1, 2, 3], "kind": "wall"}]}))
    assert list(case.domain.edge_kinds) == ["wall"] * 4


def test_dimension_checks():
    expect_error(dambreak_1d(**{"particles.layout": "polar"}), "particles.layout", "2D")
    expect_error(dambreak_1d(**{"initial.velocity": [1.0, 2.0]}), "initial.velocity", "no y velocity")
    column = {"type": "column", "center": [0, 0], "radius": 1, "inside": 2, "outside": 1}
    expect_error(dambreak_1d(**{"initial.depth": column}), "initial.depth", "need a 2D domain")


# --------------------------------------------------------------------------- YAML files
def write(tmp_path, text, name="case.yaml"):
    path = tmp_path / name
    path.write_text(text) if isinstance(text, str) else path.write_bytes(text)
    return path


def test_invalid_yaml_names_the_line(tmp_path):
    path = write(tmp_path, "name: x\nmethod: sph\ntime: [1, 2\n")
    with pytest.raises(CaseError, match=r"^case\.yaml: not valid YAML at line \d+") as info:
        load_case(path)
    message = str(info.value)
    assert "\n" not in message
    assert "line 4" in message and "opened at line 3" in message      # where it ended and where the list began


def test_invalid_yaml_indentation(tmp_path):
    path = write(tmp_path, "name: x\ntime:\n  end: 1\n   cfl: 0.4\n")
    with pytest.raises(CaseError, match=r"^case\.yaml: not valid YAML at line 4"):
        load_case(path)


@pytest.mark.parametrize("text, problem", [
    ("- a\n- b\n", "must be a YAML mapping, got a list"),
    ("", "must be a YAML mapping, got nothing"),
    ("just text\n", "must be a YAML mapping, got the text 'just text'"),
])
def test_yaml_that_is_not_a_mapping(tmp_path, text, problem):
    with pytest.raises(CaseError, match=re.escape(problem)):
        load_case(write(tmp_path, text))


def test_unreadable_case_files(tmp_path):
    with pytest.raises(CaseError, match="no such case file"):
        load_case(tmp_path / "missing.yaml")
    with pytest.raises(CaseError, match="not a text file"):
        load_case(write(tmp_path, b"\xff\xfe\x00\x01name: x\n"))
    with pytest.raises(CaseError, match="must be a regular file, got a folder"):
        load_case(tmp_path)


def test_yaml_python_tags_are_not_executed(tmp_path):
    marker = tmp_path / "pwned"
    path = write(tmp_path, f"name: !!python/object/apply:os.system ['touch {marker}']\n")
    with pytest.raises(CaseError, match="not valid YAML"):
        load_case(path)
    assert not marker.exists()


def test_yaml_exponent_numbers(tmp_path):
    """PyYAML reads 1e-3 as text (YAML 1.1); case files and --set read it as a number."""
    text = ("name: e\nmethod: sph\ntime: {end: 2e0, dt: 1e-3, output_interval: 1.0E0}\n"
            "domain: {interval: [0, 1e2]}\nparticles: {count: 1e2}\n"
            "initial: {depth: {type: dam_break, position: 5.0e+1, upstream: 10, downstream: 1}}\n")
    case = load_case(write(tmp_path, text))
    assert case.time.dt == 1e-3 and case.time.end == 2.0 and case.particles.count_requested == 100
    assert case.domain.area == pytest.approx(100.0)


def test_one_line_messages_for_multiline_text(tmp_path):
    path = write(tmp_path, "name: x\nmethod: sph\ntime:\n  end: |\n    ten\n    seconds\n")
    with pytest.raises(CaseError, match=r"^time\.end: must be a number") as info:
        load_case(path)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("data", [
    dambreak_1d(**{"time.end": "a\nb"}),
    dambreak_1d(**{"method": "s\nph"}),
    dambreak_1d(**{"name": "x" * 500 + "\n y"}),
    dambreak_1d(**{"time.ti\nme": 1}),
    dambreak_1d(**{"domain.interval": ["a\nb", 2]}),
    dambreak_1d(**{"particles": "many\nparticles"}),
    dambreak_1d(**{"initial.depth.type": "dam\nbreak"}),
])
def test_every_message_is_one_line(data):
    with pytest.raises(CaseError) as info:
        parse_case(data)
    message = str(info.value)
    assert "\n" not in message and len(message) < 300, message
    assert re.match(r"^[^:]+: \S", message), message


# --------------------------------------------------------------------------- --set overrides
@pytest.fixture
def case_file(tmp_path):
    import yaml
    path = tmp_path / "case.yaml"
    path.write_text(yaml.safe_dump(dambreak_1d()))
    return path


def test_set_typed_values(case_file):
    case = load_case(case_file, ["particles.spacing=0.5"])
    assert case.particles.spacing == 0.5 and isinstance(case.particles.spacing, float)
    assert case.particles.count_requested is None                     # spacing replaced count
    case = load_case(case_file, ["time.dt=0.02"])
    assert case.time.dt == 0.02 and case.time.cfl is None             # dt replaced cfl
    case = load_case(case_file, ["time.dt=1e-3"])
    assert case.time.dt == 1e-3
    case = load_case(case_file, ["initial.depth.upstream=7", "sph.kernel=gaussian", "time.end=4"])
    assert case.initial.depth.upstream == 7.0 and case.options["sph"].kernel == "gaussian" and case.time.end == 4.0
    case = load_case(case_file, ["time.output_times=[0.5, 1.5]"])
    assert case.time.output_interval is None and list(case.time.output_times()) == [0, 0.5, 1.5, 2]


def test_set_interval_replaces_rectangle(cases_dir):
    case = load_case(cases_dir / "stagnation.yaml", ["domain.interval=[0,10]"])
    assert case.dim == 1 and "rectangle" not in case.raw["domain"]
    assert case.domain.area == pytest.approx(10.0)


def test_set_does_not_change_its_input():
    data = dambreak_1d()
    before = copy.deepcopy(data)
    out = apply_overrides(data, ["time.dt=0.1", "particles.spacing=2", "physics.g=9.8"])
    assert data == before
    assert out["time"] == {"end": 2.0, "dt": 0.1, "output_interval": 1.0}
    assert out["particles"] == {"spacing": 2} and out["physics"] == {"g": 9.8}


@pytest.mark.parametrize("item, pattern", [
    ("foo", r"^--set: expected KEY=VALUE, got 'foo'"),
    ("time..end=1", r"^--set: KEY must be a dotted path like particles.spacing, got 'time\.\.end'"),
    ("=3", r"^--set: KEY must be a dotted path like particles.spacing, got ''"),
    ("time.end[0]=1", r"KEY must be a dotted path"),
    ("name.first=x", r"^--set name\.first: name is not a mapping"),
    ("time.end=[1, 2", r"^--set time\.end: value '\[1, 2' is not valid YAML"),
])
def test_set_malformed(case_file, item, pattern):
    with pytest.raises(CaseError, match=pattern) as info:
        load_case(case_file, [item])
    assert "\n" not in str(info.value)


def test_set_invalid_key_path(case_file):
    with pytest.raises(CaseError, match=re.escape("tiem: unknown key (did you mean 'time'?)")):
        load_case(case_file, ["tiem.end=3"])
    with pytest.raises(CaseError, match=re.escape("time.edn: unknown key (did you mean 'end'?)")):
        load_case(case_file, ["time.edn=3"])
    with pytest.raises(CaseError, match=r"^time\.end: must be a number, got the text"):
        load_case(case_file, ["time.end=__import__('os').getcwd()"])     # text, never evaluated
    with pytest.raises(CaseError, match=r"^time\.end: is required"):
        load_case(case_file, ["time.end="])


def test_method_override(case_file):
    lowered = load_case(case_file, [], "nvm")   # case_file is 1D: NVM solves it as a channel
    spacing = lowered.particles.spacing
    assert lowered.dim == 2 and lowered.parameters.columns and lowered.particles.layout == "square"
    assert np.allclose(lowered.domain.bounds[1][1], 4 * spacing)
    assert any("solved as a channel 4 spacings" in w for w in lowered.warnings)
    two_d = ["domain.rectangle={x: [0, 10], y: [0, 2]}", "initial.depth=1.0", "reference=null"]
    assert load_case(case_file, two_d, "nvm").method == "nvm"
    assert load_case(case_file, two_d + ["method=nvm"]).method == "nvm"
    with pytest.raises(CaseError, match=r"^time\.cfl: NVM is stable for CFL <= 0\.5"):
        load_case(case_file, two_d + ["time.cfl=0.8"], "nvm")
    assert load_case(case_file, two_d + ["time.cfl=0.8", "nvm.cfl_limit=1.0"], "nvm").warnings


# --------------------------------------------------------------------------- Thacker's basin and plane
@pytest.mark.parametrize("changes, key, fragment", [
    ({"bed": {"type": "paraboloid", "center": [50, 50], "depth": -1, "radius": 10}}, "bed.depth", "must be > 0"),
    ({"bed": {"type": "paraboloid", "depth": 1, "radius": 10}}, "bed.center", "is required"),
    ({"bed": {"type": "paraboloid", "center": [50, 50], "depth": 1, "radius": 10, "heigth": 2}},
     "bed.heigth", "unknown key"),
    ({"initial.free_surface": {"type": "plane", "point": [0, 0], "value": 1.0}}, "initial.free_surface.gradient",
     "is required"),
    ({"reference": "thacker"}, "reference", "needs a bed of type paraboloid"),
])
def test_basin_plane_and_thacker_inputs(changes, key, fragment):
    data = column_2d(**changes)
    data["initial"].pop("depth", None) if "initial.free_surface" in changes else None
    expect_error(data, key, fragment)


def test_thacker_reference_reads_the_basin_and_the_plane():
    case = load_case("thacker_planar")
    assert case.reference.kind == "thacker"
    assert case.reference.params == {"center": [2.0, 2.0], "h0": 0.1, "a": 1.0, "eta": pytest.approx(0.5)}
    pts = np.array([[2.0, 2.0], [3.0, 2.0], [2.5, 2.0]])
    assert case.bed(pts) == pytest.approx([-0.1, 0.0, -0.075])
    assert case.initial.depth_at(pts, case.bed) == pytest.approx([0.075, 0.075, 0.1])
