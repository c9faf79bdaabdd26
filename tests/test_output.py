"""The output time series read back by meshio, pyvista and ParaView's pvpython.

One small dam-break run (module fixture) is written once and read back by every
reader; the PVD/VTU and XDMF/HDF5 series must agree with each other, with
summary.json and with the physics they carry (particles move, speed = |velocity|,
volume conserved). Further runs check an interrupted run, a rerun into the same
folder and the atomic writes of SeriesWriter itself.
"""
from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import textwrap
import xml.etree.ElementTree as ET
from pathlib import Path

import h5py
import meshio
import numpy as np
import pytest

from shallowsim import output, simulation
from shallowsim.case import load_case

ROOT = Path(__file__).resolve().parent.parent
CASE = ROOT / "shallowsim" / "cases" / "dambreak_channel_sph.yaml"
NAME = "dambreak_channel_sph"
OVERRIDES = ["particles.count=1200", "time.end=3", "time.output_interval=1"]
TIMES = [0.0, 1.0, 2.0, 3.0]
# point-data name -> number of components (1 = shape (N,))
FIELDS = {"depth": 1, "free_surface": 1, "bed": 1, "velocity": 3, "speed": 1, "froude": 1,
          "volume": 1, "particle_id": 1, "boundary": 1}
G = 9.81


def run_case(out_dir, overrides, on_progress=None) -> dict:
    case = load_case(CASE, list(overrides))
    return simulation.run(simulation.prepare(case), out_dir, on_progress=on_progress).to_dict()


def pvd_entries(path: Path) -> list[tuple[float, str]]:
    root = ET.parse(path).getroot()
    assert root.tag == "VTKFile" and root.get("type") == "Collection"
    return [(float(ds.get("timestep")), ds.get("file")) for ds in root.iter("DataSet")]


def xdmf_grids(path: Path) -> list[dict]:
    """Per step of the temporal collection: time and the HDF5 references of its items."""
    root = ET.parse(path).getroot()
    collection = root.find("Domain/Grid")
    assert collection.get("GridType") == "Collection" and collection.get("CollectionType") == "Temporal"
    out = []
    for grid in collection.findall("Grid"):
        out.append({
            "time": float(grid.find("Time").get("Value")),
            "geometry": grid.find("Geometry/DataItem").text.strip(),
            "topology": grid.find("Topology/DataItem").text.strip(),
            "attributes": {a.get("Name"): a.find("DataItem").text.strip() for a in grid.findall("Attribute")},
        })
    return out


def by_id(mesh_points, ids):
    """Rows reordered so that row i belongs to particle_id i."""
    order = np.argsort(ids)
    return np.asarray(mesh_points)[order]


def step_files(directory: Path, ext: str) -> list[str]:
    return sorted(p.name for p in directory.glob(f"{NAME}_*.{ext}"))


# --------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    summary = run_case(out, OVERRIDES)
    return out, summary


@pytest.fixture(scope="module")
def vtus(run):
    out, summary = run
    return [meshio.read(out / f) for _, f in pvd_entries(out / f"{NAME}.pvd")]


@pytest.fixture(scope="module")
def interrupted(tmp_path_factory):
    out = tmp_path_factory.mktemp("interrupted")
    end = 3.0

    def stop_half_way(t, end_time, step, dt):
        if t > 0.5 * end_time:
            raise KeyboardInterrupt

    summary = run_case(out, ["particles.count=600", f"time.end={end}", "time.output_interval=0.5"],
                       on_progress=stop_half_way)
    return out, summary


# --------------------------------------------------------------------------- 1. PVD / VTU
def test_pvd_lists_every_output_time_and_existing_vtu(run):
    out, summary = run
    entries = pvd_entries(out / f"{NAME}.pvd")
    assert summary["output_times"] == TIMES
    assert [t for t, _ in entries] == summary["output_times"]
    assert [f for _, f in entries] == [f"{NAME}_{k:05d}.vtu" for k in range(len(TIMES))]
    for _, f in entries:
        assert (out / f).is_file()
    assert step_files(out, "vtu") == [f for _, f in entries]


