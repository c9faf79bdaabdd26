"""Checkpoint and restart (checkpoint.py, `shallowsim resume`): a run resumed from its checkpoint goes on
exactly as the straight run (one thread: the same steps to the last bit), for SPH and NVM, open edges and
probes included; an interrupted run resumes; the files continue; crafted or damaged checkpoints are refused."""
import os
import pickle
import signal

import numpy as np
import pytest
from click.testing import CliRunner

import shallowsim
from shallowsim.checkpoint import list_checkpoints, read_checkpoint
from shallowsim.cli import main
from shallowsim.errors import CaseError, ResultsError

GAUGES = [{"name": "G1", "point": 450.0}, {"name": "G2", "point": 650.0}]


def straight_and_resumed(tmp_path, case_name, method, overrides, split, end):
    """A straight run to `end` and one run to `split`, then resumed to `end`, in their own folders."""
    base = {"time.end": end, "time.checkpoint_interval": split / 2, **overrides}
    straight = shallowsim.run(shallowsim.load_case(case_name, base, method), tmp_path / "straight", threads=1)
    first = shallowsim.run(shallowsim.load_case(case_name, {**base, "time.end": split}, method),
                           tmp_path / "resumed", threads=1)
    assert first.summary.completed
    resumed = shallowsim.resume(tmp_path / "resumed", {"time.end": end}, threads=1)
    return straight, resumed


def same_particles(a, b):
    ia, ib = np.argsort(a.particle_id), np.argsort(b.particle_id)
    assert a.n == b.n
    assert np.array_equal(a.position[ia], b.position[ib])
    assert np.array_equal(a.velocity[ia], b.velocity[ib])
    assert np.array_equal(a.depth[ia], b.depth[ib])


def test_sph_resumed_equals_the_straight_run_with_its_gauges_and_series(tmp_path):
    straight, resumed = straight_and_resumed(
        tmp_path, "dambreak_1d_sph", None,
        {"particles.count": 400, "time.output_interval": 2.0, "gauges": GAUGES,
         "sections": [{"name": "dam", "x": 500.0}]}, split=6.0, end=12.0)
    assert resumed.summary.completed and resumed.summary.resumed_at == 6.0
    assert resumed.summary.steps == straight.summary.steps
    same_particles(straight.state, resumed.state)
    assert resumed.summary.errors == straight.summary.errors
    for name in ("gauges.csv", "sections.csv", "dambreak_1d_sph.pvd"):
        assert (tmp_path / "resumed" / name).read_text() == (tmp_path / "straight" / name).read_text(), name
    assert resumed.summary.output_times == [0.0, 2.0, 4.0, 6.0, 8.0, 10.0, 12.0]
    assert "resumed from the checkpoint at t = 6 s" in (tmp_path / "resumed" / "run.log").read_text()


def test_nvm_resumed_equals_the_straight_run(tmp_path):
    """The triangulation, the Voronoi cells and the cells' series go on from the checkpoint."""
    straight, resumed = straight_and_resumed(tmp_path, "dambreak_channel_sph", "nvm",
                                             {"particles.count": 600, "time.output_interval": 2.0},
                                             split=4.0, end=8.0)
    same_particles(straight.state, resumed.state)
    assert resumed.summary.errors["E1_axis"] == straight.summary.errors["E1_axis"]
    cells = "dambreak_channel_sph_cells.pvd"
    assert (tmp_path / "resumed" / cells).read_text() == (tmp_path / "straight" / cells).read_text()


def test_open_edges_resume_with_their_buffers_and_balance(tmp_path):
    """Inflow and outflow buffers and the water counted through them carry over."""
    straight, resumed = straight_and_resumed(tmp_path, "bump_subcritical", "sph",
                                             {"particles.count": 600, "time.output_interval": 1.0},
                                             split=2.0, end=4.0)
    same_particles(straight.state, resumed.state)
    assert resumed.summary.open_flow == straight.summary.open_flow
    assert resumed.summary.volume_balance == straight.summary.volume_balance


