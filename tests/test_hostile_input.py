"""Hostile input (issue 14, items 4, 6 and 9): what a careless or malicious user may type gets exit 2 and
one line naming the key and the cause, quickly, before anything is seeded; never a traceback, a hang
or a file written somewhere it should not be.

Most tests call the input layer in-process (`parse_case`, `load_case`); those about blocking reads,
alias bombs with `--set` and click's own errors run the console script with a timeout.
"""
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from click.testing import CliRunner

from shallowsim.case import CaseError, load_case, parse_case
from shallowsim.cli import main
from shallowsim.sweep import load_sweep
from test_case import column_2d, dambreak_1d, edit, expect_error

HUGE = int("9" * 400)           # more digits than a float holds
VERY_HUGE = "9" * 5000           # more than Python converts to int from text


def write(tmp_path, text, name="case.yaml"):
    path = tmp_path / name
    path.write_text(text) if isinstance(text, str) else path.write_bytes(text)
    return path


def dump(data) -> str:
    return yaml.safe_dump(data, sort_keys=False)


def console_script() -> str:
    return str(Path(sys.executable).with_name("shallowsim"))


def script(*args, timeout=120, cwd=None):
    return subprocess.run([console_script(), *map(str, args)], capture_output=True, text=True, timeout=timeout,
                          cwd=cwd)


def assert_one_line_exit_2(proc, *fragments):
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    assert "Traceback" not in proc.stderr and proc.stdout == ""
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), proc.stderr
    for fragment in fragments:
        assert fragment in lines[0], (fragment, lines[0])


# --------------------------------------------------------------------------- numbers: finite and sane
@pytest.mark.parametrize("key, value, fragment", [
    ("time.end", HUGE, "is too large (a number of 400 digits)"),
    ("particles.count", HUGE, "is too large"),
    ("time.end", 1e300, "must be <= 1e+10"),
    ("time.dt", 1e300, "must be <= 1e+10"),
    ("time.max_steps", HUGE, "is too large"),
    ("initial.depth", 1e300, "must be <= 100000"),
    ("initial.depth.upstream", 1e6, "must be <= 100000"),
    ("initial.velocity", [1e9, 0], "must lie within +-10000"),
    ("physics.g", 1e30, "must be <= 1000"),
    ("particles.count", 10 ** 9, "must be <= 2e+07"),
    ("initial.depth.position", 1e300, "must be <= 2e+08"),
    ("initial.depth.ramp", 1e300, "must be <= 1e+08"),
])
def test_numbers_beyond_sane_ranges_name_their_key(key, value, fragment):
    expect_error(dambreak_1d(**{key: value}), key, fragment)


@pytest.mark.parametrize("interval", [[-1e308, 1e308], [0, 1e308], [0, HUGE], [-HUGE, 0], [0, float("inf")]])
def test_interval_ends_beyond_any_domain(interval):
    expect_error(dambreak_1d(**{"domain.interval": interval}), "domain.interval")


def test_a_1e200_wide_square_is_not_called_zero_area():
    big = [[0, 0], [1e200, 0], [1e200, 1e200], [0, 1e200]]
    message = expect_error(column_2d(**{"domain": {"polygon": big}}), "domain.polygon[1]", "must lie within +-1e+08")
    assert "zero area" not in message
    message = expect_error(column_2d(**{"domain.rectangle": {"x": [0, 1e200], "y": [0, 1e200]}}),
                           "domain.rectangle.x", "must lie within")
    assert "zero area" not in message


def test_micrometre_polygon_is_refused_and_a_millimetre_one_accepted():
    tiny = [[0, 0], [2e-6, 0], [2e-6, 1e-6], [0, 1e-6]]
    expect_error(column_2d(**{"domain": {"polygon": tiny}, "particles": {"count": 100},
                              "initial": {"depth": 1e-4}}), "domain.polygon", "at least 0.001 m")
    small = [[0, 0], [2e-3, 0], [2e-3, 1e-3], [0, 1e-3]]
    case = parse_case(column_2d(**{"domain": {"polygon": small}, "particles": {"count": 200},
                                   "initial": {"depth": 1e-4}}))
    assert case.domain.area == pytest.approx(2e-6)