def test_vtu_content(run, vtus):
    out, summary = run
    n = summary["particles"]
    assert n > 500
    ids0 = vtus[0].point_data["particle_id"]
    for mesh in vtus:
        assert mesh.points.shape == (n, 3)
        assert np.all(mesh.points[:, 2] == 0.0)
        assert len(mesh.cells) == 1
        block = mesh.cells[0]
        assert block.type == "vertex"
        assert block.data.shape == (n, 1)
        assert np.array_equal(np.sort(block.data.ravel()), np.arange(n))   # each particle its own cell
        assert set(mesh.point_data) == set(FIELDS)
        for key, comps in FIELDS.items():
            expected = (n,) if comps == 1 else (n, comps)
            assert mesh.point_data[key].shape == expected, key
            assert np.all(np.isfinite(mesh.point_data[key])), key
        ids = mesh.point_data["particle_id"]
        assert np.issubdtype(ids.dtype, np.integer)
        assert np.array_equal(np.sort(ids), np.arange(n))                 # a permutation of 0..N-1
        assert np.array_equal(ids, ids0)                                  # same order at every step
        d = mesh.point_data
        assert np.all(d["depth"] > 0)
        assert np.all(d["velocity"][:, 2] == 0.0)
        assert np.all(d["boundary"] == 0)
        np.testing.assert_allclose(d["free_surface"], d["depth"] + d["bed"], rtol=0, atol=1e-12)
        np.testing.assert_allclose(d["froude"], d["speed"] / np.sqrt(G * d["depth"]), rtol=1e-12, atol=1e-15)
        assert np.sum(d["volume"]) == pytest.approx(summary["initial_volume"], rel=1e-12)
        assert np.all((mesh.points[:, 0] >= 0) & (mesh.points[:, 0] <= 1000))
        assert np.all((mesh.points[:, 1] >= 0) & (mesh.points[:, 1] <= 75))


def test_vtu_series_shows_the_dam_break(vtus):
    first, last = vtus[0], vtus[-1]
    ids_first, ids_last = first.point_data["particle_id"], last.point_data["particle_id"]
    p0, p1 = by_id(first.points, ids_first), by_id(last.points, ids_last)
    # the particle volume is fixed in time: matching by particle_id really pairs the same particles
    np.testing.assert_array_equal(by_id(first.point_data["volume"], ids_first),
                                  by_id(last.point_data["volume"], ids_last))
    moved = np.linalg.norm(p1 - p0, axis=1)
    assert moved.max() > 1.0                       # the water near the dam has run more than a metre
    assert np.count_nonzero(moved > 1.0) >= 10
    # the first output is the still initial state: 10 m upstream, 1 m downstream of x = 500, at rest
    x0, h0 = first.points[:, 0], first.point_data["depth"]
    assert np.all(np.abs(h0[x0 < 450] - 10.0) < 0.5)
    assert np.all(np.abs(h0[x0 > 550] - 1.0) < 0.1)
    assert np.all(first.point_data["speed"] == 0.0)
    # later: flowing, and speed is |velocity| particle by particle
    assert last.point_data["speed"].max() > 1.0
    for mesh in vtus:
        ids = mesh.point_data["particle_id"]
        speed = by_id(mesh.point_data["speed"], ids)
        velocity = by_id(mesh.point_data["velocity"], ids)
        np.testing.assert_allclose(speed, np.linalg.norm(velocity, axis=1), rtol=1e-12, atol=1e-14)


def test_pyvista_reads_pvd_with_moving_points(run, vtus):
    pv = pytest.importorskip("pyvista")
    out, summary = run
    reader = pv.get_reader(str(out / f"{NAME}.pvd"))
    assert isinstance(reader, pv.PVDReader)
    assert list(reader.time_values) == summary["output_times"]
    for t, mesh in zip(summary["output_times"], vtus):
        reader.set_active_time_value(t)
        data = reader.read()
        assert isinstance(data, pv.MultiBlock) and data.n_blocks == 1
        grid = data[0]
        assert grid.n_points == summary["particles"] and grid.n_cells == summary["particles"]
        assert set(grid.point_data.keys()) == set(FIELDS)
        np.testing.assert_array_equal(grid.points, mesh.points)
        np.testing.assert_array_equal(grid.point_data["particle_id"], mesh.point_data["particle_id"])
        np.testing.assert_array_equal(grid.point_data["velocity"], mesh.point_data["velocity"])
    reader.set_active_time_value(summary["output_times"][0])
    p_first = np.array(reader.read()[0].points)
    reader.set_active_time_value(summary["output_times"][-1])
    p_last = np.array(reader.read()[0].points)
    assert np.linalg.norm(p_last - p_first, axis=1).max() > 1.0