def test_an_interrupted_run_resumes_and_loses_nothing(tmp_path):
    """SIGINT at step 150 ends the run after that step with a checkpoint of it; resuming finishes the run
    exactly as the straight one (files written after the last checkpoint by the stopped run are replaced)."""
    overrides = {"particles.count": 400, "time.end": 10.0, "time.output_interval": 2.0,
                 "time.checkpoint_interval": 3.0}
    straight = shallowsim.run(shallowsim.load_case("dambreak_1d_sph", overrides), tmp_path / "straight", threads=1)

    def interrupt(t, end, step, dt):
        if step == 150:
            os.kill(os.getpid(), signal.SIGINT)

    stopped = shallowsim.run(shallowsim.load_case("dambreak_1d_sph", overrides), tmp_path / "run", threads=1,
                             on_progress=interrupt)
    assert stopped.summary.status == "interrupted" and stopped.summary.steps == 150
    assert read_checkpoint(list_checkpoints(tmp_path / "run")[-1]).step == 150
    resumed = shallowsim.resume(tmp_path / "run", threads=1)
    assert resumed.summary.completed
    same_particles(straight.state, resumed.state)
    assert (tmp_path / "run" / "dambreak_1d_sph.pvd").read_text() == \
        (tmp_path / "straight" / "dambreak_1d_sph.pvd").read_text()


def test_resume_from_an_older_checkpoint_drops_the_later_outputs(tmp_path):
    """A run that died after writing outputs past its last good checkpoint: the newest checkpoint is damaged,
    so resume falls back to the one before, and the series is cut back to it before going on."""
    overrides = {"particles.count": 400, "time.end": 10.0, "time.output_interval": 1.0,
                 "time.checkpoint_interval": 4.0}
    straight = shallowsim.run(shallowsim.load_case("dambreak_1d_sph", overrides), tmp_path / "straight", threads=1)
    shallowsim.run(shallowsim.load_case("dambreak_1d_sph", overrides), tmp_path / "run", threads=1)
    older, newest = list_checkpoints(tmp_path / "run")   # the last two are kept: t ~ 8 s and the end
    newest.write_bytes(newest.read_bytes()[:1000])        # cut short, as by a full disk
    assert read_checkpoint(older).time < 10.0
    resumed = shallowsim.resume(tmp_path / "run", threads=1)
    assert resumed.summary.completed and resumed.summary.resumed_at == read_checkpoint(older).time
    same_particles(straight.state, resumed.state)
    assert resumed.summary.output_times == straight.summary.output_times


def test_a_crafted_checkpoint_is_refused_without_running_it(tmp_path):
    overrides = {"particles.count": 200, "time.end": 1.0, "time.checkpoint_interval": 0.5}
    shallowsim.run(shallowsim.load_case("dambreak_1d_sph", overrides), tmp_path / "run", threads=1)
    marker = tmp_path / "pwned"

    class Payload:
        def __reduce__(self):
            return (os.system, (f"touch {marker}",))

    for path in list_checkpoints(tmp_path / "run"):
        path.write_bytes(pickle.dumps(Payload()))
    with pytest.raises(ResultsError, match="not a readable checkpoint"):
        shallowsim.resume(tmp_path / "run", {"time.end": 2.0})
    assert not marker.exists()


def test_resume_refuses_what_would_make_another_run(tmp_path):
    overrides = {"particles.count": 200, "time.end": 1.0, "time.checkpoint_interval": 0.5}
    shallowsim.run(shallowsim.load_case("dambreak_1d_sph", overrides), tmp_path / "run", threads=1)
    with pytest.raises(CaseError, match=r"^sph.smoothing: cannot change on resume"):
        shallowsim.resume(tmp_path / "run", ["sph.smoothing=2", "time.end=2"])
    with pytest.raises(CaseError, match=r"^time.end: must be after the checkpoint's time 1 s"):
        shallowsim.resume(tmp_path / "run")
    with pytest.raises(ResultsError, match="no checkpoint"):
        shallowsim.resume(tmp_path)


def test_cli_resume(tmp_path):
    runner = CliRunner()
    out = tmp_path / "run"
    result = runner.invoke(main, ["run", "dambreak_1d_sph", "--out", str(out), "--quiet", "--threads", "1",
                                  "--set", "particles.count=200", "--set", "time.end=2",
                                  "--set", "time.checkpoint_interval=1"])
    assert result.exit_code == 0, result.output
    result = runner.invoke(main, ["resume", str(out), "--set", "time.end=4", "--threads", "1"])
    assert result.exit_code == 0, result.output
    assert "from the checkpoint at t = 2 s to 4 s" in result.output
    assert shallowsim.read_summary(out).end_time == 4.0
    result = runner.invoke(main, ["resume", str(tmp_path)])
    assert result.exit_code == 2 and result.output.count("\n") == 1 and "no checkpoint" in result.output
