"""YAML case file -> validated `Case`: the input layer. Every input error is raised here (or by
the validation helpers and the methods' own parameter and case checks it calls) as `CaseError`,
before anything is seeded.

A `CaseError` message is one line naming the dotted key and the problem,
e.g. ``initial.depth.upstream: must be >= 0, got -1``. The CLI prints it and
exits with status 2.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import fields
from .catalog import resolve
from .boundaries import OpenEdge
from .errors import CaseError
from .geometry import Domain
from .machine import available_memory
from .method import method_names, method_spec
from .monitor import ChecksSpec
from .probes import EnvelopeSpec, Gauge, ProbeSpec, Section
from .reference import BUMP_FLOWS
from .validation import (MAX_COORDINATE, MAX_DISCHARGE, MAX_LEVEL, MAX_PARTICLES, MAX_SPEED, MAX_TIME, MIN_EXTENT,
                         apply_overrides, check_keys, check_name, choice, fail, input_file, kind_of, load_yaml, mapping, number,
                         points, polygon, vector)

__all__ = ["Case", "CaseError", "TimeSpec", "ParticleSpec", "ReferenceSpec", "REFERENCE_KINDS", "MemoryEstimate",
           "load_case", "parse_case", "memory_estimate", "describe_bytes", "apply_overrides", "load_yaml"]


# --------------------------------------------------------------------------- typed sections
@dataclass
class TimeSpec:
    end: float
    cfl: float | None
    dt: float | None
    output_interval: float | None
    integrator: str
    newmark_beta: float
    newmark_gamma: float
    max_steps: int
    output_list: list | None = None
    gauge_interval: float | None = None   # gauges and sections sampled every step when None
    checkpoint_interval: float | None = None   # simulated seconds between checkpoints; None: none

    def output_times(self) -> np.ndarray:
        """0, the requested output times and the end time, increasing."""
        if self.output_list is not None:
            times = np.array(sorted({0.0, *self.output_list, self.end}))
            return times
        n = int(math.floor(self.end / self.output_interval + 1e-9))
        times = self.output_interval * np.arange(n + 1)
        if self.end - times[-1] > 1e-9 * self.end:
            times = np.append(times, self.end)
        return times


@dataclass
class ParticleSpec:
    spacing: float
    layout: str
    center: np.ndarray | None
    count_requested: int | None


@dataclass
class ReferenceSpec:
    kind: str                   # stoker | ritter | lake_at_rest | radial | bump
    params: dict = field(default_factory=dict)


@dataclass
class Case:
    name: str
    description: str
    method: str
    time: TimeSpec
    domain: Domain
    particles: ParticleSpec
    bed: fields.Field
    initial: fields.InitialState
    g: float
    manning: float | fields.Field     # Manning's n: a number or a field of it (regions, raster)
    reference: ReferenceSpec | None
    options: dict = field(default_factory=dict)    # method name -> its parameters (every registered method)
    checks: ChecksSpec = field(default_factory=ChecksSpec)   # the failure checks' and warnings' thresholds
    source_path: Path | None = None
    raw: dict = field(default_factory=dict)
    warnings: list = field(default_factory=list)   # accepted but worth saying (printed by the CLI)
    probes: ProbeSpec = field(default_factory=ProbeSpec)   # gauges, sections, envelopes
    memory: Any = None                             # MemoryEstimate, before seeding

    @property
    def dim(self) -> int:
        return self.domain.dim

    @property
    def parameters(self):
        """The parameters of the case's own method."""
        return self.options[self.method]

    def resolved(self) -> dict:
        """The case as it runs, as a case file: overrides applied, the method chosen, files by absolute path
        (run folders keep it as case.yaml; running it again reproduces the run)."""
        base = self.source_path.parent if self.source_path is not None else Path.cwd()
        return {**_absolute_files(self.raw, base), "method": self.method}


# --------------------------------------------------------------------------- helpers
_TOP_KEYS = ("name", "description", "method", "time", "domain", "particles", "bed", "initial",
             "physics", "reference", "checks", "output", "gauges", "sections", "envelopes")   # and one section per registered method


# --------------------------------------------------------------------------- sections
def _parse_time(d: dict) -> TimeSpec:
    t = mapping(d.get("time"), "time") if "time" in d else fail("time", "is required")
    check_keys(t, "time", ("end", "cfl", "dt", "output_interval", "output_times", "integrator",
                            "newmark_beta", "newmark_gamma", "max_steps", "gauge_interval",
                            "checkpoint_interval"))
    end = number(t, "end", "time", required=True, exclusive_minimum=0, maximum=MAX_TIME)
    cfl = number(t, "cfl", "time", exclusive_minimum=0, maximum=2.0)
    dt = number(t, "dt", "time", exclusive_minimum=0, maximum=MAX_TIME)
    if cfl is not None and dt is not None:
        fail("time", "give either cfl or dt, not both")
    if cfl is None and dt is None:
        cfl = 0.4
    output_list = None
    if "output_times" in t:
        if "output_interval" in t:
            fail("time", "give either output_interval or output_times, not both")
        if isinstance(t["output_times"], list) and len(t["output_times"]) > 100000:
            fail("time.output_times", f"lists {len(t['output_times'])} times; at most 100000")
        output_list = [float(v) for v in vector(t["output_times"], "time.output_times")]
        bad = [v for v in output_list if not 0 < v <= end]
        if bad:
            fail("time.output_times", f"times must lie in (0, time.end = {end:g}], got {bad[0]:g}")
        interval = None
    else:
        interval = number(t, "output_interval", "time", end / 10.0, exclusive_minimum=0, maximum=MAX_TIME)
        # an interval beyond the end (a shortened run: --set time.end=...) writes the start and the end
        if end / interval > 100000:
            fail("time.output_interval", f"gives {end / interval:.0f} outputs; at most 100000")
    beta = number(t, "newmark_beta", "time", 0.0, minimum=0, maximum=0.5)
    gamma = number(t, "newmark_gamma", "time", 0.5, minimum=0.5, maximum=1.0)
    return TimeSpec(end, cfl, dt, interval, choice(t, "integrator", "time", ("newmark", "euler"), "newmark"),
                    beta, gamma, number(t, "max_steps", "time", 10_000_000, minimum=1, maximum=1e12, integer=True),
                    output_list, number(t, "gauge_interval", "time", None, exclusive_minimum=0, maximum=MAX_TIME),
                    number(t, "checkpoint_interval", "time", None, exclusive_minimum=0, maximum=MAX_TIME))