# --------------------------------------------------------------------------- 2. XDMF / HDF5
def test_xdmf_index_every_step_has_its_own_geometry(run):
    out, summary = run
    grids = xdmf_grids(out / f"{NAME}.xdmf")
    assert [g["time"] for g in grids] == summary["output_times"]
    for k, g in enumerate(grids):
        h5 = f"{NAME}_{k:05d}.h5"
        assert g["geometry"] == f"{h5}:/geometry"
        assert g["topology"] == f"{h5}:/topology"
        assert g["attributes"] == {key: f"{h5}:/point/{key}" for key in FIELDS}
        assert (out / h5).is_file()
    assert step_files(out, "h5") == [f"{NAME}_{k:05d}.h5" for k in range(len(grids))]


def test_xdmf_with_meshio_time_series_reader(run, vtus):
    out, summary = run
    n = summary["particles"]
    with meshio.xdmf.TimeSeriesReader(out / f"{NAME}.xdmf") as reader:
        assert reader.num_steps == len(summary["output_times"])
        points, cells = reader.read_points_cells()
        # meshio takes the geometry of the first grid only (its known limitation) ...
        np.testing.assert_array_equal(points, vtus[0].points)
        assert not np.allclose(points, vtus[-1].points)
        for k, mesh in enumerate(vtus):
            t, point_data, cell_data = reader.read_data(k)
            assert t == summary["output_times"][k]
            assert cell_data == {}
            assert set(point_data) == set(FIELDS)
            for key, comps in FIELDS.items():
                assert point_data[key].shape == ((n,) if comps == 1 else (n, comps)), key
                np.testing.assert_array_equal(point_data[key], mesh.point_data[key], err_msg=key)
        # ... but every step carries its own: read step k's Geometry
        for k, mesh in enumerate(vtus):
            reader.mesh_grid = reader.collection[k]
            points, cells = reader.read_points_cells()
            np.testing.assert_array_equal(points, mesh.points)
            assert len(cells) == 1 and cells[0].type == "vertex" and len(cells[0].data) == n


def test_h5_step_files_match_vtu(run, vtus):
    out, summary = run
    for k, mesh in enumerate(vtus):
        with h5py.File(out / f"{NAME}_{k:05d}.h5", "r") as f:
            np.testing.assert_array_equal(f["geometry"][()], mesh.points)
            np.testing.assert_array_equal(f["topology"][()].ravel(), mesh.cells[0].data.ravel())
            assert set(f["point"]) == set(FIELDS)
            for key in FIELDS:
                np.testing.assert_array_equal(f[f"point/{key}"][()], mesh.point_data[key], err_msg=key)
    with h5py.File(out / f"{NAME}_00000.h5", "r") as a, h5py.File(out / f"{NAME}_{len(vtus) - 1:05d}.h5", "r") as b:
        assert np.linalg.norm(b["geometry"][()] - a["geometry"][()], axis=1).max() > 1.0


def test_pyvista_reads_xdmf_with_moving_points(run, vtus):
    pv = pytest.importorskip("pyvista")
    out, summary = run
    reader = pv.get_reader(str(out / f"{NAME}.xdmf"))
    assert isinstance(reader, pv.XdmfReader)
    assert list(reader.time_values) == summary["output_times"]
    assert reader.number_time_points == len(vtus)
    seen = []
    for k, mesh in enumerate(vtus):
        reader.set_active_time_point(k)
        seen.append(reader.active_time_value)
        grid = reader.read()
        assert grid.n_points == summary["particles"] and grid.n_cells == summary["particles"]
        assert set(grid.point_data.keys()) == set(FIELDS)
        np.testing.assert_array_equal(grid.points, mesh.points)
        np.testing.assert_array_equal(grid.point_data["depth"], mesh.point_data["depth"])
    assert seen == summary["output_times"]
    reader.set_active_time_point(len(vtus) - 1)
    last = np.array(reader.read().points)
    np.testing.assert_array_equal(last, vtus[-1].points)
    assert np.linalg.norm(last - vtus[0].points, axis=1).max() > 1.0


