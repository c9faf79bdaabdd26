"""What a run records besides its time series: gauges, cross-sections and envelopes (issue 15).

* Gauges: depth, free surface and velocity at fixed points, sampled with the method's own
  interpolant (depth 0 on dry land), every step or every `time.gauge_interval` -> gauges.csv.
* Sections: the water through a line segment. The volume passed is counted as particles cross
  the segment (each carries its volume across: exact, whatever the interpolation), positive along
  the segment's right-hand normal (walking from its first point to its second); the discharge is
  the volume passed over the last sampling interval divided by its length, and `flux` the
  interpolated integral of h u.n along the segment at the sampling time -> sections.csv.
* Envelopes: on a regular grid over the domain, the largest depth and speed and the first time
  the depth exceeded a threshold, each cell taking the particles inside it at every step (a cell
  smaller than the particle spacing may see none) -> envelopes.vti (VTK ImageData for ParaView).

The CSV files grow by whole lines at every output time (a failed write is cut back to the last
whole line); the envelope file is rewritten atomically at every output time.
"""
from __future__ import annotations

import base64
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .output import atomic_write_text


@dataclass
class Gauge:
    name: str
    point: np.ndarray        # (2,); y = 0 in 1D
    on_axis: bool = False    # a 1D case's gauge: a method that solves the line as a channel samples its axis


@dataclass
class Section:
    name: str
    start: np.ndarray        # (2,)
    end: np.ndarray          # (2,)
    across: bool = False     # a 1D case's section: the whole cross-section at x = start[0]

    @property
    def normal(self) -> np.ndarray:
        """The unit normal to the right of start -> end: the positive direction of the flow."""
        t = self.end - self.start
        return np.array([t[1], -t[0]]) / np.linalg.norm(t)


@dataclass
class EnvelopeSpec:
    spacing: float
    arrival_depth: float = 0.01      # the depth (m) that counts as arrival


@dataclass
class ProbeSpec:
    gauges: list = field(default_factory=list)
    sections: list = field(default_factory=list)
    envelope: EnvelopeSpec | None = None
    interval: float | None = None    # time.gauge_interval: None samples every step

    @property
    def empty(self) -> bool:
        return not self.gauges and not self.sections and self.envelope is None


class AppendedCSV:
    """A CSV file written in blocks of whole lines; a failed block is cut back off the file."""

    def __init__(self, path: Path, header: str):
        self.path = Path(path)
        self.pending: list[str] = []
        with open(self.path, "w") as fh:
            fh.write(header + "\n")
        self.size = self.path.stat().st_size   # the bytes written whole so far

    def continue_file(self) -> None:
        """After a checkpoint is read back: cut the file to what it held then (the run that wrote
        it may have gone further before it stopped)."""
        if not self.path.exists() or self.path.stat().st_size < self.size:
            raise OSError(f"{self.path.name} is shorter than the checkpoint recorded")
        with open(self.path, "r+") as fh:
            fh.truncate(self.size)

    def add(self, line: str) -> None:
        self.pending.append(line)

    def flush(self) -> None:
        if not self.pending:
            return
        size = self.path.stat().st_size
        try:
            with open(self.path, "a") as fh:
                fh.write("\n".join(self.pending) + "\n")
                fh.flush()
                os.fsync(fh.fileno())
        except OSError:
            with open(self.path, "r+") as fh:   # the file ends at the last whole line again
                fh.truncate(size)
            raise
        self.pending.clear()
        self.size = self.path.stat().st_size