def test_spacing_underflow_and_precision():
    expect_error(dambreak_1d(**{"particles": {"spacing": 1e-300}}), "particles.spacing", "particles; at most 2e+07")
    far = [[1e8 - 1, 0], [1e8, 0], [1e8, 1], [1e8 - 1, 1]]
    expect_error(column_2d(**{"domain": {"polygon": far}, "particles": {"spacing": 1e-3},
                              "initial": {"depth": 1.0}}), "particles.spacing", "too fine for coordinates")


def test_count_one_with_nvm_does_not_blame_the_spacing():
    case = parse_case(column_2d(**{"particles": {"count": 1}, "initial": {"depth": 1.0}, "method": "nvm"}))
    assert case.particles.count_requested == 1
    # a hex lattice of one cell in a long strip: accepted, or refused naming the key the user wrote
    try:
        parse_case(column_2d(**{"particles": {"count": 1, "layout": "hex"}, "initial": {"depth": 1.0},
                                "method": "nvm", "domain.rectangle": {"x": [0, 1], "y": [0, 1000]}}))
    except CaseError as err:
        assert not str(err).startswith("particles.spacing"), err


def test_hydrograph_and_edge_numbers_beyond_range():
    flow = {"edges": [0], "kind": "inflow", "hydrograph": [[0, 1], [1e300, 2]]}
    expect_error(dambreak_1d(**{"domain.boundaries": [flow]}), "domain.boundaries[0].hydrograph", "within")
    flow = {"edges": [HUGE], "kind": "inflow", "discharge": 1}
    expect_error(dambreak_1d(**{"domain.boundaries": [flow]}), "domain.boundaries[0].edges", "whole numbers 0..1")
    flow = {"edges": [0], "kind": "inflow", "discharge": 1e300}
    expect_error(dambreak_1d(**{"domain.boundaries": [flow]}), "domain.boundaries[0].discharge", "must be <=")


def test_levels_of_beds_and_profiles():
    expect_error(dambreak_1d(**{"bed": {"type": "profile", "points": [[0, 0], [100, 1e9]]}}), "bed.points[1]",
                 "level must lie within")
    expect_error(dambreak_1d(**{"bed": {"type": "bump", "center": 10, "height": 1e30}}), "bed.height")
    expect_error(dambreak_1d(**{"initial.depth": {"type": "constant", "value": float("nan")}}),
                 "initial.depth.value", "must be finite")
    # a free surface far above a deep bed: each level is sane, the depth they make is not
    expect_error(dambreak_1d(**{"initial.depth": DELETE_KEY, "initial.free_surface": 9e4, "bed": -9e4}),
                 "initial.free_surface", "gives depths up to")


DELETE_KEY = __import__("test_case").DELETE


def test_checks_section_is_validated():
    expect_error(dambreak_1d(checks={"speed_factor": 0.5}), "checks.speed_factor", "must be >= 1")
    expect_error(dambreak_1d(checks={"dt_failure": 0.5, "dt_warning": 0.1}), "checks.dt_failure", "below")
    expect_error(dambreak_1d(checks={"energy_grwth": 1}), "checks.energy_grwth", "did you mean 'energy_growth'")
    assert parse_case(dambreak_1d(checks={"energy_growth": None})).checks.energy_growth is None
    assert parse_case(dambreak_1d(checks={"energy_growth": 0})).checks.energy_growth == 0


def test_too_many_output_times():
    expect_error(dambreak_1d(**{"time.output_interval": DELETE_KEY,
                                "time.output_times": list(np.linspace(0.01, 2, 150_001))}),
                 "time.output_times", "at most 100000")


# --------------------------------------------------------------------------- names
@pytest.mark.parametrize("name, fragment", [
    (".", "must not start with '.'"), ("..", "must not start with '.'"), (".hidden", "must not start with '.'"),
    ("-rf", "must not start with '-'"), ("a/b", "must be a word"), ("../up", "must be a word"),
    ("a" * 101, "101 characters long; at most 100"), ("a" * 246, "at most 100"), ("a" * 300, "at most 100"),
    ("", "must be a word"), ("nul\x00", "must be a word"),
])
def test_names_are_safe_file_names(name, fragment):
    expect_error(dambreak_1d(name=name), "name", fragment)


def test_a_long_name_is_refused_before_anything_is_written(tmp_path):
    result = CliRunner().invoke(main, ["run", "dambreak_1d_sph", "--set", "name=" + "n" * 300, "--quiet"],
                                catch_exceptions=False)
    assert result.exit_code == 2 and result.stderr.startswith("error: name: is 300 characters long")
    assert "--out" not in result.stderr


