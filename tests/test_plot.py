"""`shallowsim plot`: PNGs of a run and of a sweep, rendered without a display."""
import numpy as np
import pytest
from click.testing import CliRunner
from PIL import Image

from shallowsim.cli import main

SIZE = (640, 400)


def _check_png(path, size=SIZE):
    assert path.exists() and path.stat().st_size > 2000, path
    with Image.open(path) as img:
        assert img.format == "PNG"
        assert img.size == size
        pixels = np.asarray(img.convert("RGB"), dtype=float)
    # a picture, not a blank canvas: several colours, a good share of non-background pixels
    assert len(np.unique(pixels.reshape(-1, 3), axis=0)) > 20
    assert np.mean(np.any(pixels < 200, axis=2)) > 0.005


@pytest.fixture(scope="module")
def headless():
    mp = pytest.MonkeyPatch()
    mp.delenv("DISPLAY", raising=False)
    mp.delenv("WAYLAND_DISPLAY", raising=False)
    yield
    mp.undo()


@pytest.fixture(scope="module")
def sweep_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("plot") / "sweep"
    result = CliRunner().invoke(main, ["sweep", "dambreak_1d_sph", "--vary", "particles.spacing=8,4",
                                       "--set", "time.end=6", "--set", "time.output_interval=2",
                                       "--workers", "1", "--threads", "1", "--out", str(out)])
    assert result.exit_code == 0, result.output
    return out


def test_plot_1d_run(headless, sweep_dir, tmp_path):
    run = sweep_dir / "particles.spacing=4"
    result = CliRunner().invoke(main, ["plot", str(run), "--out", str(tmp_path), "--times", "2,6",
                                       "--size", f"{SIZE[0]}x{SIZE[1]}"])
    assert result.exit_code == 0, result.output
    assert result.stdout.split() == [str(tmp_path / "profile.png")]      # no plan view in 1D
    _check_png(tmp_path / "profile.png")


def test_plot_sweep_convergence(headless, sweep_dir, tmp_path):
    result = CliRunner().invoke(main, ["plot", str(sweep_dir), "--out", str(tmp_path),
                                       "--size", f"{SIZE[0]}x{SIZE[1]}"])
    assert result.exit_code == 0, result.output
    _check_png(tmp_path / "convergence.png")
    _check_png(tmp_path / "profiles.png")


def test_plot_2d_run_has_plan_view(headless, tmp_path):
    run = tmp_path / "run"
    result = CliRunner().invoke(main, ["run", "dambreak_channel_sph", "--out", str(run), "--quiet",
                                       "--set", "particles.count=600", "--set", "time.end=4",
                                       "--set", "time.output_interval=2", "--threads", "1"])
    assert result.exit_code == 0, result.output
    result = CliRunner().invoke(main, ["plot", str(run), "--size", f"{SIZE[0]}x{SIZE[1]}"])
    assert result.exit_code == 0, result.output
    _check_png(run / "profile.png")
    _check_png(run / "plan.png")


@pytest.mark.parametrize("args, words", [
    (["--size", "big"], ["--size big"]),
    (["--times", "a,b"], ["--times a,b"]),
])
def test_plot_bad_input(args, words, sweep_dir):
    result = CliRunner().invoke(main, ["plot", str(sweep_dir / "particles.spacing=8"), *args])
    assert result.exit_code == 2
    assert all(w in result.stderr for w in words)


def test_plot_not_a_run_folder(tmp_path):
    result = CliRunner().invoke(main, ["plot", str(tmp_path)])
    assert result.exit_code == 2 and "neither a run folder" in result.stderr


def test_animation_and_probe_charts(tmp_path, headless):
    """`plot --animate` writes a GIF with a frame per output time, and a run with gauges and sections gets
    gauges.png and sections.png; the plan view has its axes and walls (black pixels along the frame)."""
    run = tmp_path / "run"
    result = CliRunner().invoke(main, [
        "run", "dambreak_channel_sph", "--quiet", "--out", str(run), "--set", "particles.count=600",
        "--set", "time.end=6", "--set", "time.output_interval=2",
        "--set", "gauges=[{name: G1, point: [550, 37.5]}, {name: G2, point: [650, 37.5]}]",
        "--set", "sections=[{name: S1, line: [[600, 0], [600, 75]]}]"])
    assert result.exit_code == 0, result.output
    result = CliRunner().invoke(main, ["plot", str(run), "--animate", "--size", "640x400"])
    assert result.exit_code == 0, result.output
    for name in ("plan.png", "gauges.png", "sections.png"):
        _check_png(run / name)
    with Image.open(run / "animation.gif") as gif:
        assert gif.format == "GIF" and gif.n_frames == 4 and gif.size == SIZE
    with Image.open(run / "plan.png") as img:
        pixels = np.asarray(img.convert("RGB"), dtype=float)
    assert np.mean(np.all(pixels < 40, axis=2)) > 0.002        # the walls and the axes are drawn in black