class Recorder:
    """Samples the probes of a run after every step; `out_dir` None keeps them in memory only."""

    def __init__(self, spec: ProbeSpec, domain, bed, method, out_dir: Path | None):
        self.domain, self.bed, self.method = domain, bed, method
        lo, hi = domain.bounds
        if domain.dim == 2:   # a 1D case that the method solves as a channel: its axis, its cross-sections
            mid = 0.5 * (lo[1] + hi[1])
            gauges = [Gauge(g.name, np.array([g.point[0], mid]), True) if g.on_axis else g for g in spec.gauges]
            sections = [Section(s.name, np.array([s.start[0], lo[1]]), np.array([s.start[0], hi[1]]), True)
                        if s.across else s for s in spec.sections]
            spec = ProbeSpec(gauges, sections, spec.envelope, spec.interval)
        self.spec = spec
        self.next_sample = 0.0
        self.last_sample_time = 0.0
        self.last_step = -1
        self.passed = np.zeros(len(spec.sections))            # volume through each section since t = 0
        self.passed_at_sample = np.zeros(len(spec.sections))
        self.previous: tuple[np.ndarray, np.ndarray] | None = None   # (ids, positions) after the last step
        self.gauge_rows: list[tuple] = []                          # in memory (the API, the plots)
        self.section_rows: list[tuple] = []
        self.out_dir = Path(out_dir) if out_dir is not None else None
        self.gauge_csv = self.section_csv = None
        self.envelope_path = None
        if spec.envelope is not None:
            lo, hi = domain.bounds
            s = spec.envelope.spacing
            self.origin = lo + 0.5 * s
            self.shape = np.maximum(np.ceil((hi - lo) / s).astype(int), 1)
            if domain.dim == 1:
                self.shape[1] = 1
            cells = int(np.prod(self.shape))
            self.max_depth = np.zeros(cells)
            self.max_speed = np.zeros(cells)
            self.arrival = np.full(cells, np.nan)

    # ------------------------------------------------------------------ every step
    def after_step(self, state) -> None:
        if state.step == self.last_step:   # an output step is recorded before it is written
            return
        self.last_step = state.step
        if self.spec.sections:
            self._count_crossings(state)
        if self.spec.envelope is not None:
            self._update_envelope(state)
        if state.time >= self.next_sample - 1e-9 * max(1.0, state.time):
            self._sample(state)
            self._schedule(state.time)

    def _schedule(self, t: float) -> None:
        """The next sampling time: the next multiple of the interval (every step without one)."""
        step = self.spec.interval
        self.next_sample = (np.floor(t / step + 1e-9) + 1) * step if step else t

    def _sample(self, state) -> None:
        t = float(state.time)
        if self.spec.gauges:
            points = np.array([g.point for g in self.spec.gauges])
            depth = self.method.sample_depth(state, points)
            velocity = np.where(depth[:, None] > 0, self.method.sample_velocity(state, points), 0.0)
            surface = depth + self.bed(points)
            for g, h, eta, (u, v) in zip(self.spec.gauges, depth, surface, velocity):
                row = (t, g.name, float(h), float(eta), float(u), float(v))
                self.gauge_rows.append(row)
                if self.gauge_csv is not None:
                    self.gauge_csv.add(",".join(map(repr, row[:1])) + f",{g.name}," + ",".join(map(repr, row[2:])))
        if self.spec.sections:
            span = t - self.last_sample_time
            for k, s in enumerate(self.spec.sections):
                q = (self.passed[k] - self.passed_at_sample[k]) / span if span > 0 else 0.0
                flux = self._flux(state, s)
                row = (t, s.name, float(q), float(self.passed[k]), flux)
                self.section_rows.append(row)
                if self.section_csv is not None:
                    self.section_csv.add(f"{t!r},{s.name}," + ",".join(map(repr, row[2:])))
            self.passed_at_sample = self.passed.copy()
        self.last_sample_time = t

    def _flux(self, state, section: Section, samples: int = 101) -> float:
        """The integral of h u.n along the section by the method's interpolants (trapezoids)."""
        if self.domain.dim == 1:   # a section of a line is a point: h u per unit width there
            point = np.array([[section.start[0], 0.0]])
            return float(self.method.sample_depth(state, point)[0] * self.method.sample_velocity(state, point)[0, 0]
                         * np.sign(section.normal[0]))
        s = np.linspace(0.0, 1.0, samples)
        points = section.start[None, :] + s[:, None] * (section.end - section.start)[None, :]
        depth = self.method.sample_depth(state, points)
        velocity = self.method.sample_velocity(state, points)
        qn = depth * (velocity @ section.normal)
        return float(np.trapezoid(qn, s) * np.linalg.norm(section.end - section.start))

    def _count_crossings(self, state) -> None:
        """Add the volume of every particle whose last step crossed a section (signed)."""
        ids, pos = state.particle_id, state.position
        fluid = state.fluid
        if self.previous is not None:
            old_ids, old_pos = self.previous
            if len(old_ids) == len(ids) and np.array_equal(old_ids, ids):   # the same particles (most steps)
                known, before = fluid, old_pos[fluid]
            else:   # particles came or went: match them by id
                order = np.argsort(old_ids)
                where = np.minimum(np.searchsorted(old_ids[order], ids), len(old_ids) - 1)
                known = (old_ids[order][where] == ids) & fluid
                before = old_pos[order][where][known]
            after = pos[known]
            volume = state.volume[known]
            for k, s in enumerate(self.spec.sections):
                self.passed[k] += float(np.sum(volume * crossing_sign(before, after, s)))
        self.previous = (ids.copy(), pos.copy())

    def _update_envelope(self, state) -> None:
        spec = self.spec.envelope
        rel = (state.position - self.origin[None, :]) / spec.spacing + 0.5
        ix = np.floor(rel[:, 0]).astype(np.int64)
        iy = np.floor(rel[:, 1]).astype(np.int64) if self.domain.dim == 2 else np.zeros(state.n, dtype=np.int64)
        inside = state.fluid & (ix >= 0) & (iy >= 0) & (ix < self.shape[0]) & (iy < self.shape[1])
        cell = iy[inside] * self.shape[0] + ix[inside]
        np.maximum.at(self.max_depth, cell, state.depth[inside])
        np.maximum.at(self.max_speed, cell, state.speed[inside])
        wet = np.zeros(len(self.arrival), dtype=bool)
        wet[cell[state.depth[inside] > spec.arrival_depth]] = True
        self.arrival[wet & np.isnan(self.arrival)] = state.time

    # ------------------------------------------------------------------ output times
    def start(self, state) -> None:
        """The state at t = 0: first samples and the particles' positions the crossings start from."""
        if self.out_dir is not None:   # the files appear with the run's first output, once its folder is locked
            if self.spec.gauges:
                self.gauge_csv = AppendedCSV(self.out_dir / "gauges.csv",
                                             "time,gauge,depth,free_surface,velocity_x,velocity_y")
            if self.spec.sections:
                self.section_csv = AppendedCSV(self.out_dir / "sections.csv", "time,section,discharge,volume,flux")
            if self.spec.envelope is not None:
                self.envelope_path = self.out_dir / "envelopes.vti"
        self.last_step = state.step
        self.previous = (state.particle_id.copy(), state.position.copy())
        if self.spec.envelope is not None:
            self._update_envelope(state)
        self._sample(state)
        self._schedule(state.time)

    def continue_files(self) -> None:
        """A recorder read back from a checkpoint: its CSV files cut back to the checkpoint's time."""
        for csv in (self.gauge_csv, self.section_csv):
            if csv is not None:
                csv.continue_file()

    def at_output(self, state) -> None:
        for csv in (self.gauge_csv, self.section_csv):
            if csv is not None:
                csv.flush()
        if self.envelope_path is not None:
            arrays = {"max_depth": self.max_depth, "max_speed": self.max_speed, "arrival_time": self.arrival}
            write_image(self.envelope_path, self.origin, self.spec.envelope.spacing, self.shape, arrays)
            crs = getattr(self.bed, "crs", None)
            if crs is not None:   # the bed came from a GeoTIFF: the envelopes go back to GIS in its CRS
                write_geotiff(self.envelope_path.with_suffix(".tif"), self.origin, self.spec.envelope.spacing,
                              self.shape, arrays, crs)

    def report(self) -> dict:
        """For summary.json: the volume through each section."""
        return {"sections": {s.name: float(v) for s, v in zip(self.spec.sections, self.passed)}} \
            if self.spec.sections else {}