# --------------------------------------------------------------------------- YAML: duplicates, depth, aliases
def test_duplicate_keys_name_the_key_and_both_lines(tmp_path):
    path = write(tmp_path, "name: dup\nmethod: sph\ntime:\n  end: 2\n  cfl: 0.4\n  end: 30\n"
                           "domain: {interval: [0, 100]}\nparticles: {count: 100}\ninitial: {depth: 1}\n")
    with pytest.raises(CaseError) as info:
        load_case(path)
    assert str(info.value) == "case.yaml: time.end: given twice, at line 4 and line 6"
    path = write(tmp_path, "name: a\nname: b\n")
    with pytest.raises(CaseError, match=r"name: given twice, at line 1 and line 2"):
        load_case(path)
    path = write(tmp_path, "name: a\ndomain: {polygon: [[0, 0], {x: 1, x: 2}]}\n")
    with pytest.raises(CaseError, match=r"domain\.polygon\[1\]\.x: given twice"):
        load_case(path)


def test_merge_keys_are_not_duplicates(tmp_path):
    # a key given beside a merge (<<) overrides the merged one: that is not a key given twice
    path = write(tmp_path, "x: &b {end: 5.0, cfl: 0.3}\nname: m\ntime: {<<: *b, end: 2.0}\n")
    with pytest.raises(CaseError, match=r"^x: unknown key"):
        load_case(path)


def test_deep_nesting_is_bounded(tmp_path):
    deep = "[" * 5000 + "]" * 5000
    path = write(tmp_path, f"name: deep\nvalue: {deep}\n")
    with pytest.raises(CaseError, match=r"nested more than 32 levels deep"):
        load_case(path)
    with pytest.raises(CaseError, match=r"^--set time\.end: nested more than 32 levels"):
        load_case("dambreak_1d_sph", [f"time.end={deep}"])
    block = "".join(f"{'  ' * k}k{k}:\n" for k in range(2000))
    with pytest.raises(CaseError, match=r"nested more than"):
        load_case(write(tmp_path, block))


ALIAS_BOMB = ("a: &a [x, x, x, x, x, x, x, x, x, x]\nb: &b [*a, *a, *a, *a, *a, *a, *a, *a, *a, *a]\n"
              "c: &c [*b, *b, *b, *b, *b, *b, *b, *b, *b, *b]\nd: &d [*c, *c, *c, *c, *c, *c, *c, *c, *c, *c]\n"
              "e: &e [*d, *d, *d, *d, *d, *d, *d, *d, *d, *d]\nf: &f [*e, *e, *e, *e, *e, *e, *e, *e, *e, *e]\n"
              "g: &g [*f, *f, *f, *f, *f, *f, *f, *f, *f, *f]\nh: &h [*g, *g, *g, *g, *g, *g, *g, *g, *g, *g]\n"
              "i: &i [*h, *h, *h, *h, *h, *h, *h, *h, *h, *h]\n")


def test_alias_bomb_is_refused_quickly_even_with_set(tmp_path):
    path = write(tmp_path, "name: bomb\n" + ALIAS_BOMB)
    with pytest.raises(CaseError, match=r"more than 200000 values once its aliases are expanded"):
        load_case(path, ["time.end=1"])
    # through the console script, bounded by a timeout instead of hanging
    assert_one_line_exit_2(script("check", path, "--set", "time.end=1", timeout=60), "aliases are expanded")
    bomb_value = "{" + ALIAS_BOMB.replace("\n", ", ").rstrip(", ") + "}"
    with pytest.raises(CaseError, match=r"^--set description: "):
        load_case("dambreak_1d_sph", [f"description={bomb_value}"])


def test_recursive_alias(tmp_path):
    with pytest.raises(CaseError, match="refers to the value that contains it"):
        load_case(write(tmp_path, "name: &n [*n]\n"))


def test_yaml_integers_too_long_for_python(tmp_path):
    path = write(tmp_path, dump(dambreak_1d()).replace("end: 2.0", f"end: {VERY_HUGE}"))
    with pytest.raises(CaseError, match=r"^time\.end: is too large \(a number of 5000 digits\)$"):
        load_case(path)
    with pytest.raises(CaseError, match=r"^time\.end: is too large"):
        load_case(path, [f"time.end={VERY_HUGE}"])