def _parse_checks(d: dict) -> ChecksSpec:
    """The `checks:` section: when a run counts as failed, and when it warns (monitor.py)."""
    c = mapping(d.get("checks") or {}, "checks")
    check_keys(c, "checks", ("speed_factor", "max_speed", "energy_growth", "dt_warning", "dt_failure",
                             "slow_warning"))
    base = ChecksSpec()
    energy_off = "energy_growth" in c and (c["energy_growth"] is None or c["energy_growth"] is False)   # null: off
    spec = ChecksSpec(
        speed_factor=number(c, "speed_factor", "checks", base.speed_factor, minimum=1, maximum=1e6),
        max_speed=number(c, "max_speed", "checks", None, exclusive_minimum=0, maximum=1e8),
        energy_growth=None if energy_off else number(c, "energy_growth", "checks", base.energy_growth, minimum=0,
                                                     maximum=1e6),
        dt_warning=number(c, "dt_warning", "checks", base.dt_warning, exclusive_minimum=0, maximum=1),
        dt_failure=number(c, "dt_failure", "checks", base.dt_failure, minimum=0, maximum=1),
        slow_warning=number(c, "slow_warning", "checks", base.slow_warning, exclusive_minimum=1, maximum=1e9))
    if spec.dt_failure >= spec.dt_warning:
        fail("checks.dt_failure", f"must be below checks.dt_warning ({spec.dt_warning:g}), got {spec.dt_failure:g}")
    return spec


def _parse_domain(d: dict) -> Domain:
    dom = mapping(d.get("domain"), "domain") if "domain" in d else fail("domain", "is required")
    check_keys(dom, "domain", ("interval", "polygon", "rectangle", "boundaries"))
    given = [k for k in ("interval", "polygon", "rectangle") if k in dom]
    if len(given) != 1:
        fail("domain", "give exactly one of interval (1D), polygon or rectangle (2D)"
              + (f", got {' and '.join(given)}" if given else ""))
    kind = given[0]
    if kind == "interval":
        a, b = vector(dom["interval"], "domain.interval", 2, MAX_COORDINATE)
        if not b > a:
            fail("domain.interval", f"must be [start, end] with end > start, got [{a:g}, {b:g}]")
        if b - a < MIN_EXTENT:
            fail("domain.interval", f"is {b - a:g} m long; a domain must be at least {MIN_EXTENT:g} m")
        domain = Domain.interval(a, b)
    elif kind == "rectangle":
        r = mapping(dom["rectangle"], "domain.rectangle")
        check_keys(r, "domain.rectangle", ("x", "y"))
        for k in ("x", "y"):
            if k not in r:
                fail(f"domain.rectangle.{k}", "is required ([min, max])")
        x0, x1 = vector(r["x"], "domain.rectangle.x", 2, MAX_COORDINATE)
        y0, y1 = vector(r["y"], "domain.rectangle.y", 2, MAX_COORDINATE)
        if not (x1 > x0 and y1 > y0):
            fail("domain.rectangle", "needs x = [min, max] and y = [min, max] with max > min")
        for axis, width in (("x", x1 - x0), ("y", y1 - y0)):
            if width < MIN_EXTENT:
                fail(f"domain.rectangle.{axis}", f"is {width:g} m wide; a domain must be at least {MIN_EXTENT:g} m")
        vertices = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
    else:
        vertices = polygon(dom["polygon"], "domain.polygon")
        widths = np.ptp(vertices, axis=0)
        if widths.min() < MIN_EXTENT:
            fail("domain.polygon", f"is {widths.min():g} m across; a domain must be at least {MIN_EXTENT:g} m")
    if kind == "interval":
        nedges = 2
    else:
        nedges = len(vertices)
    kinds, open_edges = (_parse_boundaries(dom["boundaries"], nedges) if "boundaries" in dom
                         else (["wall"] * nedges, []))
    if kind == "interval":
        domain.edge_kinds, domain.open_edges = kinds, open_edges
        return domain
    # edges are numbered as the user wrote the vertices; Domain renumbers them if it reorients
    return Domain(2, vertices, kinds, open_edges)


def _parse_boundaries(value, nedges: int):
    """Edge kinds in the order the user wrote the vertices (edge k joins vertex k and k+1;
    in 1D edge 0 is the start of the interval, edge 1 its end), and the open edges' settings."""
    if not isinstance(value, list):
        fail("domain.boundaries", f"must be a list of {{edges: [...], kind: ...}}, got {kind_of(value)}")
    kinds = ["wall"] * nedges
    open_edges = []
    for k, item in enumerate(value):
        path = f"domain.boundaries[{k}]"
        item = mapping(item, path)
        check_keys(item, path, ("edges", "kind", "discharge", "hydrograph", "depth"))
        if "edges" not in item:
            fail(f"{path}.edges", "is required (list of edge numbers)")
        edges = item["edges"] if isinstance(item["edges"], list) else [item["edges"]]
        for e in edges:
            if isinstance(e, bool) or not isinstance(e, int) or not 0 <= e < nedges:
                fail(f"{path}.edges", f"edge numbers must be whole numbers 0..{nedges - 1}, got {kind_of(e)}")
        edge_kind = choice(item, "kind", path, ("wall", "inflow", "outflow"), required=True)
        settings = _open_edge_settings(item, path, edge_kind)
        for e in edges:
            if kinds[e] != "wall" or any(o.index == e for o in open_edges):
                fail(f"{path}.edges", f"edge {e} is given twice")
            kinds[e] = edge_kind
            if edge_kind != "wall":
                open_edges.append(OpenEdge(e, edge_kind, **settings, label=e))
    return kinds, open_edges


