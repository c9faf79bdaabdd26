"""The command line: exit statuses (0 ok, 1 numerical failure, 2 bad input, 130 interrupted),
one-line error messages on stderr (never a traceback), `cases`, `check` and small `run`s.
"""
import json
import re
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
import yaml
from click.testing import CliRunner

from shallowsim import cli
from shallowsim.cli import main

SMALL_RUN = ["dambreak_1d_sph", "--set", "particles.count=200", "--set", "time.end=2",
             "--set", "time.output_interval=1"]
# a fixed step far above the CFL limit (shortened to 1 s by the outputs): the 1D dam break blows up
# and the run monitor stops it at step 4 (t = 4 s), after the outputs at t = 0, 1, 2 and 3 s
FAILING_RUN = ["dambreak_1d_sph", "--set", "particles.count=200", "--set", "time.dt=5", "--set", "sph.seeding=lattice",
               "--set", "time.end=50", "--set", "time.output_interval=1"]

BAD_CASE = """\
name: bad
method: sph
time: {end: 1.0}
domain: {interval: [0, 10]}
particles: {count: 10}
initial:
  depth: {type: dam_break, position: 5, upstream: -1, downstream: 1}
"""


@pytest.fixture
def runner():
    return CliRunner()


def invoke(runner, *args):
    return runner.invoke(main, [str(a) for a in args], catch_exceptions=False)


def assert_bad_input(result, *fragments):
    """Exit 2, one 'error: ...' line on stderr naming the problem, nothing on stdout, no traceback."""
    assert result.exit_code == 2, (result.exit_code, result.stdout, result.stderr)
    assert "Traceback" not in result.stderr and result.stdout == ""
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    for fragment in fragments:
        assert fragment in lines[0], (fragment, lines[0])


def pvd_entries(path: Path):
    root = ET.parse(path).getroot()
    return [(float(d.get("timestep")), d.get("file")) for d in root.iter("DataSet")]


def console_script() -> str:
    script = Path(sys.executable).with_name("shallowsim")
    return str(script) if script.exists() else shutil.which("shallowsim")


def run_script(*args, cwd=None):
    return subprocess.run([console_script(), *map(str, args)], capture_output=True, text=True, timeout=300,
                          cwd=cwd)


# --------------------------------------------------------------------------- bad input -> exit 2
@pytest.mark.parametrize("command", ["check", "run"])
def test_bad_case_file_exit_2(runner, tmp_path, command):
    path = tmp_path / "bad.yaml"
    path.write_text(BAD_CASE)
    result = invoke(runner, command, path, *(["--out", tmp_path / "out"] if command == "run" else []))
    assert_bad_input(result, "initial.depth.upstream: must be >= 0, got -1")
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("text, fragments", [
    ("name: x\ntiem: {end: 1}\n", ["tiem: unknown key (did you mean 'time'?)"]),
    ("name: x\nmethod: sph\ntime: [1, 2\n", ["bad.yaml: not valid YAML at line", "line 3"]),
    ("- just\n- a list\n", ["must be a YAML mapping"]),
    (BAD_CASE.replace("count: 10", "count: 10, spacing: 1"), ["particles: give exactly one of spacing or count"]),
    (BAD_CASE.replace("method: sph", "method: spf"), ["method: must be one of nvm, sph", "did you mean 'sph'?"]),
])
def test_malformed_case_files_exit_2(runner, tmp_path, text, fragments):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    assert_bad_input(invoke(runner, "check", path), *fragments)


def test_nonexistent_case_file(runner, tmp_path):
    assert_bad_input(invoke(runner, "run", tmp_path / "nowhere.yaml"), "nowhere.yaml", "no such case file")
    assert_bad_input(invoke(runner, "check", "no_such_bundled_case"), "no such case file or bundled case")


def test_unknown_set_key(runner):
    assert_bad_input(invoke(runner, "check", "dambreak_1d_sph", "--set", "tiem.end=3"),
                     "tiem: unknown key (did you mean 'time'?)")
    assert_bad_input(invoke(runner, "run", "dambreak_1d_sph", "--set", "particles.cout=3"),
                     "particles.cout: unknown key (did you mean 'count'?)")


def test_malformed_set(runner):
    assert_bad_input(invoke(runner, "check", "dambreak_1d_sph", "--set", "foo"), "--set: expected KEY=VALUE, got 'foo'")
    assert_bad_input(invoke(runner, "check", "dambreak_1d_sph", "--set", "time.end=ten"),
                     "time.end: must be a number, got the text 'ten'")