@pytest.mark.parametrize("content, fragment", [
    (b"", "must be a YAML mapping, got nothing"),
    (b"\x00\x01\x02\xff" * 100, "not a text file"),
    (b"name: [unclosed\n", "not valid YAML"),
    (b"!!binary aGVsbG8=\n", "must be a YAML mapping"),
    (b"name: !!python/name:os.system x\n", "not valid YAML"),
    (b"? [a, b]\n: c\n", "found unhashable key"),
    (b"name: 2001-01-01\nmethod: sph\n", "name: must be a word"),
])
def test_odd_files(tmp_path, content, fragment):
    with pytest.raises(CaseError) as info:
        load_case(write(tmp_path, content))
    assert fragment in str(info.value) and "\n" not in str(info.value)


def test_an_oversized_case_file_is_not_read(tmp_path):
    path = tmp_path / "big.yaml"
    with open(path, "wb") as fh:
        fh.truncate(17 * 2 ** 20)
    with pytest.raises(CaseError, match="too large for a case file"):
        load_case(path)


# --------------------------------------------------------------------------- files that are not files
def test_case_file_that_is_a_fifo_or_a_device_does_not_block(tmp_path):
    fifo = tmp_path / "case.yaml"
    os.mkfifo(fifo)
    assert_one_line_exit_2(script("check", fifo, timeout=60), "must be a regular file, got a FIFO")
    assert_one_line_exit_2(script("check", "/dev/zero", timeout=60), "must be a regular file")
    with pytest.raises(CaseError, match="must be a regular file, got a folder"):
        load_case(tmp_path)


def raster_case(tmp_path, filename) -> Path:
    data = dambreak_1d(bed={"type": "raster", "file": filename})
    return write(tmp_path, dump(data))


def test_raster_that_is_a_fifo_does_not_block(tmp_path):
    os.mkfifo(tmp_path / "bed.asc")
    proc = script("check", raster_case(tmp_path, "bed.asc"), timeout=60)
    assert_one_line_exit_2(proc, "bed.file:", "must be a regular file, got a FIFO (named pipe)")
    (tmp_path / "dir.npz").mkdir()
    with pytest.raises(CaseError, match=r"^bed\.file: .*must be a regular file, got a folder"):
        load_case(raster_case(tmp_path, "dir.npz"))


def test_text_named_npz_is_not_called_pickled_data(tmp_path):
    (tmp_path / "bed.npz").write_text("x y z\n1 2 3\n")
    with pytest.raises(CaseError) as info:
        load_case(raster_case(tmp_path, "bed.npz"))
    assert "pickle" not in str(info.value) and "not a NumPy .npz archive" in str(info.value)


def test_npz_with_objects_or_huge_arrays(tmp_path):
    np.savez(tmp_path / "obj.npz", x=np.array([0.0, 1.0]), y=np.array([0.0, 1.0]),
             z=np.array([[None, 1], [2, 3]], dtype=object))
    with pytest.raises(CaseError, match="holds Python objects"):
        load_case(raster_case(tmp_path, "obj.npz"))
    # a header claiming 1e10 values is refused before anything is read
    import zipfile
    header = np.lib.format.header_data_from_array_1_0(np.zeros(1))
    header["shape"] = (100_000, 100_000)
    with zipfile.ZipFile(tmp_path / "huge.npz", "w") as archive:
        for key in ("x", "y", "z"):
            with archive.open(f"{key}.npy", "w") as member:
                np.lib.format.write_array_header_1_0(member, header)
    with pytest.raises(CaseError, match="at most 1e\\+08"):
        load_case(raster_case(tmp_path, "huge.npz"))


@pytest.mark.parametrize("text, fragment", [
    ("ncols nan\nnrows 2\ncellsize 1\n1 2\n3 4\n", "ncols is nan"),
    ("ncols 2.5\nnrows 2\ncellsize 1\n1 2\n3 4\n", "whole numbers"),
    ("ncols 2\nnrows 2\ncellsize -1\n1 2\n3 4\n", "cellsize must be > 0"),
    ("ncols 100000\nnrows 100000\ncellsize 1\n1 2\n", "at most 1e+08"),
    ("ncols 2\nnrows 2\ncellsize 1\n1 2\n3 x\n", "ESRI grid values"),
    ("ncols\nnrows 2\ncellsize 1\n1 2\n3 4\n", "has no value"),
    ("ncols 2\nnrows 2\ncellsize 1\n1 2\n3 1e9\n", "levels must lie within"),
])
def test_malformed_esri_grids(tmp_path, text, fragment):
    (tmp_path / "bed.asc").write_text(text)
    with pytest.raises(CaseError) as info:
        load_case(raster_case(tmp_path, "bed.asc"))
    assert str(info.value).startswith("bed.file: ") and fragment in str(info.value), str(info.value)


