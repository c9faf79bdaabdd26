"""Faults a long run must survive (issue 14, items 1, 2, 3 and 5): signals at any moment, two runs in
one folder, a run killed outright, write failures, not enough memory.

Subprocess tests run the console script and act on what they observe (the lock file appearing,
summary.json saying `running`, output files on disk, a temporary file being written), never on
elapsed time; timeouts only catch hangs. After every fault the folder must hold a valid series:
the PVD and XDMF indexes list exactly the files that exist, no temporary file is left, the lock is
gone (or, after SIGKILL, stale and taken over by the next run).
"""
from __future__ import annotations

import json
import os
import resource
import shutil
import signal
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import h5py
import meshio
import pytest
from click.testing import CliRunner

import shallowsim
from shallowsim import case as case_module
from shallowsim import output
from shallowsim.cli import main
from shallowsim.errors import CaseError
from shallowsim.rundir import LOCK_NAME, lock_folder

NAME = "dambreak_channel_sph"
LONG_SPH = [NAME, "--set", "particles.count=2500", "--set", "time.end=30", "--set", "time.output_interval=0.25",
            "--threads", "1"]
LONG_NVM = [NAME, "--method", "nvm", "--set", "particles.count=1000", "--set", "time.end=30",
            "--set", "time.output_interval=0.5", "--threads", "1"]


def console_script() -> str:
    return str(Path(sys.executable).with_name("shallowsim"))


