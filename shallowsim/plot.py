"""PNG pictures of runs and sweeps, rendered off-screen with pyvista (no display needed).

* `profile.png`: depth along the comparison axis at a few output times against the reference
  (the free surface against the level for a lake at rest); 2D runs are sampled on the axis by
  linear interpolation between the particles;
* `plan.png` (2D): a plan view of the depth at the last of those times with velocity arrows;
  NVM runs show their Voronoi cells, SPH runs the particles' Delaunay triangulation. Long, thin
  domains are drawn with the y axis stretched (said in the title);
* `animation.gif` (`--animate`): the plan view at every output time, one colour range;
* `gauges.png`, `sections.png` when the run has gauges or sections;
* for a sweep folder, `convergence.png` (log-log error against spacing, fitted order in the
  legend) and `profiles.png` (every run's final depth on the axis against the reference).

Line plots are pyvista `Chart2D`s; matplotlib is not needed.
"""
from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from .analysis import axis_line, reference_depth
from .catalog import cases_dir
from .case import parse_case
from .errors import CaseError, ResultsError
from .results import find_series, interpolator, read_snapshot, series_times
from .summary import RunSummary, read_summary
from .sweep import NORMS, RESOLUTION_KEYS, format_value
from .validation import load_yaml

COLORS = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#17becf",
          "#7f7f7f", "#bcbd22"]
MAX_ASPECT = 2.5          # plan views of longer domains stretch y


class PlotError(CaseError):
    """Bad input to `shallowsim plot` (one line)."""


def parse_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise PlotError(f"--size {text}: expected WIDTHxHEIGHT in pixels, e.g. 1200x700") from None
    if not (100 <= w <= 8000 and 100 <= h <= 8000):
        raise PlotError(f"--size {text}: width and height must lie in 100..8000 pixels")
    return w, h


def parse_times(text: str) -> list[float]:
    try:
        times = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise PlotError(f"--times {text}: expected comma-separated times in seconds, e.g. 10,20,30") from None
    if not times:
        raise PlotError(f"--times {text}: no time given")
    return times


def _pyvista():
    import pyvista as pv   # loads VTK (a second or more): only when a picture is drawn
    pv.OFF_SCREEN = True
    try:   # VTK warns on stderr when there is no X display before it falls back to off-screen rendering
        from vtkmodules.vtkCommonCore import vtkLogger   # with pyvista, as above
        vtkLogger.SetStderrVerbosity(vtkLogger.VERBOSITY_OFF)
    except ImportError:  # pragma: no cover
        pass
    return pv


def _save_chart(chart, path: Path, size) -> Path:
    pv = _pyvista()
    plotter = pv.Plotter(off_screen=True, window_size=list(size))
    plotter.background_color = "white"
    plotter.add_chart(chart)
    plotter.screenshot(str(path))
    plotter.close()
    return path


def plot(path: Path, out_dir: Path | None = None, times=None, case_path: Path | None = None,
         size=(1200, 700), animate: bool = False) -> list[Path]:
    """The pictures of a run folder or a sweep folder; returns the paths written."""
    path = Path(path)
    if (path / "sweep.json").exists():
        return plot_sweep(path, out_dir, size)
    if not (path / "summary.json").exists():
        raise PlotError(f"{path}: neither a run folder (summary.json) nor a sweep folder (sweep.json)")
    return plot_run(path, out_dir, times, case_path, size, animate)


# --------------------------------------------------------------------------- a run
def load_run_case(run_dir: Path, summary: RunSummary | None = None, case_path: Path | None = None):
    """The run's case for its reference: case.yaml in the folder, else `case_path`, else the bundled case."""
    run_dir = Path(run_dir)
    try:
        if case_path is not None:
            return parse_case(load_yaml(case_path), Path(case_path))
        local = run_dir / "case.yaml"
        if local.exists():
            source = None
            for line in local.read_text().splitlines()[:5]:
                if line.startswith("# source:"):
                    source = Path(line.split(":", 1)[1].strip())
            return parse_case(load_yaml(local), source or local)
        name = summary.case if summary is not None else None
        if name:
            bundled = cases_dir() / f"{name}.yaml"
            if bundled.exists():
                return parse_case(load_yaml(bundled), bundled)
    except CaseError:
        return None
    return None


def _pick_times(available: list[float], wanted) -> list[float]:
    if wanted:
        picked = [min(available, key=lambda t: abs(t - w)) for w in wanted]
    else:
        later = [t for t in available if t > 0] or available
        idx = np.unique(np.round(np.linspace(0, len(later) - 1, min(4, len(later)))).astype(int))
        picked = [later[i] for i in idx]
    return sorted(set(picked))