def test_method_nvm_runs_a_1d_case_as_a_channel(runner, tmp_path):
    result = invoke(runner, "run", *SMALL_RUN, "--method", "nvm", "--out", tmp_path / "out", "--quiet")
    assert result.exit_code == 0, result.stderr
    assert "solved as a channel 4 spacings" in result.stderr      # said, as a warning
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["method"] == "nvm" and summary["status"] == "completed"
    assert summary["volume_relative_change"] == 0.0 and summary["settings"]["layout"] == "square"


def test_out_is_not_a_folder(runner, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert_bad_input(invoke(runner, "run", *SMALL_RUN, "--out", blocker / "sub", "--quiet"), "--out", "cannot create")


def test_click_usage_errors_exit_2(runner):
    result = runner.invoke(main, ["run", "dambreak_1d_sph", "--threads", "0"])
    assert result.exit_code == 2 and "Traceback" not in result.output
    result = runner.invoke(main, ["run", "dambreak_1d_sph", "--method", "fvm"])
    assert result.exit_code == 2
    assert result.stderr == "error: --method: must be one of nvm, sph, got 'fvm'; did you mean 'nvm'?\n"


# --------------------------------------------------------------------------- cases / check
def test_cases_lists_the_bundled_cases(runner, cases_dir):
    result = invoke(runner, "cases")
    assert result.exit_code == 0
    lines = result.stdout.strip().splitlines()
    assert [line.split()[0] for line in lines] == sorted(f.stem for f in cases_dir.glob("*.yaml"))
    assert len(lines) == len(list(cases_dir.glob("*.yaml")))   # one line per bundled case
    for line in lines:
        name = line.split()[0]
        description = yaml.safe_load((cases_dir / f"{name}.yaml").read_text())["description"]
        assert line.split(None, 1)[1].strip() == description.strip()


def test_check_prints_what_would_run(runner):
    result = invoke(runner, "check", "dambreak_1d_sph")
    assert result.exit_code == 0, result.stderr
    out = result.stdout
    assert re.search(r"method: sph$", out, re.M)
    assert re.search(r"particles: 1000 \(square layout, spacing 1 m\)", out)
    assert re.search(r"time step: CFL 0\.4, first dt 0\.0\d+ s", out)
    assert re.search(r"outputs: 31 \(every 1 s to 30 s\)", out)
    assert "reference: stoker" in out
    result = invoke(runner, "check", "dambreak_1d_sph", "--set", "time.dt=0.02")
    assert "time step: fixed 0.02 s" in result.stdout


def test_check_with_output_times(runner):
    # cylindrical_sph lists its output times instead of an interval
    result = invoke(runner, "check", "cylindrical_sph", "--set", "particles.count=400")
    assert result.exit_code == 0, result.stderr
    assert "outputs: 5 (at t = 0, 0.4, 1.5, 2.5, 3.5 s)" in result.stdout


# --------------------------------------------------------------------------- run
def test_small_run_writes_outputs(runner, tmp_path):
    out = tmp_path / "out"
    result = invoke(runner, "run", *SMALL_RUN, "--out", out, "--quiet")
    assert result.exit_code == 0, result.stderr
    assert result.stderr == "" and result.stdout == ""
    pvd, xdmf, summary = out / "dambreak_1d_sph.pvd", out / "dambreak_1d_sph.xdmf", out / "summary.json"
    assert pvd.exists() and xdmf.exists() and summary.exists()
    entries = pvd_entries(pvd)
    assert [t for t, _ in entries] == [0.0, 1.0, 2.0]
    assert all((out / f).exists() for _, f in entries)
    assert len(list(ET.parse(xdmf).getroot().iter("Grid"))) == 1 + 3     # collection + one grid per output
    data = json.loads(summary.read_text())
    assert data["status"] == "completed" and data["particles"] == 200 and data["end_time"] == 2.0
    assert data["output_times"] == [0.0, 1.0, 2.0]


def test_progress_on_stderr_unless_quiet(runner, tmp_path):
    result = invoke(runner, "run", *SMALL_RUN, "--out", tmp_path / "loud", "--threads", "1")
    assert result.exit_code == 0, result.stderr
    assert result.stdout == ""
    assert "dambreak_1d_sph: SPH, 200 particles" in result.stderr
    assert re.search(r"t = +[\d.]+ / 2 s +step +\d+ +dt", result.stderr)
    assert "100.0%" in result.stderr and "status: completed" in result.stderr
    assert json.loads((tmp_path / "loud" / "summary.json").read_text())["machine"]["numba_threads"] == 1

    result = invoke(runner, "run", *SMALL_RUN, "--out", tmp_path / "quiet", "--quiet")
    assert result.exit_code == 0 and result.stderr == ""


def test_numerical_failure_exits_1(runner, tmp_path):
    out = tmp_path / "out"
    result = invoke(runner, "run", *FAILING_RUN, "--out", out, "--quiet")
    assert result.exit_code == 1
    assert "Traceback" not in result.stderr
    last = result.stderr.strip().splitlines()[-1]
    assert re.fullmatch(r"error: failed: step \d+, t = [\d.e+-]+ s: (particle \d+ at \(.*\): .*|.*collapsed.*|the energy grew .*particle \d+ at .*)",
                        last), last
    data = json.loads((out / "summary.json").read_text())
    assert data["status"].startswith("failed: step ")
    assert data["status"] == last[len("error: "):]
    assert data["end_time"] < 50
    # everything written before the failure is indexed and on disk
    entries = pvd_entries(out / "dambreak_1d_sph.pvd")
    times = [t for t, _ in entries]
    assert times == data["output_times"] and len(times) >= 2 and times[0] == 0.0
    assert times == sorted(times) and times[-1] < data["end_time"]
    assert all((out / f).exists() for _, f in entries)


def test_interrupt_exits_130(runner, tmp_path, monkeypatch):
    def interrupt(self, t, end, step, dt):
        raise KeyboardInterrupt
    monkeypatch.setattr(cli.Progress, "__call__", interrupt)
    out = tmp_path / "out"
    result = invoke(runner, "run", *SMALL_RUN, "--out", out)
    assert result.exit_code == 130
    assert "Traceback" not in result.stderr
    data = json.loads((out / "summary.json").read_text())
    assert data["status"].startswith("interrupted")
    assert [t for t, _ in pvd_entries(out / "dambreak_1d_sph.pvd")] == data["output_times"]


def test_interrupt_before_the_run_exits_130(runner, tmp_path, monkeypatch):
    from shallowsim import simulation

    def interrupt(case):
        raise KeyboardInterrupt
    monkeypatch.setattr(simulation, "prepare", interrupt)
    result = invoke(runner, "run", *SMALL_RUN, "--out", tmp_path / "out")
    assert result.exit_code == 130 and "interrupted" in result.stderr


# --------------------------------------------------------------------------- the real console script
def test_script_bad_input_has_no_traceback(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("name: x\nmethod: sph\ntime: [1, 2\n")
    proc = run_script("check", path)
    assert proc.returncode == 2
    assert proc.stdout == "" and "Traceback" not in proc.stderr
    assert proc.stderr.count("\n") == 1 and proc.stderr.startswith("error: bad.yaml: not valid YAML at line")

    (tmp_path / "binary.yaml").write_bytes(b"\xff\xfe\x00\x01")
    proc = run_script("run", tmp_path / "binary.yaml", "--set", "tiem.end=1")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr and proc.stderr.count("\n") == 1

    proc = run_script("run", "dambreak_1d_sph", "--set", "tiem.end=3", cwd=tmp_path)
    assert proc.returncode == 2
    assert proc.stderr == "error: tiem: unknown key (did you mean 'time'?)\n"
    assert not (tmp_path / "runs").exists()


def test_script_numerical_failure_exit_1(tmp_path):
    proc = run_script("run", *FAILING_RUN, "--out", tmp_path / "out", "--quiet")
    assert proc.returncode == 1
    assert "Traceback" not in proc.stderr
    # --quiet keeps the warnings (here: the fixed step is 12.6 x the stable one) and the one error line
    lines = proc.stderr.strip().splitlines()
    assert all(line.startswith("warning: ") for line in lines[:-1]) and "x the stable step" in lines[0]
    assert lines[-1].startswith("error: failed: step ") and sum(line.startswith("error") for line in lines) == 1
    assert json.loads((tmp_path / "out" / "summary.json").read_text())["status"].startswith("failed: ")


def test_the_wheel_carries_the_bundled_cases(tmp_path):
    """A built wheel holds every bundled case as package data (`shallowsim cases` from a pip install lists
    them and runs them by name from any folder; checked by hand in a fresh venv: exit 0)."""
    import zipfile
    root = Path(__file__).resolve().parent.parent
    proc = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(tmp_path), str(root)],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    wheel = next(tmp_path.glob("shallowsim-*.whl"))
    names = set(zipfile.ZipFile(wheel).namelist())
    bundled = {f"shallowsim/cases/{p.name}" for p in (root / "shallowsim" / "cases").glob("*.yaml")}
    assert bundled and bundled <= names