def _open_edge_settings(item: dict, path: str, edge_kind: str) -> dict:
    if edge_kind == "wall":
        for key in ("discharge", "hydrograph", "depth"):
            if key in item:
                fail(f"{path}.{key}", "is for inflow or outflow edges, not walls")
        return {}
    if edge_kind == "inflow":
        if ("discharge" in item) == ("hydrograph" in item):
            fail(path, "an inflow edge needs exactly one of discharge (m^2/s per unit width) or "
                  "hydrograph ([[t, q], ...])")
        hydrograph = None
        if "hydrograph" in item:
            table = item["hydrograph"]
            if (not isinstance(table, list) or len(table) < 2
                    or not all(isinstance(row, list) and len(row) == 2 for row in table)):
                fail(f"{path}.hydrograph", "must be a list of at least two [t, q] pairs")
            hydrograph = np.array([vector(row, f"{path}.hydrograph[{k}]", 2) for k, row in enumerate(table)])
            if np.any(np.diff(hydrograph[:, 0]) <= 0):
                fail(f"{path}.hydrograph", "times must increase")
            if np.any(np.abs(hydrograph[:, 0]) > MAX_TIME):
                fail(f"{path}.hydrograph", f"times must lie within +-{MAX_TIME:g} s")
            if np.any(hydrograph[:, 1] < 0):
                fail(f"{path}.hydrograph", f"discharges must be >= 0, got {hydrograph[:, 1].min():g}")
            if np.any(hydrograph[:, 1] > MAX_DISCHARGE):
                fail(f"{path}.hydrograph", f"discharges must be <= {MAX_DISCHARGE:g} m^2/s, "
                     f"got {hydrograph[:, 1].max():g}")
        discharge = number(item, "discharge", path, None, minimum=0, maximum=MAX_DISCHARGE)
        depth = number(item, "depth", path, None, exclusive_minimum=0, maximum=MAX_LEVEL)
        return {"discharge": discharge, "hydrograph": hydrograph, "depth": depth}
    for key in ("discharge", "hydrograph"):
        if key in item:
            fail(f"{path}.{key}", "is for inflow edges; an outflow edge takes depth (a number or free)")
    depth = item.get("depth", "free")
    if depth == "free":
        return {"depth": None}
    return {"depth": number(item, "depth", path, None, exclusive_minimum=0, maximum=MAX_LEVEL)}


def _parse_particles(d: dict, domain: Domain, default_layout: str) -> ParticleSpec:
    p = mapping(d.get("particles"), "particles") if "particles" in d else fail("particles", "is required")
    check_keys(p, "particles", ("spacing", "count", "layout", "center"))
    has_spacing, has_count = "spacing" in p, "count" in p
    if has_spacing == has_count:
        fail("particles", "give exactly one of spacing or count")
    layout = choice(p, "layout", "particles", ("square", "hex", "polar"), default_layout)
    count = None
    given = "particles.spacing" if has_spacing else "particles.count"   # messages name what the user wrote
    if has_spacing:
        spacing = number(p, "spacing", "particles", required=True, exclusive_minimum=0, maximum=MAX_COORDINATE)
    else:
        count = number(p, "count", "particles", required=True, minimum=1, maximum=MAX_PARTICLES, integer=True)
        per_particle = domain.area / count
        if domain.dim == 2 and layout == "hex":
            spacing = math.sqrt(per_particle / (math.sqrt(3) / 2))
        else:
            spacing = per_particle if domain.dim == 1 else math.sqrt(per_particle)
    # in logarithms: a spacing of 1e-300 squared underflows to 0
    log_estimate = math.log10(domain.area) - domain.dim * math.log10(spacing)
    if log_estimate > math.log10(MAX_PARTICLES):
        fail(given, f"gives about {10 ** min(log_estimate, 300):.3g} particles; at most {MAX_PARTICLES:g}")
    if has_spacing and log_estimate < 0:
        fail("particles.spacing", f"{spacing:g} m is larger than the domain")
    reach = float(np.max(np.abs(domain.vertices)))
    if spacing < 1e-9 * reach:   # coordinates keep about 16 digits: leave the lattice at least 7
        fail(given, f"gives a spacing of {spacing:g} m, too fine for coordinates as large as {reach:g} m "
             "(move the origin into the domain)")
    center = None
    if "center" in p:
        center = vector(p["center"], "particles.center", 2, MAX_COORDINATE)
    return ParticleSpec(spacing, layout, center, count)


FIELD_TYPES = {"bed": ("constant", "profile", "bump", "paraboloid", "raster"),
               "initial": ("constant", "dam_break", "column", "regions", "plane"),
               "roughness": ("constant", "regions", "raster")}