def _axis(case, snapshot, n: int = 1500):
    if case is not None:
        return axis_line(case, n)
    lo, hi = snapshot.position.min(axis=0), snapshot.position.max(axis=0)
    x = np.linspace(lo[0], hi[0], n)
    return x, np.column_stack([x, np.full(n, 0.5 * (lo[1] + hi[1]))])


def _profile(snapshot, points, field: str):
    """(x, values) of a field on the axis: the particles themselves in 1D, interpolated in 2D."""
    if np.ptp(snapshot.position[:, 1]) == 0.0:
        order = np.argsort(snapshot.position[:, 0])
        return snapshot.position[order, 0], np.asarray(snapshot.fields[field])[order]
    return points[:, 0], interpolator(snapshot, field)(points)


def plot_run(run_dir: Path, out_dir: Path | None = None, times=None, case_path: Path | None = None,
             size=(1200, 700), animate: bool = False) -> list[Path]:
    run_dir = Path(run_dir)
    out_dir = Path(out_dir) if out_dir else run_dir
    out_dir.mkdir(parents=True, exist_ok=True)
    summary = read_summary(run_dir)
    pvd = find_series(run_dir, summary.case)
    available = [t for t, _ in series_times(pvd)]
    chosen = _pick_times(available, times)
    case = load_run_case(run_dir, summary, case_path)
    written = [profile_chart(run_dir, case, summary, chosen, out_dir / "profile.png", size)]
    last = read_snapshot(pvd, chosen[-1])
    if np.ptp(last.position[:, 1]) > 0:
        written.append(plan_view(run_dir, summary, last, out_dir / "plan.png", size, case))
        if animate:
            written.append(animation(run_dir, summary, pvd, out_dir / "animation.gif", size, case))
    elif animate:
        raise PlotError(f"{run_dir}: --animate draws the plan view, which a 1D run has not")
    if (run_dir / "gauges.csv").exists():
        written.append(gauge_chart(run_dir / "gauges.csv", summary, out_dir / "gauges.png", size))
    if (run_dir / "sections.csv").exists():
        written.append(section_chart(run_dir / "sections.csv", summary, out_dir / "sections.png", size))
    return written


def _read_csv(path: Path, key: str) -> dict[str, dict[str, np.ndarray]]:
    """A probe CSV as {probe name: {column: values}}."""
    with open(path) as fh:
        rows = list(csv.DictReader(fh))
    out: dict[str, dict[str, list]] = {}
    for row in rows:
        series = out.setdefault(row[key], {})
        for column, value in row.items():
            if column != key:
                series.setdefault(column, []).append(float(value))
    return {name: {c: np.array(v) for c, v in cols.items()} for name, cols in out.items()}


def gauge_chart(path: Path, summary, png: Path, size) -> Path:
    """Depth against time at every gauge."""
    pv = _pyvista()
    chart = pv.Chart2D(x_label="t (s)", y_label="depth (m)")
    for k, (name, series) in enumerate(_read_csv(path, "gauge").items()):
        chart.line(series["time"], series["depth"], color=COLORS[k % len(COLORS)], width=2.0, label=name)
    chart.title = f"{summary.case}: {summary.method.upper()}, gauges"
    chart.legend_visible = True
    return _save_chart(chart, png, size)


def section_chart(path: Path, summary, png: Path, size) -> Path:
    """The flux through every section against time (the discharge counted from crossings, dashed)."""
    pv = _pyvista()
    chart = pv.Chart2D(x_label="t (s)", y_label="discharge (m^3/s; m^2/s in 1D)")
    for k, (name, series) in enumerate(_read_csv(path, "section").items()):
        color = COLORS[k % len(COLORS)]
        chart.line(series["time"], series["flux"], color=color, width=2.0, label=f"{name} flux")
        chart.line(series["time"], series["discharge"], color=color, width=1.0, style="--",
                   label=f"{name} from crossings")
    chart.title = f"{summary.case}: {summary.method.upper()}, sections"
    chart.legend_visible = True
    return _save_chart(chart, png, size)