# --------------------------------------------------------------------------- 3. ParaView
PVPYTHON_SCRIPT = textwrap.dedent("""
    import json, sys
    from paraview import servermanager
    import paraview.simple as pvs

    cfg = json.load(open(sys.argv[1]))
    readers = {
        "PVDReader": lambda: pvs.PVDReader(FileName=cfg["pvd"]),
        "XDMFReader": lambda: pvs.XDMFReader(FileNames=[cfg["xdmf"]]),
    }
    if hasattr(pvs, "Xdmf3ReaderS"):
        readers["Xdmf3ReaderS"] = lambda: pvs.Xdmf3ReaderS(FileName=[cfg["xdmf"]])
    result = {}
    for name, make in readers.items():
        reader = make()
        times = [float(t) for t in reader.TimestepValues]
        per_time = {}
        for t in (times[0], times[-1]):
            reader.UpdatePipeline(t)
            data = servermanager.Fetch(reader)
            if data.IsA("vtkMultiBlockDataSet"):
                data = data.GetBlock(0)
            pd = data.GetPointData()
            ids = pd.GetArray("particle_id")
            per_time[repr(t)] = {
                "class": data.GetClassName(),
                "points": data.GetNumberOfPoints(),
                "cells": data.GetNumberOfCells(),
                "arrays": sorted(pd.GetArrayName(i) for i in range(pd.GetNumberOfArrays())),
                "coords": [list(data.GetPoint(i)) for i in range(data.GetNumberOfPoints())],
                "ids": [int(ids.GetTuple1(i)) for i in range(ids.GetNumberOfTuples())],
                "depth_range": list(pd.GetArray("depth").GetRange()),
                "speed_range": list(pd.GetArray("speed").GetRange()),
                "velocity_components": pd.GetArray("velocity").GetNumberOfComponents(),
            }
        result[name] = {"times": times, "data": per_time}
        pvs.Delete(reader)
    print("RESULT " + json.dumps(result))
""")


@pytest.mark.skipif(shutil.which("pvpython") is None, reason="ParaView's pvpython is not installed")
def test_paraview_reads_pvd_and_xdmf(run, vtus, tmp_path):
    out, summary = run
    script = tmp_path / "read_series.py"
    script.write_text(PVPYTHON_SCRIPT)
    cfg = tmp_path / "cfg.json"
    cfg.write_text(json.dumps({"pvd": str(out / f"{NAME}.pvd"), "xdmf": str(out / f"{NAME}.xdmf")}))
    env = dict(os.environ, QT_QPA_PLATFORM="offscreen")
    env.pop("DISPLAY", None)
    proc = subprocess.run([shutil.which("pvpython"), "--force-offscreen-rendering", str(script), str(cfg)],
                          capture_output=True, text=True, timeout=180, env=env, cwd=tmp_path)
    lines = [line for line in proc.stdout.splitlines() if line.startswith("RESULT ")]
    assert proc.returncode == 0 and lines, f"pvpython failed:\n{proc.stdout}\n{proc.stderr}"
    result = json.loads(lines[-1][len("RESULT "):])
    assert {"PVDReader", "XDMFReader"} <= set(result)
    n = summary["particles"]
    t_first, t_last = summary["output_times"][0], summary["output_times"][-1]
    for name, res in result.items():
        assert res["times"] == summary["output_times"], name
        for t, mesh in ((t_first, vtus[0]), (t_last, vtus[-1])):
            got = res["data"][repr(t)]
            assert got["class"] == "vtkUnstructuredGrid", name
            assert got["points"] == n and got["cells"] == n, name
            assert got["arrays"] == sorted(FIELDS), name
            assert got["velocity_components"] == 3, name
            np.testing.assert_array_equal(got["ids"], mesh.point_data["particle_id"], err_msg=name)
            np.testing.assert_allclose(got["coords"], mesh.points, rtol=1e-15, atol=0, err_msg=name)
            depth, speed = mesh.point_data["depth"], mesh.point_data["speed"]
            np.testing.assert_allclose(got["depth_range"], [depth.min(), depth.max()], rtol=1e-15, err_msg=name)
            np.testing.assert_allclose(got["speed_range"], [speed.min(), speed.max()], rtol=1e-15, err_msg=name)
        moved = np.linalg.norm(np.subtract(res["data"][repr(t_last)]["coords"],
                                           res["data"][repr(t_first)]["coords"]), axis=1)
        assert moved.max() > 1.0, name