def _parse_field(value, path: str, base_dir: Path | None, *, kind: str = "initial",
                 nonnegative=False) -> fields.Field:
    """A scalar field: a number, or {type: constant|profile|bump|raster|dam_break|column|regions, ...}."""
    lowest = 0.0 if nonnegative else -MAX_LEVEL   # depths are >= 0; bed and surface levels may be negative

    def level(d, key, default=None, required=True):
        return number(d, key, path, default, required=required and default is None, minimum=lowest,
                      maximum=MAX_LEVEL)

    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return fields.Constant(number({path: value}, path, "", minimum=lowest, maximum=MAX_LEVEL))
    d = mapping(value, path)
    ftype = choice(d, "type", path, FIELD_TYPES[kind], required=True)
    if ftype == "constant":
        check_keys(d, path, ("type", "value"))
        return fields.Constant(level(d, "value"))
    if ftype == "paraboloid":   # z = -depth (1 - r^2 / radius^2) about center (Thacker's basin)
        check_keys(d, path, ("type", "center", "depth", "radius"))
        if "center" not in d:
            fail(f"{path}.center", "is required ([x, y], or x in 1D)")
        c = d["center"]
        center = vector(c if isinstance(c, list) else [c], f"{path}.center")
        if center.size not in (1, 2):
            fail(f"{path}.center", "must be a number (x) or [x, y]")
        return fields.Paraboloid(center, number(d, "depth", path, required=True, exclusive_minimum=0),
                                 number(d, "radius", path, required=True, exclusive_minimum=0))
    if ftype == "plane":        # value at point + gradient . (p - point)
        check_keys(d, path, ("type", "point", "value", "gradient"))
        for key in ("point", "gradient"):
            if key not in d:
                fail(f"{path}.{key}", "is required ([x, y])")
        return fields.Plane(vector(d["point"], f"{path}.point", 2), number(d, "value", path, required=True),
                            vector(d["gradient"], f"{path}.gradient", 2))
    if ftype == "profile":
        check_keys(d, path, ("type", "points"))
        if "points" not in d:
            fail(f"{path}.points", "is required ([[x, z], ...])")
        pts = points(d["points"], f"{path}.points", 2, bound=None)
        if np.any(np.abs(pts[:, 0]) > MAX_COORDINATE):
            k = int(np.argmax(np.abs(pts[:, 0])))
            fail(f"{path}.points[{k}]", f"x must lie within +-{MAX_COORDINATE:g} m, got {pts[k, 0]:g}")
        if np.any(np.abs(pts[:, 1]) > MAX_LEVEL):
            k = int(np.argmax(np.abs(pts[:, 1])))
            fail(f"{path}.points[{k}]", f"level must lie within +-{MAX_LEVEL:g} m, got {pts[k, 1]:g}")
        if np.any(np.diff(pts[:, 0]) <= 0):
            k = int(np.nonzero(np.diff(pts[:, 0]) <= 0)[0][0]) + 1
            fail(f"{path}.points[{k}]", f"x must increase, got {pts[k, 0]:g} after {pts[k - 1, 0]:g}")
        return fields.Profile(pts[:, 0], pts[:, 1])
    if ftype == "bump":
        check_keys(d, path, ("type", "center", "height", "half_width"))
        c = d.get("center", 10.0)
        if not isinstance(c, list) and (isinstance(c, bool) or not isinstance(c, (int, float))):
            fail(f"{path}.center", f"must be a number (x) or [x, y], got {kind_of(c)}")
        center = np.atleast_1d(vector(c, f"{path}.center", bound=MAX_COORDINATE) if isinstance(c, list) else
                               number(d, "center", path, 10.0, minimum=-MAX_COORDINATE, maximum=MAX_COORDINATE))
        if center.size not in (1, 2):
            fail(f"{path}.center", "must be a number (x) or [x, y]")
        return fields.Bump(center, number(d, "height", path, 0.2, minimum=-MAX_LEVEL, maximum=MAX_LEVEL),
                           number(d, "half_width", path, 2.0, exclusive_minimum=0, maximum=MAX_COORDINATE))
    if ftype == "raster":
        check_keys(d, path, ("type", "file", "nodata"))
        if not isinstance(d.get("file"), str):
            fail(f"{path}.file", "is required (path to a .tif, .asc or .npz grid)")
        fpath = Path(d["file"])
        if not fpath.is_absolute() and base_dir is not None:
            fpath = base_dir / fpath
        input_file(fpath, f"{path}.file")   # a FIFO would block the read, a device never end
        nodata = d.get("nodata", "error")
        if not (nodata in ("error", "nearest") or (isinstance(nodata, (int, float)) and not isinstance(nodata, bool)
                                                   and math.isfinite(nodata))):
            fail(f"{path}.nodata", f"must be error, nearest or a number (the value NODATA cells take), "
                 f"got {kind_of(nodata)}")
        try:
            raster = fields.read_raster(fpath)
        except (ValueError, OSError) as err:
            fail(f"{path}.file", f"{fpath.name}: {err.strerror if isinstance(err, OSError) and err.strerror else err}")
        except Exception as err:  # any other failure reading a user's file is still bad input
            fail(f"{path}.file", f"{fpath.name}: cannot read ({type(err).__name__}: {err})")
        if np.all(raster.nodata):
            fail(f"{path}.file", f"{fpath.name} holds only NODATA")
        if max(np.max(np.abs(raster.x)), np.max(np.abs(raster.y))) > MAX_COORDINATE:
            fail(f"{path}.file", f"{fpath.name}: coordinates must lie within +-{MAX_COORDINATE:g} m")
        if np.nanmax(np.abs(raster.values)) > MAX_LEVEL:
            fail(f"{path}.file", f"{fpath.name}: levels must lie within +-{MAX_LEVEL:g} m, got "
                 f"{raster.values.flat[np.nanargmax(np.abs(raster.values))]:g}")
        if nodata != "error" and np.any(raster.nodata):
            raster = raster.filled(None if nodata == "nearest" else float(nodata))
        return raster
    if ftype == "dam_break":
        check_keys(d, path, ("type", "position", "direction", "upstream", "downstream", "ramp"))
        raw_dir = d.get("direction", [1.0, 0.0])
        if isinstance(raw_dir, list):
            direction = vector(raw_dir, f"{path}.direction", bound=MAX_COORDINATE)
        elif isinstance(raw_dir, (int, float)) and not isinstance(raw_dir, bool):
            direction = np.array([float(number(d, "direction", path, minimum=-MAX_COORDINATE,
                                                maximum=MAX_COORDINATE)), 0.0])
        else:
            fail(f"{path}.direction", f"must be [dx, dy] (or a number, the x component), got {kind_of(raw_dir)}")
        if direction.size == 1:
            direction = np.array([direction[0], 0.0])
        if direction.size != 2 or not np.linalg.norm(direction) > 1e-12 * max(1.0, np.max(np.abs(direction))):
            fail(f"{path}.direction", "must be a non-zero [dx, dy] vector")
        return fields.DamBreak(number(d, "position", path, required=True, minimum=-2 * MAX_COORDINATE,
                                      maximum=2 * MAX_COORDINATE), level(d, "upstream"),
                               level(d, "downstream"), direction,
                               number(d, "ramp", path, 0.0, minimum=0, maximum=MAX_COORDINATE))
    if ftype == "column":
        check_keys(d, path, ("type", "center", "radius", "inside", "outside", "ramp"))
        if "center" not in d:
            fail(f"{path}.center", "is required ([x, y])")
        return fields.Column(vector(d["center"], f"{path}.center", 2, MAX_COORDINATE),
                             number(d, "radius", path, required=True, exclusive_minimum=0, maximum=MAX_COORDINATE),
                             level(d, "inside"), level(d, "outside"),
                             number(d, "ramp", path, 0.0, minimum=0, maximum=MAX_COORDINATE))
    # regions
    check_keys(d, path, ("type", "default", "regions"))
    if not isinstance(d.get("regions"), list):
        fail(f"{path}.regions", "is required (list of {polygon: [...], value: ...})")
    polys, vals = [], []
    for k, reg in enumerate(d["regions"]):
        rp = f"{path}.regions[{k}]"
        reg = mapping(reg, rp)
        check_keys(reg, rp, ("polygon", "value"))
        if "polygon" not in reg:
            fail(f"{rp}.polygon", "is required")
        polys.append(polygon(reg["polygon"], f"{rp}.polygon"))
        vals.append(number(reg, "value", rp, required=True, minimum=lowest, maximum=MAX_LEVEL))
    return fields.Regions(level(d, "default"), polys, vals)