def profile_chart(run_dir, case, summary, times, path: Path, size) -> Path:
    pv = _pyvista()
    lake = case is not None and case.reference is not None and case.reference.kind == "lake_at_rest"
    field = "free_surface" if lake else "depth"
    label = "free surface (m)" if lake else "depth (m)"
    chart = pv.Chart2D(x_label="x (m)", y_label=label)
    pvd = find_series(run_dir, summary.case)
    for k, t in enumerate(times):
        snap = read_snapshot(pvd, t)
        x_axis, points = _axis(case, snap)
        x, h = _profile(snap, points, field)
        color = COLORS[k % len(COLORS)]
        chart.line(x, h, color=color, width=2.5, label=f"{summary.method.upper()} t = {snap.time:g} s")
        ref = reference_depth(case, snap.time, points) if case is not None else None
        steady = case is not None and case.reference is not None and case.reference.kind in ("lake_at_rest", "bump")
        if steady and k < len(times) - 1:
            ref = None                               # a steady reference is drawn once
        if ref is not None:
            if lake:
                ref = ref + case.bed(points)
            label = "level" if lake else "bump (steady)" if steady else f"{case.reference.kind} t = {snap.time:g} s"
            chart.line(x_axis, ref, color="black" if steady else color, width=1.5, style="--", label=label)
        if lake and k == len(times) - 1:
            chart.line(x_axis, case.bed(points), color="#555555", width=1.5, label="bed")
    title = f"{summary.case}: {summary.method.upper()}, {summary.particles} particles"
    if case is not None and case.dim == 2:
        title += f", along y = {points[0, 1]:g} m"
    chart.title = title
    chart.legend_visible = True
    return _save_chart(chart, path, size)


def _stretch(extent) -> float:
    ratio = extent[0] / max(extent[1], 1e-300)
    return ratio / MAX_ASPECT if ratio > MAX_ASPECT else 1.0


def plan_view(run_dir, summary, snap, path: Path, size, case=None) -> Path:
    """The depth in plan at one output time, with axes in metres, the walls and a velocity scale."""
    plotter = _plan_plotter(run_dir, summary, snap, size, case)
    plotter.screenshot(str(path))
    plotter.close()
    return path


def animation(run_dir, summary, pvd, path: Path, size, case=None, max_frames: int = 200) -> Path:
    """The plan view at every output time (at most `max_frames`, evenly picked) as an animated GIF;
    the colour range is the whole run's, so frames compare."""
    from PIL import Image   # pyvista's own dependency; only for animations
    steps = series_times(pvd)
    picked = steps if len(steps) <= max_frames else [steps[i] for i in
                                                     np.linspace(0, len(steps) - 1, max_frames).astype(int)]
    snaps = [read_snapshot(pvd, t) for t, _ in picked]
    clim = (min(float(s.depth.min()) for s in snaps), max(float(s.depth.max()) for s in snaps))
    frames = []
    for snap in snaps:
        plotter = _plan_plotter(run_dir, summary, snap, size, case, clim)
        frames.append(Image.fromarray(plotter.screenshot(return_img=True)))
        plotter.close()
    tmp = path.with_name(path.name + ".tmp")
    frames[0].save(tmp, format="GIF", save_all=True, append_images=frames[1:], duration=200, loop=0)
    tmp.replace(path)
    return path


