"""Reading finished runs back: summary.json, the PVD index, one output time's particles.

Used by the sweep (references read from another run's output) and by the plots; the
particle fields are those the writers put in every VTU (see output.py).
"""
from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import meshio
import numpy as np
from scipy.spatial import cKDTree

from .errors import ResultsError
from .summary import read_summary


@dataclass
class Snapshot:
    """The particles of one output time."""
    time: float
    position: np.ndarray          # (N, 2)
    fields: dict                  # point data by name (depth, free_surface, bed, velocity, volume, ...)

    @property
    def depth(self) -> np.ndarray:
        return self.fields["depth"]

    @property
    def area(self) -> np.ndarray:
        """The area (length in 1D) each particle stands for: carried volume / depth."""
        return self.fields["volume"] / np.maximum(self.depth, 1e-300)


def find_series(run_dir: Path, name: str | None = None) -> Path:
    """The particle series' PVD index in a run folder (`<name>.pvd`, not the NVM `_cells` one)."""
    run_dir = Path(run_dir)
    if run_dir.suffix == ".pvd":
        return run_dir
    if name is None:
        try:
            name = read_summary(run_dir).case
        except ResultsError:
            name = None
    if name and (run_dir / f"{name}.pvd").exists():
        return run_dir / f"{name}.pvd"
    found = sorted(p for p in run_dir.glob("*.pvd") if not p.stem.endswith("_cells"))
    if not found:
        raise ResultsError(f"{run_dir}: no .pvd time series in this folder")
    return found[0]


def series_times(pvd: Path) -> list[tuple[float, Path]]:
    """(time, file) of every step indexed by a PVD file, in time order."""
    pvd = Path(pvd)
    try:
        root = ET.parse(pvd).getroot()
    except (OSError, ET.ParseError) as err:
        raise ResultsError(f"{pvd}: cannot read the index ({err})") from None
    steps = [(float(d.get("timestep")), pvd.parent / d.get("file")) for d in root.iter("DataSet")]
    if not steps:
        raise ResultsError(f"{pvd}: the index lists no output")
    return sorted(steps, key=lambda s: s[0])


def read_snapshot(run_dir: Path, time: float | None = None, series: str | None = None) -> Snapshot:
    """The output nearest to `time` (the last one when None) of a run folder or PVD file."""
    pvd = find_series(run_dir, series)
    steps = series_times(pvd)
    if time is None:
        t, path = steps[-1]
    else:
        t, path = min(steps, key=lambda s: abs(s[0] - time))
    try:
        mesh = meshio.read(path)
    except Exception as err:  # meshio raises assorted types for damaged files
        raise ResultsError(f"{path}: cannot read ({type(err).__name__}: {err})") from None
    return Snapshot(t, np.asarray(mesh.points[:, :2], dtype=float),
                    {k: np.asarray(v) for k, v in mesh.point_data.items()})


def interpolator(snapshot: Snapshot, field: str = "depth"):
    """A function (M, 2) points -> values, linear between the snapshot's particles.

    1D runs (all particles on y = 0) interpolate in x; 2D runs on the Delaunay triangulation of the
    particles, with the nearest particle's value outside its convex hull.
    """
    pos, values = snapshot.position, np.asarray(snapshot.fields[field], dtype=float)
    if np.ptp(pos[:, 1]) == 0.0:
        order = np.argsort(pos[:, 0], kind="stable")
        xs, vs = pos[order, 0], values[order]
        return lambda pts: np.interp(np.asarray(pts)[:, 0], xs, vs)
    # linear on the particles' Delaunay triangles by VTK's probe filter (scipy's barycentric
    # transforms take seconds on the near-degenerate triangles of lattice layouts)
    import pyvista as pv   # loads VTK (a second or more): only for the 2D interpolation
    cloud = pv.PolyData(np.column_stack([pos, np.zeros(len(pos))]))
    cloud.point_data["value"] = values
    mesh = cloud.delaunay_2d()
    tree = cKDTree(pos)

    def sample(pts):
        pts = np.asarray(pts, dtype=float)
        probe = pv.PolyData(np.column_stack([pts[:, :2], np.zeros(len(pts))])).sample(mesh)
        out = np.array(probe.point_data["value"], dtype=float)
        outside = np.asarray(probe.point_data["vtkValidPointMask"]) == 0
        if np.any(outside):
            out[outside] = values[tree.query(pts[outside, :2])[1]]
        return out
    return sample