def _parse_roughness(value, base_dir: Path | None, domain: Domain):
    """physics.manning: a number, or a field of Manning's n (regions of land use, a raster), 0 <= n <= 1."""
    if value is None or (isinstance(value, (int, float)) and not isinstance(value, bool)):
        return number({"manning": value}, "manning", "physics", 0.0, minimum=0, maximum=1.0)
    field = _parse_field(value, "physics.manning", base_dir, kind="roughness", nonnegative=True)
    _check_raster(field, "physics.manning", domain)
    values = field.values[np.isfinite(field.values)] if isinstance(field, fields.Raster) else \
        np.array([field.default, *field.values]) if isinstance(field, fields.Regions) else np.array([field.value])
    if np.any(values > 1.0):
        fail("physics.manning", f"Manning's n must be <= 1, got {values.max():g}")
    return field


def _check_raster(field, path: str, domain: Domain) -> None:
    """A raster must cover the domain, and hold no NODATA where the domain reads it."""
    if not isinstance(field, fields.Raster):
        return
    lo, hi = field.extent
    tol = 1e-9 * max(1.0, float(np.max(np.abs(np.concatenate([lo, hi])))))
    outside = np.nonzero(np.any(domain.vertices < lo - tol, axis=1) | np.any(domain.vertices > hi + tol, axis=1))[0]
    if len(outside):   # (a 1D case's vertices lie on y = 0, where it reads the raster)
        v = domain.vertices[outside[0]]
        fail(f"{path}.file", f"the domain reaches ({v[0]:g}, {v[1]:g}), outside {field.name}'s extent "
             f"[{lo[0]:g}, {hi[0]:g}] x [{lo[1]:g}, {hi[1]:g}]")
    if not np.any(field.nodata):
        return
    iy, ix = np.nonzero(field.nodata)
    centres = np.column_stack([field.x[ix], field.y[iy]])
    reach = float(np.hypot(*field.cell))          # bilinear reads a cell up to one cell away from its centre
    if domain.dim == 1:
        near = (np.abs(centres[:, 1]) < reach) & (centres[:, 0] > domain.vertices[0, 0] - reach) \
            & (centres[:, 0] < domain.vertices[1, 0] + reach)
    else:
        near = domain.contains(centres) | (domain.edge_distance(centres) < reach)
    if np.any(near):
        c = centres[np.argmax(near)]
        fail(f"{path}.file", f"{field.name} has NODATA where the domain reads it ({int(near.sum())} cells, the "
             f"first at ({c[0]:g}, {c[1]:g})); set {path}.nodata: nearest, or a number, to fill them")


def _parse_initial(d: dict, dim: int, base_dir) -> fields.InitialState:
    ini = mapping(d.get("initial"), "initial") if "initial" in d else fail("initial", "is required")
    check_keys(ini, "initial", ("depth", "free_surface", "velocity"))
    if ("depth" in ini) == ("free_surface" in ini):
        fail("initial", "give exactly one of depth or free_surface")
    depth = _parse_field(ini["depth"], "initial.depth", base_dir, nonnegative=True) if "depth" in ini else None
    surface = _parse_field(ini["free_surface"], "initial.free_surface", base_dir) if "free_surface" in ini else None
    vel = ini.get("velocity", 0.0)
    if isinstance(vel, (int, float)) and not isinstance(vel, bool):
        velocity = np.array([number({"velocity": vel}, "velocity", "initial", minimum=-MAX_SPEED,
                                    maximum=MAX_SPEED), 0.0])
    else:
        velocity = vector(vel, "initial.velocity", bound=MAX_SPEED)
        if velocity.size == 1:
            velocity = np.array([velocity[0], 0.0])
        if velocity.size != 2:
            fail("initial.velocity", f"must be a number or [u, v], got {velocity.size} numbers")
    if dim == 1 and velocity[1] != 0:
        fail("initial.velocity", "a 1D case has no y velocity")
    return fields.InitialState(depth, surface, velocity)


def _parse_reference(d: dict, initial: fields.InitialState, dim: int, bed: fields.Field) -> ReferenceSpec | None:
    if "reference" not in d or d["reference"] is None:
        return None
    r = d["reference"]
    if isinstance(r, str):
        r = {"type": r}
    r = mapping(r, "reference")
    check_keys(r, "reference", ("type", "axis_y", "position", "upstream", "downstream", "level",
                                 "center", "radius", "inside", "outside", "r_max", "cells", "discharge", "flow",
                               "h0", "a", "eta"))
    kind = choice(r, "type", "reference", REFERENCE_KINDS, required=True)
    params: dict[str, Any] = {}
    if kind in ("stoker", "ritter"):
        dam = initial.depth
        if not isinstance(dam, fields.DamBreak) and not all(k in r for k in ("position", "upstream")):
            fail("reference", f"{kind} needs initial.depth of type dam_break (or position/upstream/downstream here)")
        params["position"] = number(r, "position", "reference", dam.position if dam is not None and
                                     isinstance(dam, fields.DamBreak) else None, required=True,
                                     minimum=-2 * MAX_COORDINATE, maximum=2 * MAX_COORDINATE)
        params["upstream"] = number(r, "upstream", "reference", getattr(dam, "upstream", None),
                                     exclusive_minimum=0, maximum=MAX_LEVEL, required=True)
        down_default = getattr(dam, "downstream", 0.0)
        params["downstream"] = number(r, "downstream", "reference", down_default, minimum=0, maximum=MAX_LEVEL)
        if kind == "stoker" and not 0 < params["downstream"] < params["upstream"]:
            fail("reference", "stoker needs 0 < downstream < upstream depth (use ritter for a dry bed)")
        if kind == "ritter" and params["downstream"] != 0:
            fail("reference", "ritter is the dry-bed solution: downstream depth must be 0 (use stoker)")
        if isinstance(dam, fields.DamBreak) and dam.direction[1] != 0:
            fail("reference", f"{kind} compares along x: the dam must face the x direction")
        if dim == 2:
            params["axis_y"] = number(r, "axis_y", "reference", None, minimum=-MAX_COORDINATE,
                                      maximum=MAX_COORDINATE)
    if kind == "lake_at_rest":
        surface = initial.free_surface
        default = surface.value if isinstance(surface, fields.Constant) else None
        params["level"] = number(r, "level", "reference", default, required=True, minimum=-MAX_LEVEL,
                                 maximum=MAX_LEVEL)
    if kind == "radial":
        params.update(_parse_radial_reference(r, initial, dim))
    if kind == "bump":
        params.update(_parse_bump_reference(r))
    if kind == "thacker":
        params.update(_parse_thacker_reference(r, initial, dim, bed))
    return ReferenceSpec(kind, params)