def _plan_plotter(run_dir, summary, snap, size, case=None, clim=None):
    pv = _pyvista()
    pos = snap.position
    lo, hi = (case.domain.bounds if case is not None else (pos.min(axis=0), pos.max(axis=0)))
    stretch = _stretch(hi - lo)
    cells_pvd = Path(run_dir) / f"{summary.case}_cells.pvd"
    mesh = None
    if cells_pvd.exists():
        try:
            steps = series_times(cells_pvd)
            _, vtu = min(steps, key=lambda s: abs(s[0] - snap.time))
            mesh = pv.read(str(vtu))
            if "depth" not in mesh.cell_data:
                mesh = None
        except (ResultsError, OSError, ValueError):
            mesh = None
    if mesh is None:
        spacing = float(np.median(cKDTree(pos).query(pos, k=2)[0][:, 1]))
        cloud = pv.PolyData(np.column_stack([pos, np.zeros(len(pos))]))
        cloud.point_data["depth"] = snap.depth
        mesh = cloud.delaunay_2d(alpha=6.0 * spacing)
        if case is not None and mesh.n_cells:     # no triangles across re-entrant corners
            keep = np.nonzero(case.domain.contains(np.asarray(mesh.cell_centers().points)[:, :2]))[0]
            mesh = mesh.extract_cells(keep)
    mesh.points[:, 1] = mesh.points[:, 1] * stretch

    plotter = pv.Plotter(off_screen=True, window_size=list(size))
    plotter.background_color = "white"
    plotter.add_mesh(mesh, scalars="depth", cmap="viridis", show_edges=False, lighting=False, clim=clim,
                     scalar_bar_args={"title": "depth (m)", "vertical": False, "position_x": 0.25,
                                      "position_y": 0.03, "width": 0.5, "height": 0.07, "color": "black",
                                      "fmt": "%.3g"})
    if case is not None:   # the walls (open edges dashed in blue)
        v = case.domain.vertices
        for k, kind in enumerate(case.domain.edge_kinds):
            ends = np.array([v[k], v[(k + 1) % len(v)]]) * np.array([1.0, stretch])
            line = pv.Line(np.append(ends[0], 0.02), np.append(ends[1], 0.02))
            plotter.add_mesh(line, color="black" if kind == "wall" else "#1f77b4", line_width=3 if kind == "wall"
                             else 2, lighting=False)
    velocity = snap.fields["velocity"][:, :2]
    arrows, scale = _arrows(pos, velocity, stretch, hi - lo)
    if arrows is not None:
        plotter.add_mesh(arrows, color="#e8413c", lighting=False)
        plotter.add_text(f"arrow: {scale:.3g} m/s per {_arrow_cell(hi - lo, stretch):.3g} m", position="lower_right",
                         font_size=9, color="#e8413c")
    title = (f"{summary.case}: {summary.method.upper()}, t = {snap.time:g} s, "
             f"{len(pos)} particles" + (f"  (y stretched x{stretch:.3g})" if stretch > 1 else ""))
    plotter.add_text(title, position="upper_left", font_size=11, color="black")
    # axes in metres: the bounds of the drawn (possibly stretched) domain, labelled with the true ones
    plotter.show_bounds(bounds=[lo[0], hi[0], lo[1] * stretch, hi[1] * stretch, 0, 0],
                        axes_ranges=[lo[0], hi[0], lo[1], hi[1], 0, 0], xtitle="x (m)", ytitle="y (m)",
                        ztitle="z", show_zaxis=False, color="black", font_size=14, location="outer", ticks="outside", use_2d=True,
                        grid=False)
    plotter.view_xy()
    plotter.reset_camera()
    camera = plotter.camera
    camera.tight(padding=0.25, adjust_render_window=False, view="xy")
    # room for the colour bar below the domain: move the view down by 4.5 % of its height
    shift = 0.12 * camera.parallel_scale
    fx, fy, fz = camera.focal_point
    px, py, pz = camera.position
    camera.focal_point = (fx, fy - shift, fz)
    camera.position = (px, py - shift, pz)
    return plotter


def _arrow_cell(extent, stretch: float) -> float:
    """The spacing of the arrows' grid, in drawn metres (the longest arrow is 0.9 of it)."""
    return max(extent[0], extent[1] * stretch) / 30.0


def _arrows(pos, velocity, stretch: float, extent):
    """One arrow per cell of a coarse grid (the particle nearest its centre), length ~ speed; and the
    speed an arrow one grid cell long stands for."""
    pv = _pyvista()
    speed = np.linalg.norm(velocity, axis=1)
    vmax = float(np.max(speed)) if len(speed) else 0.0
    if not vmax > 0:
        return None, None
    cell = _arrow_cell(extent, stretch)
    lo = pos.min(axis=0)
    disp = (pos - lo) * np.array([1.0, stretch])
    key = np.floor(disp / cell).astype(np.int64)
    centre = (key + 0.5) * cell
    dist = np.linalg.norm(disp - centre, axis=1)
    order = np.lexsort((dist, key[:, 1], key[:, 0]))
    first = np.ones(len(order), dtype=bool)
    first[1:] = np.any(key[order][1:] != key[order][:-1], axis=1)
    pick = order[first]
    pick = pick[speed[pick] > 0.02 * vmax]
    if len(pick) == 0:
        return None, None
    points = np.column_stack([disp[pick] + lo * np.array([1.0, stretch]), np.full(len(pick), 0.01)])
    vec = np.zeros((len(pick), 3))
    vec[:, :2] = velocity[pick]
    cloud = pv.PolyData(points)
    cloud.point_data["v"] = vec
    arrows = cloud.glyph(orient="v", scale="v", factor=0.9 * cell / vmax, geom=pv.Arrow(tip_length=0.3,
                                                                                         shaft_radius=0.04,
                                                                                         tip_radius=0.12))
    return arrows, vmax / 0.9