def start(*args, preexec_fn=None) -> subprocess.Popen:
    return subprocess.Popen([console_script(), *map(str, args)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, preexec_fn=preexec_fn)


def wait_for(condition, proc: subprocess.Popen, timeout: float = 240.0) -> bool:
    """Poll until `condition()` holds (True) or the process ended (False); fails on a hang."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        if proc.poll() is not None:
            return condition()
        time.sleep(0.002)
    proc.kill()
    raise AssertionError("nothing happened before the timeout")


def finish(proc: subprocess.Popen, timeout: float = 240.0) -> tuple[int, str]:
    _, err = proc.communicate(timeout=timeout)
    return proc.returncode, err


def summary_of(out: Path) -> dict | None:
    try:
        return json.loads((out / "summary.json").read_text())
    except (FileNotFoundError, ValueError):
        return None


def running(out: Path) -> bool:
    s = summary_of(out)
    return s is not None and s["status"] == "running"


def vtu_count(out: Path) -> int:
    return len([p for p in out.glob(f"{NAME}_[0-9]*.vtu")]) if out.exists() else 0


def assert_valid_series(out: Path, name: str = NAME, lock_gone: bool = True, killed: bool = False):
    """Both indexes list exactly the step files on disk; every file reads; no temporary is left. A process
    killed outright may leave the step it was writing: its temporaries, or files renamed into place
    before the indexes were, never indexed (the next run clears them), or indexed by the PVD already
    and not yet by the XDMF (the indexes are renamed one after the other)."""
    if not killed:
        assert not list(out.glob("*.tmp")), list(out.glob("*.tmp"))
    if lock_gone:
        assert not (out / LOCK_NAME).exists()
    pvd, xdmf = out / f"{name}.pvd", out / f"{name}.xdmf"
    vtus = sorted(p.name for p in out.glob(f"{name}_[0-9]*.vtu"))
    h5s = sorted(p.name for p in out.glob(f"{name}_[0-9]*.h5"))
    if not pvd.exists():
        assert vtus == [] and h5s == [] and not xdmf.exists()
        return []
    listed = [d.get("file") for d in ET.parse(pvd).getroot().iter("DataSet")]
    items = [e.text.split(":")[0] for e in ET.parse(xdmf).getroot().iter("DataItem")
             if e.text and "geometry" in e.text]
    if killed:   # at most the one step being committed lies on disk unindexed
        unindexed = sorted(set(vtus) - set(listed)) + sorted(set(h5s) - set(items))
        step_of = {name.rsplit("_", 1)[1].split(".")[0] for name in unindexed}
        assert len(step_of) <= 1 and all(int(k) in (len(listed), len(items)) for k in step_of), unindexed
        assert 0 <= len(listed) - len(items) <= 1   # the PVD is renamed into place first
        vtus, h5s = [v for v in vtus if v in listed], [h for h in h5s if h in items]
    assert listed == vtus
    assert items == h5s and (killed or len(items) == len(listed))
    for vtu, h5 in zip(listed, h5s):
        points = meshio.read(out / vtu).points
        with h5py.File(out / h5, "r") as f:
            assert f["geometry"].shape == points.shape
    summary = summary_of(out)
    if summary is not None and summary["status"] != "running":
        assert len(summary["output_times"]) == len(listed)
    return listed


# --------------------------------------------------------------------------- 1. signals at any moment
MOMENTS = {
    "start-up (lock taken, before seeding)": lambda out: (out / LOCK_NAME).exists(),
    "seeded (summary says running)": running,
    "mid-run (5 outputs written)": lambda out: vtu_count(out) >= 5,
    "while writing (a temporary file exists)": lambda out: out.exists() and any(out.glob("*.tmp")),
}


@pytest.mark.parametrize("moment, sig", [(moment, signal.SIGINT) for moment in MOMENTS]
                         + [("mid-run (5 outputs written)", signal.SIGTERM),
                            pytest.param("seeded (summary says running)", signal.SIGTERM, marks=pytest.mark.slow)],
                         ids=lambda v: v.name if isinstance(v, signal.Signals) else v.split(" (")[0])
def test_a_signal_at_any_moment_ends_the_run_cleanly(tmp_path, moment, sig):
    out = tmp_path / "out"
    proc = start("run", *LONG_SPH, "--out", out)
    happened = wait_for(lambda: MOMENTS[moment](out), proc)
    if happened:
        proc.send_signal(sig)
    code, err = finish(proc)
    assert "Traceback" not in err and "SystemError" not in err, err
    if not happened:   # the run ended before the moment came (a fast machine): it must have completed
        assert code == 0, err
        return
    assert code == 128 + sig, (code, err)
    summary = summary_of(out)
    if summary is not None:   # none when stopped before the run started
        assert summary["status"].startswith(f"interrupted: interrupted by {signal.Signals(sig).name} at step "), summary
        assert summary["stop_signal"] == signal.Signals(sig).name
    else:
        assert "before the run started" in err
    assert_valid_series(out)


@pytest.mark.parametrize("sig", [signal.SIGTERM], ids=["SIGTERM"])
def test_a_signal_during_an_nvm_run(tmp_path, sig):
    out = tmp_path / "out"
    proc = start("run", *LONG_NVM, "--out", out)
    assert wait_for(lambda: vtu_count(out) >= 3, proc)
    proc.send_signal(sig)
    code, err = finish(proc)
    assert code == 128 + sig and "Traceback" not in err and "SystemError" not in err, err
    assert summary_of(out)["status"].startswith("interrupted")
    assert_valid_series(out)
    assert_valid_series_cells(out)


def assert_valid_series_cells(out: Path):
    listed = [d.get("file") for d in ET.parse(out / f"{NAME}_cells.pvd").getroot().iter("DataSet")]
    assert listed == sorted(p.name for p in out.glob(f"{NAME}_cells_[0-9]*.vtu"))


def test_a_signal_inside_a_write_waits_for_the_step(tmp_path, monkeypatch):
    """SIGINT delivered in the middle of writing a step (between its VTU and its HDF5 file): the step is
    finished and indexed, then the run stops as interrupted."""
    real = output.SeriesWriter._stage_h5
    calls = []

    def signal_midway(self, *args, **kwargs):
        calls.append(1)
        if len(calls) == 3:
            os.kill(os.getpid(), signal.SIGINT)   # lands while this step is half written
        return real(self, *args, **kwargs)

    monkeypatch.setattr(output.SeriesWriter, "_stage_h5", signal_midway)
    case = shallowsim.load_case("dambreak_1d_sph", ["particles.count=200", "time.end=5", "time.output_interval=0.5"])
    summary = shallowsim.run(case, out=tmp_path / "out").summary
    assert summary.status == "interrupted" and summary.stop_signal == "SIGINT"
    assert summary.output_times == [0.0, 0.5, 1.0]
    assert_valid_series(tmp_path / "out", "dambreak_1d_sph")
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler   # the handlers were put back


def test_sigkill_leaves_running_which_plot_and_the_next_run_recognise(tmp_path):
    out = tmp_path / "out"
    proc = start("run", *LONG_SPH, "--out", out)
    assert wait_for(lambda: vtu_count(out) >= 3, proc)
    proc.kill()
    proc.wait()
    summary = summary_of(out)
    assert summary["status"] == "running" and summary["pid"] == proc.pid and summary["host"]
    assert (out / LOCK_NAME).exists()              # stale: its process is gone
    listed = assert_valid_series(out, lock_gone=False, killed=True)
    assert len(listed) >= 3

    result = CliRunner().invoke(main, ["plot", str(out), "--out", str(tmp_path / "png")])
    assert result.exit_code == 0, result.output
    assert f"the run says running, but its process (pid {proc.pid} on host" in result.stderr
    assert "is gone: it was killed or crashed" in result.stderr

    again = subprocess.run([console_script(), "run", *LONG_SPH[:3], "--set", "time.end=1", "--out", str(out),
                            "--quiet"], capture_output=True, text=True, timeout=240)
    assert again.returncode == 0, again.stderr
    assert f"took over the lock left by a run that is gone (pid {proc.pid} on host" in again.stderr
    assert_valid_series(out)


@pytest.mark.slow
def test_a_second_signal_stops_at_once(tmp_path):
    out = tmp_path / "out"
    proc = start("run", *LONG_SPH, "--out", out)
    assert wait_for(lambda: vtu_count(out) >= 3, proc)
    proc.send_signal(signal.SIGINT)
    proc.send_signal(signal.SIGINT)
    code, err = finish(proc)
    assert code == 130 and "Traceback" not in err
    summary = summary_of(out)
    assert summary["status"] in ("running",) or summary["status"].startswith("interrupted")


# --------------------------------------------------------------------------- 2. one run per folder
def test_a_second_run_into_the_same_folder_is_refused(tmp_path):
    out = tmp_path / "out"
    first = start("run", *LONG_SPH, "--out", out)
    assert wait_for(lambda: running(out), first)
    second = subprocess.run([console_script(), "run", *LONG_SPH, "--out", str(out)], capture_output=True, text=True,
                            timeout=240)
    assert second.returncode == 2, second.stderr
    assert second.stderr.count("\n") == 1
    assert second.stderr.startswith(f"error: --out {out}: another run is writing there (pid {first.pid} on host")
    first.send_signal(signal.SIGINT)
    code, err = finish(first)
    assert code == 130, err
    summary = summary_of(out)
    assert summary["pid"] == first.pid
    assert_valid_series(out)


def test_the_lock_in_process(tmp_path):
    lock = lock_folder(tmp_path / "f")
    again = lock_folder(tmp_path / "f")              # the same thread may nest
    assert again is lock
    again.release()
    assert (tmp_path / "f" / LOCK_NAME).exists()
    # another process holds it: refused with its pid
    holder = subprocess.Popen([sys.executable, "-c", "import sys, time; from shallowsim.rundir import lock_folder; "
                               f"lock_folder({str(tmp_path / 'g')!r}); print('held', flush=True); time.sleep(600)"],
                              stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(CaseError, match=f"another run is writing there \\(pid {holder.pid} on host"):
            lock_folder(tmp_path / "g")
    finally:
        holder.kill()
        holder.wait()
    taken = lock_folder(tmp_path / "g")             # its lock died with it
    assert taken.took_over["pid"] == holder.pid
    taken.release()
    lock.release()
    assert not (tmp_path / "f" / LOCK_NAME).exists() and not (tmp_path / "g" / LOCK_NAME).exists()


# --------------------------------------------------------------------------- 3. write failures
def _file_size_limit(limit_bytes: int):
    def apply():
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit_bytes, limit_bytes))
    return apply


def test_a_file_size_limit_stops_the_run_with_one_line(tmp_path):
    out = tmp_path / "out"
    proc = start("run", "dambreak_1d_sph", "--set", "particles.count=200", "--set", "time.end=30",
                 "--set", "time.output_interval=0.25", "--out", out, "--quiet", "--threads", "1",
                 preexec_fn=_file_size_limit(48 * 1024))
    code, err = finish(proc)
    assert code == 1, err
    assert "Traceback" not in err and err.count("\n") == 1, err
    assert err.startswith("error: failed: step ") and "File too large" in err, err
    listed = assert_valid_series(out, "dambreak_1d_sph")
    assert 5 < len(listed) < 121
    summary = summary_of(out)
    assert summary["status"] == err.strip()[len("error: "):]


def test_the_output_folder_removed_during_the_run(tmp_path):
    out = tmp_path / "out"
    proc = start("run", *LONG_SPH, "--out", out, "--quiet")
    assert wait_for(lambda: vtu_count(out) >= 3, proc)
    for _ in range(100):   # files keep appearing while it is removed
        try:
            shutil.rmtree(out)
            break
        except OSError:
            continue
    code, err = finish(proc)
    assert code == 1 and "Traceback" not in err, err
    assert err.count("\n") == 1 and ("was removed during the run" in err or "was deleted during the run" in err), err
    assert not out.exists() or not list(out.glob("*.pvd")) or assert_valid_series(out, lock_gone=False) is not None


def test_a_folder_removed_and_made_again_is_not_written_into(tmp_path):
    out = tmp_path / "out"

    def replace_folder(t, end, step, dt):
        if t >= 1.0 and not (out / "marker").exists():
            while out.exists():   # the last output may still be committing in the writer's thread
                shutil.rmtree(out, ignore_errors=True)
            out.mkdir()
            (out / "marker").write_text("someone else's folder")

    case = shallowsim.load_case("dambreak_1d_sph", ["particles.count=200", "time.end=5", "time.output_interval=0.5"])
    summary = shallowsim.run(case, out=out, on_progress=replace_folder).summary
    assert summary.status == "failed" and "was replaced during the run" in summary.message
    assert sorted(p.name for p in out.iterdir()) == ["marker"]


def test_indexed_files_deleted_during_the_run(tmp_path):
    out = tmp_path / "out"

    def delete_one(t, end, step, dt):
        if t >= 1.2 and (out / "dambreak_1d_sph_00001.vtu").exists():
            (out / "dambreak_1d_sph_00001.vtu").unlink()

    case = shallowsim.load_case("dambreak_1d_sph", ["particles.count=200", "time.end=5", "time.output_interval=0.5"])
    summary = shallowsim.run(case, out=out, on_progress=delete_one).summary
    assert summary.status == "failed"
    assert "dambreak_1d_sph_00001.vtu" in summary.message and "was deleted during the run" in summary.message
    # the indexes now list what is there (steps 0 and 2), not the deleted file
    listed = [d.get("file") for d in ET.parse(out / "dambreak_1d_sph.pvd").getroot().iter("DataSet")]
    assert listed == ["dambreak_1d_sph_00000.vtu", "dambreak_1d_sph_00002.vtu"]
    assert all((out / f).exists() for f in listed)


@pytest.mark.parametrize("fault, cause", [
    ("h5py", "RuntimeError: Can't write data"),
    ("meshio", "No space left on device"),
    ("replace", "Permission denied"),
])
def test_injected_write_errors_fail_the_run_and_keep_the_series(tmp_path, monkeypatch, fault, cause):
    calls = []

    def third_time(real, error):
        def wrapped(*args, **kwargs):
            calls.append(1)
            if len(calls) == 3:
                raise error
            return real(*args, **kwargs)
        return wrapped

    if fault == "h5py":
        monkeypatch.setattr(output.h5py, "File", third_time(output.h5py.File, RuntimeError("Can't write data")))
    elif fault == "meshio":
        monkeypatch.setattr(output.meshio, "write",
                            third_time(output.meshio.write, OSError(28, "No space left on device")))
    else:
        real_replace = os.replace

        def replace(src, dst, **dir_fds):   # a folder turned read-only: the third step's renames are refused
            if str(dst).endswith(".vtu"):
                calls.append(1)
                if len(calls) == 3:
                    raise PermissionError(13, "Permission denied")
            return real_replace(src, dst, **dir_fds)
        monkeypatch.setattr(output.os, "replace", replace)
    out = tmp_path / "out"
    result = CliRunner().invoke(main, ["run", "dambreak_1d_sph", "--set", "particles.count=200", "--set", "time.end=5",
                                       "--set", "time.output_interval=0.5", "--out", str(out), "--quiet"],
                                catch_exceptions=False)
    assert result.exit_code == 1 and "Traceback" not in result.stderr
    assert result.stderr.count("\n") == 1 and cause in result.stderr, result.stderr
    listed = assert_valid_series(out, "dambreak_1d_sph")
    assert len(listed) == 2


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_a_read_only_folder_is_bad_input(tmp_path):
    out = tmp_path / "ro"
    out.mkdir()
    out.chmod(0o555)
    result = CliRunner().invoke(main, ["run", "dambreak_1d_sph", "--out", str(out), "--quiet"])
    assert result.exit_code == 2 and "cannot write in the output folder" in result.stderr


# --------------------------------------------------------------------------- 5. memory
def test_a_run_that_does_not_fit_is_refused_with_the_estimate(monkeypatch):
    monkeypatch.setattr(case_module, "available_memory", lambda: 300 * 2 ** 20)
    with pytest.raises(CaseError) as info:
        shallowsim.load_case(NAME, ["particles.count=200000"], "nvm")
    message = str(info.value)
    assert message.startswith("particles.count: the run needs about ") and "more than the machine has" in message
    assert "particles x 2.93 KB" in message and "300 MB available" in message
    with pytest.raises(CaseError, match=r"^particles\.spacing: the run needs about"):
        shallowsim.load_case(NAME, ["particles.spacing=0.5"])
    assert shallowsim.load_case(NAME, ["particles.count=200000"], "nvm", check_memory=False).memory.total > 3e8


def test_check_prints_the_memory_estimate():
    result = CliRunner().invoke(main, ["check", NAME, "--set", "particles.count=400"])
    assert result.exit_code == 0, result.stderr
    line = next(l for l in result.stdout.splitlines() if l.strip().startswith("memory:"))
    assert "particles x" in line and "available" in line


@pytest.mark.slow
def test_an_address_space_limit_refuses_a_big_run_with_exit_2():
    limit = 3 * 2 ** 30

    def apply():
        resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    proc = subprocess.run([console_script(), "check", NAME, "--method", "nvm", "--set", "particles.count=2000000"],
                          capture_output=True, text=True, timeout=240, preexec_fn=apply)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    assert proc.stderr.count("\n") == 1 and "particles.count: the run needs about 5.8" in proc.stderr


def test_several_workers_must_fit_side_by_side(monkeypatch, tmp_path):
    from shallowsim import sweep as sweeps
    spec = sweeps.load_sweep(NAME, ["particles.count=20000,40000"], out=str(tmp_path / "sw"), method="nvm")
    points = sweeps.expand(spec)
    for p in points:
        p.case.memory.available = int(1.2 * p.case.memory.total)   # each alone fits, both together do not
    with pytest.raises(CaseError, match=r"^--workers: 2 runs at once need about .* use fewer workers"):
        sweeps.run_sweep(spec, workers=2, points=points)


# --------------------------------------------------------------------------- sweeps
def test_sigterm_ends_a_sweep_and_its_running_runs(tmp_path):
    out = tmp_path / "sweep"
    proc = start("sweep", NAME, "--vary", "particles.count=2500,2600", "--set", "time.end=30",
                 "--set", "time.output_interval=0.25", "--out", out, "--workers", "2", "--quiet")
    folders = [out / "particles.count=2500", out / "particles.count=2600"]
    assert wait_for(lambda: all(vtu_count(f) >= 2 for f in folders), proc)
    proc.send_signal(signal.SIGTERM)
    code, err = finish(proc)
    assert code == 143 and "Traceback" not in err, err
    rows = json.loads((out / "sweep.json").read_text())["rows"]
    assert all(r["status"].startswith("interrupted") for r in rows), [r["status"] for r in rows]
    for folder in folders:
        assert summary_of(folder)["status"].startswith("interrupted")
        assert_valid_series(folder)
    assert not (out / LOCK_NAME).exists()


def test_a_second_sweep_into_the_same_folder_is_refused(tmp_path):
    from shallowsim import sweep as sweeps
    holder = subprocess.Popen([sys.executable, "-c", "import time; from shallowsim.rundir import lock_folder; "
                               f"lock_folder({str(tmp_path / 'sw')!r}); print('held', flush=True); time.sleep(600)"],
                              stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        spec = sweeps.load_sweep("dambreak_1d_sph", ["particles.count=100,200"], out=str(tmp_path / "sw"))
        with pytest.raises(CaseError, match=r"^sweep folder .*: another run is writing there"):
            sweeps.run_sweep(spec, workers=1)
    finally:
        holder.kill()
        holder.wait()


def test_outputs_that_will_not_fit_on_the_disk_are_said_before_the_run(tmp_path, monkeypatch):
    from collections import namedtuple
    from shallowsim import cli
    usage = namedtuple("usage", "total used free")
    monkeypatch.setattr(cli.shutil, "disk_usage", lambda path: usage(10 ** 6, 10 ** 6 - 1000, 1000))
    result = CliRunner().invoke(main, ["run", "dambreak_1d_sph", "--set", "particles.count=200", "--set", "time.end=1",
                                       "--out", str(tmp_path / "out"), "--quiet"])
    assert result.exit_code == 0
    assert "warning: --out" in result.stderr and "the outputs need about" in result.stderr
    assert "the disk has 1000 B free" in result.stderr
    check = CliRunner().invoke(main, ["check", "dambreak_1d_sph"])
    assert "on disk" in next(l for l in check.stdout.splitlines() if l.strip().startswith("outputs:"))