REFERENCE_KINDS = ("stoker", "ritter", "lake_at_rest", "radial", "bump", "thacker")


def _parse_thacker_reference(r: dict, initial: fields.InitialState, dim: int, bed: fields.Field) -> dict:
    """Thacker's planar surface in a paraboloid (SPEC §6): the basin from the bed (type paraboloid),
    the amplitude eta from the initial plane free surface (its x slope is 2 eta h0 / a^2), unless given."""
    if dim != 2:
        fail("reference", "thacker is the 2D planar surface in a paraboloid: it needs a 2D domain")
    basin = bed if isinstance(bed, fields.Paraboloid) else None
    if basin is None and not all(k in r for k in ("center", "h0", "a")):
        fail("reference", "thacker needs a bed of type paraboloid (or center/h0/a here)")
    center = vector(r["center"], "reference.center", 2) if "center" in r else np.asarray(basin.center, dtype=float)
    if center.size != 2:
        fail("reference.center", "thacker needs the basin's [x, y] centre")
    h0 = number(r, "h0", "reference", getattr(basin, "depth", None), exclusive_minimum=0, required=True)
    a = number(r, "a", "reference", getattr(basin, "radius", None), exclusive_minimum=0, required=True)
    plane = initial.free_surface if isinstance(initial.free_surface, fields.Plane) else None
    eta_default = float(plane.gradient[0]) * a * a / (2.0 * h0) if plane is not None else None
    eta = number(r, "eta", "reference", eta_default, exclusive_minimum=0, required=True)
    return {"center": [float(v) for v in center], "h0": h0, "a": a, "eta": eta}


def _parse_radial_reference(r: dict, initial: fields.InitialState, dim: int) -> dict:
    """The cylindrical dam break's column, from initial.depth (type column) unless given here."""
    if dim != 2:
        fail("reference", "radial compares along rays from the column's centre: it needs a 2D domain")
    col = initial.depth if isinstance(initial.depth, fields.Column) else None
    if col is None and not all(k in r for k in ("center", "radius", "inside", "outside")):
        fail("reference", "radial needs initial.depth of type column (or center/radius/inside/outside here)")
    center = (vector(r["center"], "reference.center", 2, MAX_COORDINATE) if "center" in r
              else np.asarray(col.center, dtype=float))
    out = {"center": [float(v) for v in center],
           "radius": number(r, "radius", "reference", getattr(col, "radius", None), exclusive_minimum=0,
                             maximum=MAX_COORDINATE, required=True),
           "inside": number(r, "inside", "reference", getattr(col, "inside", None), exclusive_minimum=0,
                             maximum=MAX_LEVEL, required=True),
           "outside": number(r, "outside", "reference", getattr(col, "outside", None), exclusive_minimum=0,
                              maximum=MAX_LEVEL, required=True),
           # default: the farthest corner
           "r_max": number(r, "r_max", "reference", None, exclusive_minimum=0, maximum=MAX_COORDINATE),
           "cells": number(r, "cells", "reference", 4000, minimum=100, maximum=1_000_000, integer=True)}
    return out


def _parse_bump_reference(r: dict) -> dict:
    """Steady flow over the bump: a named flow of SPEC §5, or discharge (+ outflow depth) given here."""
    flow = choice(r, "flow", "reference", tuple(BUMP_FLOWS), None)
    base = dict(BUMP_FLOWS[flow]) if flow else {}
    if flow is None and "discharge" not in r:
        fail("reference.discharge", f"is required for bump (or reference.flow: {' | '.join(BUMP_FLOWS)})")
    return {"flow": flow,
            "discharge": number(r, "discharge", "reference", base.get("discharge"), exclusive_minimum=0,
                                maximum=MAX_DISCHARGE),
            "downstream": number(r, "downstream", "reference", base.get("downstream"), exclusive_minimum=0,
                                 maximum=MAX_LEVEL)}


def _absolute_files(node, base: Path):
    """A copy of case data whose `file:` entries (rasters) are absolute paths."""
    if isinstance(node, dict):
        out = {k: _absolute_files(v, base) for k, v in node.items()}
        if isinstance(out.get("file"), str) and not Path(out["file"]).is_absolute():
            out["file"] = str((base / out["file"]).resolve())
        return out
    if isinstance(node, list):
        return [_absolute_files(v, base) for v in node]
    return node


# --------------------------------------------------------------------------- gauges, sections, envelopes
_PROBE_NAME = re.compile(r"[A-Za-z0-9_.\-]{1,64}")


def _parse_probes(d: dict, domain: Domain, spacing: float, time: TimeSpec) -> ProbeSpec:
    gauges = [Gauge(name, _probe_point(item, f"gauges[{k}]", domain), on_axis=domain.dim == 1)
              for k, (item, name) in enumerate(_named_items(d, "gauges"))]
    sections = [_section(item, f"sections[{k}]", name, domain)
                for k, (item, name) in enumerate(_named_items(d, "sections"))]
    envelope = None
    if d.get("envelopes") is not None:
        e = mapping(d["envelopes"], "envelopes")
        check_keys(e, "envelopes", ("spacing", "arrival_depth"))
        envelope = EnvelopeSpec(number(e, "spacing", "envelopes", required=True, exclusive_minimum=0),
                                number(e, "arrival_depth", "envelopes", 0.01, minimum=0))
        lo, hi = domain.bounds
        cells = np.prod(np.maximum(np.ceil((hi - lo) / envelope.spacing), 1))
        if cells > 2e7:
            fail("envelopes.spacing", f"gives {cells:.3g} grid cells; at most 2e7")
    return ProbeSpec(gauges, sections, envelope, time.gauge_interval)