# --------------------------------------------------------------------------- 4. atomic writes, nothing lost
def test_completed_run_leaves_exactly_the_expected_files(run):
    out, summary = run
    k = len(summary["output_times"])
    expected = ({f"{NAME}.pvd", f"{NAME}.xdmf", "summary.json", "case.yaml", "run.log"}
                | {f"{NAME}_{i:05d}.vtu" for i in range(k)} | {f"{NAME}_{i:05d}.h5" for i in range(k)})
    assert {p.name for p in out.iterdir()} == expected
    assert not list(out.glob("*.tmp"))


def test_interrupted_run_keeps_every_finished_step(interrupted):
    out, summary = interrupted
    assert summary["status"].startswith("interrupted")
    on_disk = json.loads((out / "summary.json").read_text())
    assert on_disk["status"] == summary["status"]
    assert "errors" not in on_disk
    assert 1.5 < on_disk["end_time"] < 3.0
    written = [0.0, 0.5, 1.0, 1.5]
    assert on_disk["output_times"] == written
    assert not list(out.glob("*.tmp"))

    entries = pvd_entries(out / f"{NAME}.pvd")
    assert [t for t, _ in entries] == written
    assert step_files(out, "vtu") == [f for _, f in entries]
    grids = xdmf_grids(out / f"{NAME}.xdmf")
    assert [g["time"] for g in grids] == written
    assert step_files(out, "h5") == [f"{NAME}_{k:05d}.h5" for k in range(len(written))]

    n = on_disk["particles"]
    meshes = [meshio.read(out / f) for _, f in entries]
    for mesh in meshes:
        assert mesh.points.shape == (n, 3) and set(mesh.point_data) == set(FIELDS)
    with meshio.xdmf.TimeSeriesReader(out / f"{NAME}.xdmf") as reader:
        assert reader.num_steps == len(written)
        reader.read_points_cells()
        for k, mesh in enumerate(meshes):
            t, point_data, _ = reader.read_data(k)
            assert t == written[k]
            np.testing.assert_array_equal(point_data["depth"], mesh.point_data["depth"])
            reader.mesh_grid = reader.collection[k]
            points, _ = reader.read_points_cells()
            np.testing.assert_array_equal(points, mesh.points)


def test_rerun_into_same_folder_leaves_no_stale_steps(tmp_path):
    first = run_case(tmp_path, ["particles.count=600", "time.end=2", "time.output_interval=0.5"])
    assert len(first["output_times"]) == 5 and len(step_files(tmp_path, "vtu")) == 5
    second = run_case(tmp_path, ["particles.count=300", "time.end=1", "time.output_interval=1"])
    assert second["particles"] != first["particles"]
    assert second["output_times"] == [0.0, 1.0]
    assert step_files(tmp_path, "vtu") == [f"{NAME}_00000.vtu", f"{NAME}_00001.vtu"]
    assert step_files(tmp_path, "h5") == [f"{NAME}_00000.h5", f"{NAME}_00001.h5"]
    assert [t for t, _ in pvd_entries(tmp_path / f"{NAME}.pvd")] == [0.0, 1.0]
    assert [g["time"] for g in xdmf_grids(tmp_path / f"{NAME}.xdmf")] == [0.0, 1.0]
    assert not list(tmp_path.glob("*.tmp"))
    for k in range(2):   # every file is the second run's
        assert len(meshio.read(tmp_path / f"{NAME}_{k:05d}.vtu").points) == second["particles"]
        with h5py.File(tmp_path / f"{NAME}_{k:05d}.h5", "r") as f:
            assert f["geometry"].shape == (second["particles"], 3)
    assert json.loads((tmp_path / "summary.json").read_text())["particles"] == second["particles"]


def _write_steps(writer, n_steps, n=4, t0=0):
    cells = ("vertex", np.arange(n).reshape(-1, 1))
    for k in range(n_steps):
        pos = np.column_stack([np.arange(n) + 0.1 * (t0 + k), np.zeros(n)])
        writer.write(0.5 * (t0 + k), pos, cells, {"depth": np.full(n, 1.0 + t0 + k), "boundary": np.zeros(n, np.int8)})