def crossing_sign(before: np.ndarray, after: np.ndarray, section: Section) -> np.ndarray:
    """+1 where the move before -> after crosses the segment along its normal, -1 against, else 0."""
    n = section.normal
    side0 = (before - section.start) @ n
    side1 = (after - section.start) @ n
    crossed = (side0 < 0) != (side1 < 0)
    t = np.clip(side0 / np.where(crossed, side0 - side1, 1.0), 0.0, 1.0)
    hit = before + t[:, None] * (after - before)
    along = section.end - section.start
    s = (hit - section.start) @ along / (along @ along)
    on_segment = crossed & (s >= 0.0) & (s <= 1.0)
    return np.where(on_segment, np.where(side1 >= 0, 1.0, -1.0), 0.0)


def write_image(path: Path, origin: np.ndarray, spacing: float, shape, arrays: dict) -> None:
    """A VTK ImageData file (.vti, XML with base64 binary arrays) of point values on a regular grid."""
    nx, ny = int(shape[0]), int(shape[1])
    parts = [f'<?xml version="1.0"?>\n<VTKFile type="ImageData" version="1.0" byte_order="LittleEndian" '
             f'header_type="UInt64">\n  <ImageData WholeExtent="0 {nx - 1} 0 {ny - 1} 0 0" '
             f'Origin="{origin[0]!r} {origin[1]!r} 0" Spacing="{spacing!r} {spacing!r} 1">\n'
             f'    <Piece Extent="0 {nx - 1} 0 {ny - 1} 0 0">\n      <PointData>\n']
    for name, values in arrays.items():
        raw = np.ascontiguousarray(values, dtype="<f8").tobytes()
        blob = base64.b64encode(np.uint64(len(raw)).tobytes() + raw).decode()
        parts.append(f'        <DataArray type="Float64" Name="{name}" format="binary">{blob}</DataArray>\n')
    parts.append("      </PointData>\n    </Piece>\n  </ImageData>\n</VTKFile>\n")
    atomic_write_text(path, "".join(parts))


def write_geotiff(path: Path, origin: np.ndarray, spacing: float, shape, arrays: dict, crs: str) -> None:
    """The same grids as a GeoTIFF, one band each (named), north up, in `crs`; written, then renamed."""
    import rasterio   # optional (the geo extra): only when the bed came from a GeoTIFF
    from rasterio.transform import from_origin   # with rasterio, as above
    nx, ny = int(shape[0]), int(shape[1])
    west, north = origin[0] - 0.5 * spacing, origin[1] - 0.5 * spacing + ny * spacing
    tmp = path.with_name(path.name + ".tmp")
    with rasterio.open(tmp, "w", driver="GTiff", width=nx, height=ny, count=len(arrays), dtype="float64",
                       crs=crs, transform=from_origin(west, north, spacing, spacing), nodata=np.nan) as dst:
        for band, (name, values) in enumerate(arrays.items(), start=1):
            dst.write(np.asarray(values, dtype=float).reshape(ny, nx)[::-1], band)   # rows north to south
            dst.set_band_description(band, name)
    os.replace(tmp, path)