# --------------------------------------------------------------------------- a sweep
def plot_sweep(sweep_dir: Path, out_dir: Path | None = None, size=(1200, 700)) -> list[Path]:
    sweep_dir = Path(sweep_dir)
    out_dir = Path(out_dir) if out_dir else sweep_dir
    out_dir.mkdir(parents=True, exist_ok=True)
    try:
        data = json.loads((sweep_dir / "sweep.json").read_text())
    except (OSError, ValueError) as err:
        raise PlotError(f"{sweep_dir / 'sweep.json'}: cannot read ({err})") from None
    written = []
    conv = convergence_chart(data, out_dir / "convergence.png", size)
    if conv is not None:
        written.append(conv)
    prof = sweep_profiles(data, sweep_dir, out_dir / "profiles.png", size)
    if prof is not None:
        written.append(prof)
    return written


def convergence_chart(data: dict, path: Path, size) -> Path | None:
    pv = _pyvista()
    keys = list(data["sweep"]["vary"])
    group_keys = [k for k in keys if k not in RESOLUTION_KEYS]
    chart = pv.Chart2D(x_label="particle spacing (m)", y_label="depth error (m); E1 (-)")
    styles = ["-", "--", ":", "-."]
    drawn = 0
    for gi, order in enumerate(data["orders"]):
        group = order["group"]
        members = [r for r in data["rows"] if r["status"] == "completed" and not r.get("is_reference")
                   and all(format_value(r.get(k)) == format_value(group.get(k)) for k in group_keys)]
        tag = ", ".join(f"{k}={format_value(group[k])}" for k in group_keys)
        for ni, norm in enumerate(NORMS):
            pts = np.array([(r["spacing"], r[norm]) for r in members
                            if r.get(norm) is not None and r[norm] > 0 and r.get("spacing")], dtype=float)
            if len(pts) == 0:
                continue
            color = COLORS[ni % len(COLORS)]
            chart.scatter(pts[:, 0], pts[:, 1], color=color, size=10, style="o")
            if order.get(norm) is not None and len(np.unique(pts[:, 0])) >= 2:
                slope, intercept = np.polyfit(np.log(pts[:, 0]), np.log(pts[:, 1]), 1)
                hs = np.geomspace(pts[:, 0].min(), pts[:, 0].max(), 50)
                chart.line(hs, np.exp(intercept) * hs ** slope, color=color, width=2,
                           style=styles[gi % len(styles)],
                           label=f"{norm}{' (' + tag + ')' if tag else ''}: order {slope:.2f}")
            drawn += 1
    if not drawn:
        return None
    chart.x_axis.log_scale = True
    chart.y_axis.log_scale = True
    chart.title = f"{data['sweep']['name']}: convergence against {_reference_name(data)}"
    chart.legend_visible = True
    return _save_chart(chart, path, size)


def _reference_name(data: dict) -> str:
    ref = data["sweep"].get("reference")
    if isinstance(ref, dict):
        return ref.get("type", "reference")
    if ref:
        return str(ref) if not str(ref).startswith("file:") else "another run"
    kinds = {r.get("reference") for r in data["rows"] if r.get("reference")}
    return ", ".join(sorted(str(k) for k in kinds)) or "no reference"


def sweep_profiles(data: dict, sweep_dir: Path, path: Path, size) -> Path | None:
    pv = _pyvista()
    rows = [r for r in data["rows"] if r["status"] == "completed"]
    if not rows:
        return None
    rows.sort(key=lambda r: -(r.get("spacing") or 0.0))
    chart = pv.Chart2D(x_label="x (m)", y_label="depth (m)")
    case = None
    snap = None
    for k, row in enumerate(rows[:len(COLORS)]):
        folder = Path(row.get("folder") or sweep_dir / row["run"])
        if not folder.exists():
            folder = sweep_dir / row["run"]
        try:
            snap = read_snapshot(folder)
        except ResultsError:
            continue
        case = case or load_run_case(folder)
        _, points = _axis(case, snap)
        x, h = _profile(snap, points, "depth")
        chart.line(x, h, color=COLORS[k], width=2, label=row["run"])
    if snap is None:
        return None
    if case is not None:
        x_axis, points = _axis(case, snap)
        ref = reference_depth(case, snap.time, points)
        if ref is not None:
            chart.line(x_axis, ref, color="black", width=1.5, style="--", label=f"{case.reference.kind}")
    chart.title = f"{data['sweep']['name']}: depth at t = {snap.time:g} s"
    chart.legend_visible = True
    return _save_chart(chart, path, size)