@pytest.mark.parametrize("stage", ["vtu", "h5"])
def test_interrupt_inside_a_write_leaves_valid_indexes(tmp_path, monkeypatch, stage):
    writer = output.SeriesWriter(tmp_path, "s")
    _write_steps(writer, 2)
    real_meshio_write, real_h5_file = output.meshio.write, output.h5py.File

    def broken_meshio_write(path, *args, **kwargs):
        Path(path).write_text("<VTKFile half written")
        raise KeyboardInterrupt

    def broken_h5_file(path, *args, **kwargs):
        Path(path).write_bytes(b"\x89HDF half written")
        raise KeyboardInterrupt

    if stage == "vtu":
        monkeypatch.setattr(output.meshio, "write", broken_meshio_write)
    else:
        monkeypatch.setattr(output.h5py, "File", broken_h5_file)
    with pytest.raises(KeyboardInterrupt):
        _write_steps(writer, 1, t0=2)
    monkeypatch.setattr(output.meshio, "write", real_meshio_write)
    monkeypatch.setattr(output.h5py, "File", real_h5_file)

    # the half-written file never took a real name (its temporary is gone too); both indexes list
    # the two finished steps
    assert not (tmp_path / f"s_00002.{stage}.tmp").exists()
    assert not (tmp_path / "s_00002.h5").exists() and not (tmp_path / "s_00002.vtu").exists()
    entries = pvd_entries(tmp_path / "s.pvd")
    assert entries == [(0.0, "s_00000.vtu"), (0.5, "s_00001.vtu")]
    assert [g["time"] for g in xdmf_grids(tmp_path / "s.xdmf")] == [0.0, 0.5]
    for k, (_, f) in enumerate(entries):
        mesh = meshio.read(tmp_path / f)
        np.testing.assert_array_equal(mesh.point_data["depth"], np.full(4, 1.0 + k))
    with meshio.xdmf.TimeSeriesReader(tmp_path / "s.xdmf") as reader:
        assert reader.num_steps == 2
        reader.read_points_cells()
        assert reader.read_data(1)[1]["depth"][0] == 2.0
    # a new series in that folder starts clean
    output.SeriesWriter(tmp_path, "s")
    assert sorted(p.name for p in tmp_path.iterdir()) == []


@pytest.mark.parametrize("stage", ["vtu", "h5"])
def test_folder_removed_inside_a_write_is_named_as_removed(tmp_path, monkeypatch, stage):
    """The folder can go between the check before a step and the step's own file: the error names the
    folder's removal, not the missing temporary it caused."""
    folder = tmp_path / "out"
    writer = output.SeriesWriter(folder, "s")
    _write_steps(writer, 1)

    def remove_then_open(path, *args, **kwargs):
        shutil.rmtree(folder)
        raise FileNotFoundError(2, "No such file or directory", str(path))

    monkeypatch.setattr(*((output.meshio, "write") if stage == "vtu" else (output.h5py, "File")), remove_then_open)
    with pytest.raises(output.OutputError, match=r"^the output folder .* was removed during the run$"):
        _write_steps(writer, 1, t0=1)
    assert writer.folder_lost


def test_writer_cleans_only_its_own_series(tmp_path):
    other = output.SeriesWriter(tmp_path, "case_2d")
    _write_steps(other, 2)
    (tmp_path / "notes.tmp").write_text("not ours")
    before = sorted(p.name for p in tmp_path.iterdir())
    mine = output.SeriesWriter(tmp_path, "case")
    assert sorted(p.name for p in tmp_path.iterdir()) == before
    _write_steps(mine, 1)
    assert len(pvd_entries(tmp_path / "case_2d.pvd")) == 2
    assert len(pvd_entries(tmp_path / "case.pvd")) == 1


def test_background_commit_is_whole_after_finish_and_reports_its_failure(tmp_path, monkeypatch):
    """With background=True a write returns before its files reach the disk: finish() waits, after which
    the series is exactly what a synchronous writer leaves; a rename refused in the commit thread is
    raised by finish() as the OutputError naming the cause, with the earlier steps still indexed."""
    plain, background = tmp_path / "plain", tmp_path / "background"
    _write_steps(output.SeriesWriter(plain, "s"), 3)
    writer = output.SeriesWriter(background, "s", background=True)
    _write_steps(writer, 3)
    writer.finish()
    assert writer.times == [0.0, 0.5, 1.0]
    assert sorted(p.name for p in background.iterdir()) == sorted(p.name for p in plain.iterdir())
    for name in ("s.pvd", "s.xdmf"):
        assert (background / name).read_text() == (plain / name).read_text()
    for k in range(3):
        np.testing.assert_array_equal(meshio.read(background / f"s_{k:05d}.vtu").point_data["depth"],
                                      meshio.read(plain / f"s_{k:05d}.vtu").point_data["depth"])

    real_replace = os.replace

    def refuse(src, dst, **dir_fds):
        if str(dst).endswith("00003.vtu"):
            raise PermissionError(13, "Permission denied")
        return real_replace(src, dst, **dir_fds)

    monkeypatch.setattr(output.os, "replace", refuse)
    _write_steps(writer, 1, t0=3)               # returns: the failure is in the commit thread
    with pytest.raises(output.OutputError, match="s_00003.vtu.*Permission denied"):
        writer.finish()
    assert writer.times == [0.0, 0.5, 1.0]
    assert [t for t, _ in pvd_entries(background / "s.pvd")] == [0.0, 0.5, 1.0]
    assert not list(background.glob("*.tmp"))