def _named_items(d: dict, key: str) -> list[tuple[dict, str]]:
    """The mappings of a list of named probes, their names checked: words, each used once."""
    value = d.get(key)
    if value is None:
        return []
    if not isinstance(value, list):
        fail(key, f"must be a list of {{name: ..., ...}}, got {kind_of(value)}")
    out, seen = [], set()
    for k, item in enumerate(value):
        item = mapping(item, f"{key}[{k}]")
        name = item.get("name")
        if not isinstance(name, str) or not _PROBE_NAME.fullmatch(name):
            fail(f"{key}[{k}].name", f"must be a word of letters, digits, '_', '-' or '.', got {kind_of(name)}")
        if name in seen:
            fail(f"{key}[{k}].name", f"'{name}' is used twice")
        seen.add(name)
        out.append((item, name))
    return out


def _probe_point(item: dict, path: str, domain: Domain) -> np.ndarray:
    check_keys(item, path, ("name", "point"))
    if "point" not in item:
        fail(f"{path}.point", "is required ([x, y]; a number x in 1D)")
    raw = item["point"]
    if domain.dim == 1 and not isinstance(raw, list):
        raw = [raw]
    point = vector(raw, f"{path}.point")
    if point.size != 2 and not (domain.dim == 1 and point.size == 1):
        fail(f"{path}.point", f"must be [x, y]{' (or x in 1D)' if domain.dim == 1 else ''}")
    point = np.array([point[0], 0.0 if domain.dim == 1 else point[1]])   # 1D: y is ignored
    if not domain.contains(point[None, :])[0]:
        fail(f"{path}.point", f"({point[0]:g}, {point[1]:g}) lies outside the domain")
    return point


def _section(item: dict, path: str, name: str, domain: Domain) -> Section:
    check_keys(item, path, ("name", "line", "x"))
    if ("line" in item) == ("x" in item):
        fail(path, "give the section as line: [[x1, y1], [x2, y2]] (or x: a position, in 1D)")
    if "x" in item:
        if domain.dim != 1:
            fail(f"{path}.x", "is for 1D cases; a 2D section is a line: [[x1, y1], [x2, y2]]")
        x = number(item, "x", path, required=True)
        lo, hi = domain.bounds
        if not lo[0] < x < hi[0]:
            fail(f"{path}.x", f"must lie inside the interval [{lo[0]:g}, {hi[0]:g}], got {x:g}")
        return Section(name, np.array([x, -1.0]), np.array([x, 1.0]), across=True)
    ends = points(item["line"], f"{path}.line", 2)
    if len(ends) != 2:
        fail(f"{path}.line", f"must be two points [[x1, y1], [x2, y2]], got {len(ends)}")
    if np.allclose(ends[0], ends[1]):
        fail(f"{path}.line", "has zero length")
    if domain.dim == 1:
        fail(f"{path}.line", "a 1D section is a point: give x: a position")
    s = np.linspace(0.0, 1.0, 257)
    if not np.any(domain.contains(ends[0][None, :] + s[:, None] * (ends[1] - ends[0])[None, :])):
        fail(f"{path}.line", "lies outside the domain")
    return Section(name, ends[0], ends[1])


# --------------------------------------------------------------------------- entry points
def parse_case(data: dict, source_path: Path | None = None, method_override: str | None = None, *,
               check_memory: bool = True) -> Case:
    """Validate a case mapping; raise CaseError naming the first problem found (with `check_memory`,
    also a run that would not fit in this machine's memory)."""
    if not isinstance(data, dict):
        raise CaseError(f"case must be a YAML mapping, got {kind_of(data)}")
    methods = method_names()
    check_keys(data, "", _TOP_KEYS + methods)
    name = data.get("name")
    if name is None:
        fail("name", "is required")
    check_name(name)
    description = data.get("description", "")
    if not isinstance(description, str):
        fail("description", f"must be text, got {kind_of(description)}")
    method = method_override or choice(data, "method", "", methods, required=True)
    spec = method_spec(method, "--method" if method_override else "method")
    base_dir = source_path.parent if source_path is not None else None
    time = _parse_time(data)
    domain = _parse_domain(data)
    particles = _parse_particles(data, domain, spec.default_layout(domain))
    bed = _parse_field(data.get("bed", 0.0), "bed", base_dir, kind="bed") if data.get("bed") is not None \
        else fields.Constant(0.0)
    _check_raster(bed, "bed", domain)
    initial = _parse_initial(data, domain.dim, base_dir)
    phys = mapping(data.get("physics", {}) or {}, "physics")
    check_keys(phys, "physics", ("g", "manning"))
    g = number(phys, "g", "physics", 9.81, exclusive_minimum=0, maximum=1000.0)
    manning = _parse_roughness(phys.get("manning"), base_dir, domain)
    options = {m: method_spec(m).parse(data.get(m), m) for m in methods}
    if "output" in data and data["output"] is not None:
        check_keys(mapping(data["output"], "output"), "output", ())
    reference = _parse_reference(data, initial, domain.dim, bed)
    checks = _parse_checks(data)
    probes = _parse_probes(data, domain, particles.spacing, time)
    case = Case(name, description, method, time, domain, particles, bed, initial, g, manning, reference,
                options, checks, source_path, data, probes=probes)
    spec.adjust_case(case)
    _check_consistency(case)
    spec.check_case(case)
    if check_memory:
        _check_memory(case)
    else:
        case.memory = memory_estimate(case)
    return case


