"""`shallowsim sweep`: product expansion, parallel runs, tables, observed orders, Dask, resume, bad input."""
import csv
import json
import math
import shutil

import numpy as np
import pytest
from click.testing import CliRunner

from shallowsim import sweep as sweeps
from shallowsim.cli import main

SPACINGS = [8, 4, 2]
SWEEP_YAML = """\
case: dambreak_1d_sph
set: {time.end: 10, time.output_interval: 5}
vary:
  particles.spacing: [8, 4, 2]
reference: stoker
workers: 2
"""
NUMERIC = ("spacing", "particles", "steps", "volume_relative_change", "L1", "L2", "Linf", "E1")


def _read_csv(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.fixture(scope="module")
def local_sweep(tmp_path_factory):
    """The 3-run 1D dam break sweep through the CLI, two worker processes."""
    base = tmp_path_factory.mktemp("sweep")
    (base / "dambreak.sweep.yaml").write_text(SWEEP_YAML)
    out = base / "local"
    result = CliRunner().invoke(main, ["sweep", str(base / "dambreak.sweep.yaml"), "--out", str(out)])
    assert result.exit_code == 0, result.output
    return out, result


def test_sweep_writes_one_row_per_run_with_errors_decreasing(local_sweep):
    out, result = local_sweep
    rows = _read_csv(out / "sweep.csv")
    assert [float(r["particles.spacing"]) for r in rows] == SPACINGS
    assert all(r["status"] == "completed" for r in rows)
    # the lattice's 125, 250, 500 cells, and the deep side refined at the dam (sph.seeding: graded)
    assert all(n <= int(r["particles"]) <= 1.15 * n for n, r in zip([125, 250, 500], rows))
    for norm in ("L1", "L2", "E1"):
        values = [float(r[norm]) for r in rows]
        assert all(math.isfinite(v) and v > 0 for v in values)
        assert values[0] > values[1] > values[2], (norm, values)    # finer is better
    assert all(math.isfinite(float(r["Linf"])) for r in rows)
    for r in rows:                                                  # each run in its own folder
        folder = out / r["run"]
        assert r["run"] == f"particles.spacing={float(r['particles.spacing']):g}"
        summary = json.loads((folder / "summary.json").read_text())
        assert summary["status"] == "completed"
        assert float(r["E1"]) == summary["errors"]["E1_axis"]
        assert (folder / "case.yaml").exists() and (folder / "dambreak_1d_sph.pvd").exists()
        assert float(r["wall_seconds"]) > 0 and float(r["particle_steps_per_second"]) > 0
    data = json.loads((out / "sweep.json").read_text())
    assert len(data["rows"]) == 3 and data["sweep"]["reference"] == "stoker"
    assert "observed order" in result.output


def test_fitted_order_is_the_least_squares_slope_of_the_csv_values(local_sweep):
    out, result = local_sweep
    rows = _read_csv(out / "sweep.csv")
    orders = json.loads((out / "sweep.json").read_text())["orders"]
    assert len(orders) == 1 and orders[0]["runs"] == 3
    h = np.log([float(r["spacing"]) for r in rows])
    for norm in ("L1", "L2", "Linf", "E1"):
        e = np.log([float(r[norm]) for r in rows])
        # slope by the normal equations, independently of np.polyfit
        slope = np.sum((h - h.mean()) * (e - e.mean())) / np.sum((h - h.mean()) ** 2)
        assert orders[0][norm] == pytest.approx(slope, rel=1e-9, abs=1e-12)
        assert f"{slope:.3f}" in result.output
    assert 0.5 < orders[0]["E1"] < 1.5          # the SPH scheme's ~0.8 on this case


def test_dask_cluster_gives_the_same_table(local_sweep, tmp_path):
    distributed = pytest.importorskip("distributed")
    out, _ = local_sweep
    (tmp_path / "s.yaml").write_text(SWEEP_YAML)
    spec = sweeps.load_sweep(str(tmp_path / "s.yaml"), out=str(tmp_path / "dask"))
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as cluster:
        result = sweeps.run_sweep(spec, scheduler=cluster.scheduler_address)
    local = _read_csv(out / "sweep.csv")
    remote = _read_csv(result.csv_path)
    assert [r["run"] for r in remote] == [r["run"] for r in local]
    assert [r["status"] for r in remote] == ["completed"] * 3
    for a, b in zip(local, remote):
        for col in NUMERIC:
            assert float(b[col]) == pytest.approx(float(a[col]), rel=1e-12, abs=1e-15), col
    local_orders = json.loads((out / "sweep.json").read_text())["orders"]
    for norm in ("L1", "L2", "Linf", "E1"):
        assert result.orders[0][norm] == pytest.approx(local_orders[0][norm], rel=1e-10)


def test_resume_runs_only_the_missing_runs(local_sweep, tmp_path):
    out, _ = local_sweep
    copy = tmp_path / "resumed"
    shutil.copytree(out, copy)
    shutil.rmtree(copy / "particles.spacing=4")                          # never ran
    interrupted = copy / "particles.spacing=2" / "summary.json"           # stopped half-way
    summary = json.loads(interrupted.read_text())
    summary["status"] = "interrupted: by the user at step 100"
    interrupted.write_text(json.dumps(summary))
    kept = copy / "particles.spacing=8" / "summary.json"
    kept_stamp = kept.stat().st_mtime_ns
    (tmp_path / "s.yaml").write_text(SWEEP_YAML)
    result = CliRunner().invoke(main, ["sweep", str(tmp_path / "s.yaml"), "--out", str(copy), "--resume",
                                       "--workers", "1", "--threads", "1"])
    assert result.exit_code == 0, result.output
    rows = json.loads((copy / "sweep.json").read_text())["rows"]
    assert [r["skipped"] for r in rows] == [True, False, False]
    assert kept.stat().st_mtime_ns == kept_stamp
    assert "1 of 3 runs already completed, running 2" in result.output
    for a, b in zip(_read_csv(out / "sweep.csv"), _read_csv(copy / "sweep.csv")):
        for col in ("particles", "steps", "E1"):
            assert float(b[col]) == pytest.approx(float(a[col]), rel=1e-9)
    # everything complete now: a second resume runs nothing
    again = CliRunner().invoke(main, ["sweep", str(tmp_path / "s.yaml"), "--out", str(copy), "--resume",
                                      "--threads", "1"])
    assert again.exit_code == 0
    assert [r["skipped"] for r in json.loads((copy / "sweep.json").read_text())["rows"]] == [True] * 3


def test_resume_reruns_a_run_left_running_by_a_process_that_is_gone(local_sweep, tmp_path):
    """A point whose summary says `running` while its process is gone (killed) is said so and run again."""
    import subprocess
    import sys
    out, _ = local_sweep
    copy = tmp_path / "killed"
    shutil.copytree(out, copy)
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()                                                          # a pid that no longer runs
    left = copy / "particles.spacing=2" / "summary.json"
    summary = json.loads(left.read_text())
    summary.update(status="running", pid=dead.pid, process_started=None)
    left.write_text(json.dumps(summary))
    (tmp_path / "s.yaml").write_text(SWEEP_YAML)
    result = CliRunner().invoke(main, ["sweep", str(tmp_path / "s.yaml"), "--out", str(copy), "--resume",
                                       "--workers", "1", "--threads", "1"])
    assert result.exit_code == 0, result.output
    assert (f"resume: run particles.spacing=2 says running, but its process (pid {dead.pid} on host "
            in result.stderr) and "is gone: it was killed or crashed" in result.stderr
    assert "running it again" in result.stderr
    rows = json.loads((copy / "sweep.json").read_text())["rows"]
    assert [r["skipped"] for r in rows] == [True, True, False] and rows[2]["status"] == "completed"


def test_a_failed_run_is_reported_in_its_row(tmp_path):
    result = CliRunner().invoke(main, ["sweep", "dambreak_1d_sph", "--vary", "time.max_steps=20,100000",
                                       "--set", "time.end=4", "--set", "time.output_interval=2",
                                       "--set", "particles.spacing=8", "--workers", "1", "--threads", "1",
                                       "--out", str(tmp_path / "f")])
    assert result.exit_code == 1
    rows = _read_csv(tmp_path / "f" / "sweep.csv")
    assert len(rows) == 2
    assert rows[0]["status"].startswith("failed:") and "max_steps" in rows[0]["status"]
    assert rows[0]["L1"] == ""
    assert rows[1]["status"] == "completed" and float(rows[1]["L1"]) > 0


def test_product_of_two_keys_and_folder_names(tmp_path):
    spec = sweeps.load_sweep("dambreak_1d_sph", vary=["particles.spacing=4,2", "sph.smoothing=1.6,2"],
                             out=str(tmp_path))
    points = sweeps.expand(spec)
    assert [p.name for p in points] == [
        "particles.spacing=4,sph.smoothing=1.6", "particles.spacing=4,sph.smoothing=2",
        "particles.spacing=2,sph.smoothing=1.6", "particles.spacing=2,sph.smoothing=2"]
    assert points[3].case.options["sph"].smoothing == 2.0 and points[3].case.particles.spacing == 2.0
    # orders are fitted per value of the other key
    rows = [{"run": p.name, **p.values, "status": "completed", "spacing": p.values["particles.spacing"],
             "L1": 0.1 * p.values["particles.spacing"] ** (1 if p.values["sph.smoothing"] == 2 else 2),
             "L2": None, "Linf": None, "E1": None} for p in points]
    orders = sweeps.observed_orders(rows, list(spec.vary))
    assert [o["group"] for o in orders] == [{"sph.smoothing": 1.6}, {"sph.smoothing": 2}]
    assert orders[0]["L1"] == pytest.approx(2.0) and orders[1]["L1"] == pytest.approx(1.0)
    assert orders[0]["L2"] is None


def test_vary_values_split_outside_brackets():
    assert sweeps.parse_vary("domain.interval=[0,1500],[0,1000]") == ("domain.interval", [[0, 1500], [0, 1000]])
    assert sweeps.parse_vary("particles.spacing=4, 2 ,1e-1") == ("particles.spacing", [4, 2, 0.1])


def test_file_reference_uses_the_finest_run(tmp_path):
    spec = sweeps.load_sweep("dambreak_1d_sph", vary=["particles.spacing=8,4,2"], reference="finest",
                             overrides=["time.end=10", "time.output_interval=10"], out=str(tmp_path))
    result = sweeps.run_sweep(spec, workers=1, threads=1)
    rows = result.rows
    assert [r.get("is_reference") for r in rows] == [False, False, True]
    assert rows[2]["L1"] is None
    assert rows[0]["L1"] > rows[1]["L1"] > 0
    assert rows[0]["E1"] is None
    assert result.orders[0]["L1"] is not None and result.orders[0]["runs"] == 2
    # the same comparison against that run's folder given as file:
    spec2 = sweeps.load_sweep("dambreak_1d_sph", vary=["particles.spacing=8"],
                              reference=f"file:{tmp_path / 'particles.spacing=2'}",
                              overrides=["time.end=10", "time.output_interval=10"], out=str(tmp_path / "again"))
    row = sweeps.run_sweep(spec2, workers=1, threads=1).rows[0]
    assert row["L1"] == pytest.approx(rows[0]["L1"], rel=1e-12)


@pytest.mark.parametrize("args, words", [
    (["dambreak_1d_sph", "--vary", "particles.spacing"], ["--vary particles.spacing", "KEY=V1,V2"]),
    (["dambreak_1d_sph", "--vary", "particles.spacing="], ["--vary particles.spacing", "comma-separated"]),
    (["dambreak_1d_sph", "--vary", "sph.smoothin=2,3"], ["sph.smoothin", "did you mean 'smoothing'"]),
    (["dambreak_1d_sph", "--vary", "nosuch.key=1,2"], ["nosuch", "unknown key"]),
    (["dambreak_1d_sph", "--vary", "particles.spacing=2,-1"], ["particles.spacing", "must be > 0"]),
    (["dambreak_1d_sph", "--vary", "particles.spacing=2,2"], ["particles.spacing", "repeats"]),
    (["dambreak_1d_sph"], ["vary", "nothing to vary"]),
    (["dambreak_1d_sph", "--vary", "particles.spacing=2", "--reference", "stokes"], ["--reference", "stoker"]),
    (["dambreak_1d_sph", "--vary", "particles.spacing=2", "--reference", "file:/no/such/run"], ["--reference"]),
    (["no_such_case", "--vary", "particles.spacing=2"], ["no_such_case"]),
])
def test_bad_input_is_one_line_and_exit_2(args, words, tmp_path):
    result = CliRunner().invoke(main, ["sweep", *args, "--out", str(tmp_path / "x")])
    assert result.exit_code == 2, result.output
    err = result.stderr.strip()
    assert len(err.splitlines()) == 1 and err.startswith("error: "), err
    for w in words:
        assert w in err, (w, err)
    assert not (tmp_path / "x").exists()


def test_bad_sweep_file_keys(tmp_path):
    (tmp_path / "s.yaml").write_text("case: dambreak_1d_sph\nvarry: {particles.spacing: [1, 2]}\n")
    result = CliRunner().invoke(main, ["sweep", str(tmp_path / "s.yaml")])
    assert result.exit_code == 2 and "did you mean 'vary'" in result.stderr
    (tmp_path / "t.yaml").write_text("case: dambreak_1d_sph\nvary: {particles.spacing: 2}\n")
    result = CliRunner().invoke(main, ["sweep", str(tmp_path / "t.yaml")])
    assert result.exit_code == 2 and "vary.particles.spacing: must be a non-empty list" in result.stderr


def test_missing_dask_is_a_clear_error(tmp_path, monkeypatch):
    import builtins
    real_import = builtins.__import__

    def no_distributed(name, *a, **k):
        if name == "distributed" or name.startswith("distributed."):
            raise ImportError("no distributed")
        return real_import(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", no_distributed)
    result = CliRunner().invoke(main, ["sweep", "dambreak_1d_sph", "--vary", "particles.spacing=8",
                                       "--scheduler", "tcp://127.0.0.1:1", "--out", str(tmp_path / "d")])
    assert result.exit_code == 2
    assert "pip install 'shallowsim[cluster]'" in result.stderr