def test_numpy_scalar_time_is_a_plain_number_in_both_indexes(tmp_path):
    writer = output.SeriesWriter(tmp_path, "s")
    cells = ("vertex", np.arange(3).reshape(-1, 1))
    writer.write(np.float64(0.25), np.zeros((3, 2)), cells, {"depth": np.ones(3)})
    assert re.search(r'<Time Value="0\.25"/>', (tmp_path / "s.xdmf").read_text())
    assert pvd_entries(tmp_path / "s.pvd") == [(0.25, "s_00000.vtu")]
    with meshio.xdmf.TimeSeriesReader(tmp_path / "s.xdmf") as reader:
        reader.read_points_cells()
        assert reader.read_data(0)[0] == 0.25


# --------------------------------------------------------------------------- 5. summary.json
def test_summary_json(run, vtus):
    out, summary = run
    data = json.loads((out / "summary.json").read_text())
    assert data == json.loads(json.dumps(summary))   # the file is the returned summary
    assert data["status"] == "completed"
    assert data["case"] == NAME
    assert data["method"] == "sph"
    assert data["particles"] == len(vtus[0].points)
    assert isinstance(data["steps"], int) and data["steps"] >= len(TIMES) - 1
    assert data["end_time"] == 3.0
    assert data["wall_seconds"] > 0
    assert data["particle_steps_per_second"] == pytest.approx(
        data["particles"] * data["steps"] / data["wall_seconds"], rel=1e-9)
    # dam break 10 m over 500 m and 1 m over 500 m, 75 m wide; the fitted masses hold that water over
    # the lattice's kernel sum (the depth field carries it all)
    lattice_sum = data["diagnostics"]["lattice_sum"]
    assert 1.0 < lattice_sum < 1.01
    assert data["initial_volume"] * lattice_sum == pytest.approx(75 * (500 * 10 + 500 * 1), rel=1e-4)
    assert data["initial_volume"] == pytest.approx(float(np.sum(vtus[0].point_data["volume"])), rel=1e-12)
    assert data["final_volume"] == pytest.approx(float(np.sum(vtus[-1].point_data["volume"])), rel=1e-12)
    assert abs(data["volume_relative_change"]) <= 1e-12
    assert data["volume_relative_change"] == pytest.approx(
        (data["final_volume"] - data["initial_volume"]) / data["initial_volume"], abs=1e-15)
    assert data["output_times"] == TIMES


def test_run_folder_reproduces_the_run(tmp_path):
    """Every run folder holds the resolved case (overrides applied, the method chosen) and run.log;
    running that case.yaml again gives the same errors, to the last digit (one thread)."""
    from shallowsim.api import run
    from shallowsim.case import load_case
    first = run(load_case("dambreak_1d_sph", ["particles.count=200", "time.end=4"], "sph"), out=tmp_path / "a",
                threads=1)
    again = run(load_case(tmp_path / "a" / "case.yaml"), out=tmp_path / "b", threads=1)
    assert first.summary.errors == again.summary.errors and first.summary.errors["E1_axis"] > 0
    saved = json.loads((tmp_path / "a" / "summary.json").read_text())
    assert saved["versions"]["numpy"] == np.__version__ and saved["command"]
    log = (tmp_path / "a" / "run.log").read_text().splitlines()
    assert "dambreak_1d_sph" in log[1] and log[-1].split("  ", 1)[1].startswith("completed")
    assert sum("output t = " in line for line in log) == len(saved["output_times"])