def probe_points(case: Case, per_axis: int = 256) -> np.ndarray:
    """Points where the input layer looks at the initial state: a grid over the whole domain (as fine
    as the lattice when that is coarser) and the features a grid can miss (a column's centre, the
    regions' vertices and centroids)."""
    lo, hi = case.domain.bounds
    if case.dim == 1:
        n = int(min(max(per_axis, (hi[0] - lo[0]) / case.particles.spacing + 1), 65536))
        return np.column_stack([np.linspace(lo[0], hi[0], n), np.zeros(n)])
    n = [int(min(max(per_axis, (hi[k] - lo[k]) / case.particles.spacing + 1), 1024)) for k in (0, 1)]
    gx, gy = np.meshgrid(np.linspace(lo[0], hi[0], n[0]), np.linspace(lo[1], hi[1], n[1]))
    extra = []
    for f in (case.initial.depth, case.initial.free_surface):
        if isinstance(f, fields.Column):
            extra.append(np.asarray(f.center, dtype=float)[None, :])
        if isinstance(f, fields.Regions):
            for poly in f.polygons:
                extra += [poly, poly.mean(axis=0)[None, :]]
    grid = np.column_stack([gx.ravel(), gy.ravel()])
    pts = np.concatenate([grid] + extra) if extra else grid
    return pts[case.domain.contains(pts)]


def _check_consistency(case: Case) -> None:
    """Checks that need several sections at once, over the whole domain."""
    probe = probe_points(case)
    depth = case.initial.depth_at(probe, case.bed)
    key = "initial.depth" if case.initial.depth is not None else "initial.free_surface"
    if not np.all(np.isfinite(depth)):
        fail(key, "gives non-finite depths")
    if np.all(depth <= 0):
        fail(key, "leaves the whole domain dry (depth 0 everywhere)")
    if np.max(depth) > MAX_LEVEL:
        fail(key, f"gives depths up to {np.max(depth):g} m (with the bed); at most {MAX_LEVEL:g}")
    if case.particles.layout == "polar" and case.dim == 1:
        fail("particles.layout", "polar needs a 2D domain")
    if case.dim == 1 and isinstance(case.initial.depth or case.initial.free_surface, (fields.Column, fields.Regions)):
        fail(key, "column and regions need a 2D domain")
    if case.time.dt is not None and case.time.end / case.time.dt > case.time.max_steps:
        fail("time.dt", f"needs {case.time.end / case.time.dt:.3g} steps, more than time.max_steps "
             f"({case.time.max_steps})")


# --------------------------------------------------------------------------- memory
PROCESS_BYTES = 270 * 2 ** 20   # the interpreter, numpy, scipy, numba, h5py, the compiled kernels: 252 MB measured


@dataclass
class MemoryEstimate:
    """The memory a run will need, estimated before seeding from the method's own figures."""
    particles: float
    bytes_per_particle: float
    available: int | None          # what the machine (container, ulimit -v) still gives, None if unknown
    process: float = PROCESS_BYTES
    disk: float = 0.0              # bytes the outputs will take (every output time)

    @property
    def total(self) -> float:
        return self.process + self.particles * self.bytes_per_particle

    @property
    def fits(self) -> bool:
        return self.available is None or self.total <= self.available

    def describe(self) -> str:
        have = f"{_bytes(self.available)} available" if self.available is not None else "available memory unknown"
        count = f"{self.particles:,.0f}".replace(",", " ")
        return (f"about {_bytes(self.total)} ({count} particles x {_bytes(self.bytes_per_particle)}"
                f" + {_bytes(self.process)} for the process; {have})")


def describe_bytes(n: float) -> str:
    """1.2 GB, 35 MB, 800 B."""
    return _bytes(n)


def _bytes(n: float) -> str:
    for unit, size in (("GB", 2 ** 30), ("MB", 2 ** 20), ("KB", 2 ** 10)):
        if n >= size:
            return f"{n / size:.3g} {unit}"
    return f"{n:.0f} B"


def memory_estimate(case: Case) -> MemoryEstimate:
    spec = method_spec(case.method)
    particles = float(spec.particle_count(case))
    disk = len(case.time.output_times()) * particles * float(spec.bytes_per_output(case))
    return MemoryEstimate(particles, float(spec.bytes_per_particle(case)), available_memory(), disk=disk)


def _check_memory(case: Case) -> None:
    estimate = memory_estimate(case)
    case.memory = estimate
    if not estimate.fits:
        key = "particles.count" if case.particles.count_requested is not None else "particles.spacing"
        fail(key, f"the run needs {estimate.describe()}: more than the machine has")


def load_case(name_or_path: str | Path, overrides=None, method: str | None = None, *,
              check_memory: bool = True) -> Case:
    """Read and validate a case file or a bundled case (by name); `overrides` is a list of KEY=VALUE
    (as `--set`) or a mapping of dotted keys to values; `method` replaces the case's own. With
    `check_memory` (the default) a run that would not fit in this machine's memory is refused."""
    path = resolve(name_or_path)
    data = load_yaml(path)
    if overrides:
        data = apply_overrides(data, overrides)
    return parse_case(data, path, method, check_memory=check_memory)


# what `resume` may change: when the run ends, what it writes, what it checks; anything else would
# make it another run than the one its checkpoint holds
RESUMABLE_KEYS = ("time.end", "time.output_interval", "time.output_times", "time.checkpoint_interval",
                  "time.gauge_interval", "time.max_steps", "checks.")


def load_resumed_case(run_dir: str | Path, overrides=None, *, checkpoint_time: float, checkpoint_case: str,
                      checkpoint_method: str) -> Case:
    """The case of a run folder (its case.yaml) as `resume` continues it: `overrides` only of
    RESUMABLE_KEYS, and the end after the checkpoint's time."""
    path = Path(run_dir) / "case.yaml"
    if not path.is_file():
        fail("RUN_DIR", f"{run_dir} holds no case.yaml (is it a run folder?)")
    items = list(overrides.items()) if isinstance(overrides, dict) else [
        tuple(item.split("=", 1)) if "=" in item else (item, None) for item in overrides or []]
    for key, _ in items:
        if not any(key == k or (k.endswith(".") and key.startswith(k)) for k in RESUMABLE_KEYS):
            fail(key, "cannot change on resume (only " + ", ".join(k.rstrip(".") for k in RESUMABLE_KEYS)
                 + "); run the case anew instead")
    case = load_case(path, overrides, check_memory=False)
    if case.name != checkpoint_case or case.method != checkpoint_method:
        fail("RUN_DIR", f"the checkpoint is of {checkpoint_case} ({checkpoint_method}), case.yaml of "
             f"{case.name} ({case.method})")
    if case.time.end <= checkpoint_time * (1 + 1e-12):
        fail("time.end", f"must be after the checkpoint's time {checkpoint_time:g} s, got {case.time.end:g} "
             "(--set time.end=T to go further)")
    return case