# --------------------------------------------------------------------------- consistency over the whole domain
def test_a_column_off_the_centre_line_of_a_dry_box_is_accepted():
    off = {"type": "column", "center": [2.0, 8.5], "radius": 1.0, "inside": 1.0, "outside": 0.0}
    case = parse_case(column_2d(**{"initial.depth": off}))
    assert case.initial.depth.center[1] == 8.5
    small = {"type": "column", "center": [7.3, 1.1], "radius": 0.05, "inside": 1.0, "outside": 0.0}
    parse_case(column_2d(**{"initial.depth": small, "particles": {"spacing": 0.02}}))   # smaller than the probe grid
    region = {"type": "regions", "default": 0.0,
              "regions": [{"polygon": [[9.0, 9.0], [9.5, 9.0], [9.5, 9.5]], "value": 1.0}]}
    parse_case(column_2d(**{"initial.depth": region}))
    expect_error(column_2d(**{"initial.depth": {**off, "inside": 0.0}}), "initial.depth", "whole domain dry")


DRY_INFLOW = {"name": "dry_inflow", "method": "sph", "time": {"end": 5.0},
              "domain": {"rectangle": {"x": [0, 50], "y": [0, 5]},
                         "boundaries": [{"edges": [3], "kind": "inflow", "discharge": 1.0}]},
              "particles": {"spacing": 0.5},
              "initial": {"depth": {"type": "dam_break", "position": 40, "upstream": 0, "downstream": 1}}}


@pytest.mark.parametrize("method", ["sph", "nvm"])
def test_both_methods_refuse_an_inflow_edge_on_a_dry_bed(method):
    with pytest.raises(CaseError) as info:
        parse_case(edit(DRY_INFLOW, {"method": method}))
    assert str(info.value).startswith("domain.boundaries: ") and f"{method} needs water along" in str(info.value)
    one_d = edit(DRY_INFLOW, {"method": method, "domain": {"interval": [0, 50], "boundaries": [
        {"edges": [0], "kind": "inflow", "discharge": 1.0}]}})
    with pytest.raises(CaseError, match="needs water along"):
        parse_case(one_d)
    parse_case(edit(DRY_INFLOW, {"method": method, "initial.depth.upstream": 0.5}))   # wet along it: accepted


# --------------------------------------------------------------------------- sweeps
def test_a_million_point_sweep_is_refused_at_once(tmp_path):
    values = ",".join(str(k) for k in range(1000))
    with pytest.raises(CaseError, match=r"^vary: gives 1e\+06 runs .* at most 10000"):
        load_sweep("dambreak_1d_sph", [f"time.end={values}", "time.cfl=0.1,0.2,0.3,0.4,0.5,0.6,0.7,0.8,0.9,1.0",
                                       f"particles.count={','.join(str(k) for k in range(100, 200))}"])


# --------------------------------------------------------------------------- click: one line
@pytest.mark.parametrize("args, fragments", [
    (["check", "dambreak_1d_sph", "--set", "x"], ["error: --set: expected KEY=VALUE, got 'x'"]),
    (["run", "dambreak_1d_sph", "--threads", "0"], ["error: --threads: 0 is not in the range", "--help"]),
    (["run"], ["error: missing argument 'CASE'", "see shallowsim run --help"]),
    (["runn", "dambreak_1d_sph"], ["error: no such command 'runn'"]),
    (["run", "dambreak_1d_sph", "--bogus"], ["error: no such option '--bogus'"]),
    (["plot", "/no/such/folder"], ["error: ", "does not exist"]),
    (["sweep", "dambreak_1d_sph", "--workers", "x"], ["error: --workers: 'x' is not a valid integer"]),
])
def test_usage_errors_are_one_line(args, fragments):
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 2, (result.exit_code, result.output)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in result.output, result.stderr
    for fragment in fragments:
        assert fragment in lines[0], (fragment, lines[0])
