"""YAML case file -> validated `Case`. Every input error is raised here as `CaseError`.

A `CaseError` message is one line naming the dotted key and the problem,
e.g. ``initial.depth.upstream: must be >= 0, got -1``. The CLI prints it and
exits with status 2.
"""
from __future__ import annotations

import difflib
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from . import fields
from .boundaries import OpenEdge
from .geometry import Domain, self_intersection, signed_area
from .nvm.parameters import SOURCE_PRESET as NVM_SOURCE_PRESET
from .nvm.parameters import NVMParameters
from .sph.parameters import SOURCE_PRESET, SPHParameters


class CaseError(ValueError):
    """A malformed or inconsistent case; the message names the key."""


class _Loader(yaml.SafeLoader):
    """PyYAML's safe loader, also reading 1e-3 / 2E5 / 1.0e3 as numbers (YAML 1.2), not as text."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^(?:[-+]?[0-9][0-9_]*(?:\.[0-9_]*)?[eE][-+]?[0-9]+|[-+]?\.[0-9][0-9_]*[eE][-+]?[0-9]+)$"),
    list("-+.0123456789"))


def _yaml(text: str):
    return yaml.load(text, Loader=_Loader)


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
    manning: float
    sph: SPHParameters
    reference: ReferenceSpec | None
    source_path: Path | None = None
    raw: dict = field(default_factory=dict)
    nvm: NVMParameters = field(default_factory=NVMParameters)
    warnings: list = field(default_factory=list)   # accepted but worth saying (printed by the CLI)

    @property
    def dim(self) -> int:
        return self.domain.dim


# --------------------------------------------------------------------------- helpers
_TOP_KEYS = ("name", "description", "method", "time", "domain", "particles", "bed", "initial",
             "physics", "sph", "nvm", "reference", "output")
METHODS = ("sph", "nvm")


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def _fail(path: str, message: str):
    raise CaseError(_one_line(f"{path}: {message}"))


def _check_keys(d: dict, path: str, allowed) -> None:
    for key in d:
        if not isinstance(key, str) or key not in allowed:
            close = difflib.get_close_matches(str(key), list(allowed), n=1)
            if close:
                hint = f" (did you mean '{close[0]}'?)"
            elif allowed:
                hint = f" (valid keys: {', '.join(allowed)})"
            else:
                hint = f" ({path} takes no keys in this version)"
            _fail(f"{path}.{key}" if path else str(key), f"unknown key{hint}")


def _mapping(value, path: str) -> dict:
    if not isinstance(value, dict):
        _fail(path, f"must be a mapping, got {_kind(value)}")
    return value


def _kind(value) -> str:
    if value is None:
        return "nothing"
    if isinstance(value, bool):
        return f"a boolean ({value})"
    if isinstance(value, (int, float)):
        return f"a number ({value})"
    if isinstance(value, str):
        text = _one_line(value)
        return f"the text '{text if len(text) <= 40 else text[:37] + '...'}'"
    if isinstance(value, list):
        return "a list"
    if isinstance(value, dict):
        return "a mapping"
    return type(value).__name__


def _number(d: dict, key: str, path: str, default=None, *, required=False, minimum=None,
            exclusive_minimum=None, maximum=None, integer=False):
    full = f"{path}.{key}" if path else key
    if key not in d or d[key] is None:
        if required and default is None:
            _fail(full, "is required")
        return default
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        _fail(full, f"must be a number, got {_kind(v)}")
    if integer and not float(v).is_integer():
        _fail(full, f"must be a whole number, got {v}")
    if not math.isfinite(v):
        _fail(full, f"must be finite, got {v}")
    if minimum is not None and v < minimum:
        _fail(full, f"must be >= {minimum:g}, got {v:g}")
    if exclusive_minimum is not None and v <= exclusive_minimum:
        _fail(full, f"must be > {exclusive_minimum:g}, got {v:g}")
    if maximum is not None and v > maximum:
        _fail(full, f"must be <= {maximum:g}, got {v:g}")
    return int(v) if integer else float(v)


def _choice(d: dict, key: str, path: str, choices, default=None, *, required=False) -> str:
    full = f"{path}.{key}" if path else key
    if key not in d or d[key] is None:
        if required:
            _fail(full, f"is required (one of {', '.join(choices)})")
        return default
    v = d[key]
    if not isinstance(v, str) or v not in choices:
        close = difflib.get_close_matches(str(v), list(choices), n=1)
        hint = f"; did you mean '{close[0]}'?" if close else ""
        _fail(full, f"must be one of {', '.join(choices)}, got {_kind(v)}{hint}")
    return v


def _vector(value, path: str, length: int | None = None) -> np.ndarray:
    if isinstance(value, bool) or not isinstance(value, (list, tuple)):
        _fail(path, f"must be a list of numbers, got {_kind(value)}")
    for k, x in enumerate(value):
        if isinstance(x, bool) or not isinstance(x, (int, float)):
            _fail(path, f"must be a list of numbers, got {_kind(x)} at position {k}")
    if length is not None and len(value) != length:
        _fail(path, f"must have {length} numbers, got {len(value)}")
    arr = np.asarray(value, dtype=float)
    if not np.all(np.isfinite(arr)):
        _fail(path, "must contain finite numbers")
    return arr


def _points(value, path: str, min_points: int) -> np.ndarray:
    if not isinstance(value, list) or not value:
        _fail(path, f"must be a list of [x, y] pairs, got {_kind(value)}")
    rows = [_vector(p, f"{path}[{k}]", 2) for k, p in enumerate(value)]
    if len(rows) < min_points:
        _fail(path, f"needs at least {min_points} points, got {len(rows)}")
    return np.array(rows)


def _polygon(value, path: str) -> np.ndarray:
    """A simple polygon of >= 3 distinct vertices (a repeated closing vertex is dropped)."""
    v = _points(value, path, 3)
    if len(v) > 3 and np.allclose(v[0], v[-1]):
        v = v[:-1]
    elif np.allclose(v[0], v[-1]):
        _fail(path, "needs at least 3 distinct vertices")
    dup = np.nonzero(np.all(np.isclose(v, np.roll(v, -1, axis=0)), axis=1))[0]
    if len(dup):
        _fail(f"{path}[{dup[0]}]", "repeats the next vertex (zero-length edge)")
    # before the area test: a symmetric bow-tie has zero signed area but is a crossing, not a line
    crossing = self_intersection(v)
    if crossing is not None:
        _fail(path, f"is self-intersecting: edge {crossing[0]} crosses edge {crossing[1]}")
    extent = float(np.max(np.ptp(v, axis=0)))
    if abs(signed_area(v)) <= 1e-12 * extent * extent:
        _fail(path, "has zero area (collinear vertices)")
    return v


# --------------------------------------------------------------------------- sections
def _parse_time(d: dict) -> TimeSpec:
    t = _mapping(d.get("time"), "time") if "time" in d else _fail("time", "is required")
    _check_keys(t, "time", ("end", "cfl", "dt", "output_interval", "output_times", "integrator",
                            "newmark_beta", "newmark_gamma", "max_steps"))
    end = _number(t, "end", "time", required=True, exclusive_minimum=0)
    cfl = _number(t, "cfl", "time", exclusive_minimum=0, maximum=2.0)
    dt = _number(t, "dt", "time", exclusive_minimum=0)
    if cfl is not None and dt is not None:
        _fail("time", "give either cfl or dt, not both")
    if cfl is None and dt is None:
        cfl = 0.4
    output_list = None
    if "output_times" in t:
        if "output_interval" in t:
            _fail("time", "give either output_interval or output_times, not both")
        output_list = [float(v) for v in _vector(t["output_times"], "time.output_times")]
        bad = [v for v in output_list if not 0 < v <= end]
        if bad:
            _fail("time.output_times", f"times must lie in (0, time.end = {end:g}], got {bad[0]:g}")
        interval = None
    else:
        interval = _number(t, "output_interval", "time", end / 10.0, exclusive_minimum=0)
        # an interval beyond the end (a shortened run: --set time.end=...) writes the start and the end
        if end / interval > 100000:
            _fail("time.output_interval", f"gives {end / interval:.0f} outputs; at most 100000")
    beta = _number(t, "newmark_beta", "time", 0.0, minimum=0, maximum=0.5)
    gamma = _number(t, "newmark_gamma", "time", 0.5, minimum=0.5, maximum=1.0)
    return TimeSpec(end, cfl, dt, interval, _choice(t, "integrator", "time", ("newmark", "euler"), "newmark"),
                    beta, gamma, _number(t, "max_steps", "time", 10_000_000, minimum=1, integer=True),
                    output_list)


def _parse_domain(d: dict) -> Domain:
    dom = _mapping(d.get("domain"), "domain") if "domain" in d else _fail("domain", "is required")
    _check_keys(dom, "domain", ("interval", "polygon", "rectangle", "boundaries"))
    given = [k for k in ("interval", "polygon", "rectangle") if k in dom]
    if len(given) != 1:
        _fail("domain", "give exactly one of interval (1D), polygon or rectangle (2D)"
              + (f", got {' and '.join(given)}" if given else ""))
    kind = given[0]
    if kind == "interval":
        a, b = _vector(dom["interval"], "domain.interval", 2)
        if not b > a:
            _fail("domain.interval", f"must be [start, end] with end > start, got [{a:g}, {b:g}]")
        domain = Domain.interval(a, b)
    elif kind == "rectangle":
        r = _mapping(dom["rectangle"], "domain.rectangle")
        _check_keys(r, "domain.rectangle", ("x", "y"))
        for k in ("x", "y"):
            if k not in r:
                _fail(f"domain.rectangle.{k}", "is required ([min, max])")
        x0, x1 = _vector(r["x"], "domain.rectangle.x", 2)
        y0, y1 = _vector(r["y"], "domain.rectangle.y", 2)
        if not (x1 > x0 and y1 > y0):
            _fail("domain.rectangle", "needs x = [min, max] and y = [min, max] with max > min")
        vertices = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
    else:
        vertices = _polygon(dom["polygon"], "domain.polygon")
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
        _fail("domain.boundaries", f"must be a list of {{edges: [...], kind: ...}}, got {_kind(value)}")
    kinds = ["wall"] * nedges
    open_edges = []
    for k, item in enumerate(value):
        path = f"domain.boundaries[{k}]"
        item = _mapping(item, path)
        _check_keys(item, path, ("edges", "kind", "discharge", "hydrograph", "depth"))
        if "edges" not in item:
            _fail(f"{path}.edges", "is required (list of edge numbers)")
        edges = item["edges"] if isinstance(item["edges"], list) else [item["edges"]]
        for e in edges:
            if isinstance(e, bool) or not isinstance(e, int) or not 0 <= e < nedges:
                _fail(f"{path}.edges", f"edge numbers must be whole numbers 0..{nedges - 1}, got {_kind(e)}")
        edge_kind = _choice(item, "kind", path, ("wall", "inflow", "outflow"), required=True)
        settings = _open_edge_settings(item, path, edge_kind)
        for e in edges:
            if kinds[e] != "wall" or any(o.index == e for o in open_edges):
                _fail(f"{path}.edges", f"edge {e} is given twice")
            kinds[e] = edge_kind
            if edge_kind != "wall":
                open_edges.append(OpenEdge(e, edge_kind, **settings, label=e))
    return kinds, open_edges


def _open_edge_settings(item: dict, path: str, edge_kind: str) -> dict:
    if edge_kind == "wall":
        for key in ("discharge", "hydrograph", "depth"):
            if key in item:
                _fail(f"{path}.{key}", "is for inflow or outflow edges, not walls")
        return {}
    if edge_kind == "inflow":
        if ("discharge" in item) == ("hydrograph" in item):
            _fail(path, "an inflow edge needs exactly one of discharge (m^2/s per unit width) or "
                  "hydrograph ([[t, q], ...])")
        hydrograph = None
        if "hydrograph" in item:
            table = item["hydrograph"]
            if (not isinstance(table, list) or len(table) < 2
                    or not all(isinstance(row, list) and len(row) == 2 for row in table)):
                _fail(f"{path}.hydrograph", "must be a list of at least two [t, q] pairs")
            hydrograph = np.array([_vector(row, f"{path}.hydrograph", 2) for row in table])
            if np.any(np.diff(hydrograph[:, 0]) <= 0):
                _fail(f"{path}.hydrograph", "times must increase")
            if np.any(hydrograph[:, 1] < 0):
                _fail(f"{path}.hydrograph", f"discharges must be >= 0, got {hydrograph[:, 1].min():g}")
        discharge = _number(item, "discharge", path, None, minimum=0)
        depth = _number(item, "depth", path, None, exclusive_minimum=0)
        return {"discharge": discharge, "hydrograph": hydrograph, "depth": depth}
    for key in ("discharge", "hydrograph"):
        if key in item:
            _fail(f"{path}.{key}", "is for inflow edges; an outflow edge takes depth (a number or free)")
    depth = item.get("depth", "free")
    if depth == "free":
        return {"depth": None}
    return {"depth": _number(item, "depth", path, None, exclusive_minimum=0)}


def _parse_particles(d: dict, domain: Domain, method: str) -> ParticleSpec:
    p = _mapping(d.get("particles"), "particles") if "particles" in d else _fail("particles", "is required")
    _check_keys(p, "particles", ("spacing", "count", "layout", "center"))
    has_spacing, has_count = "spacing" in p, "count" in p
    if has_spacing == has_count:
        _fail("particles", "give exactly one of spacing or count")
    # NVM's default is hex: a square lattice is degenerate for Voronoi (four cocircular nodes a vertex)
    # (with open edges NVM needs rows of nodes along them: square)
    default_layout = "hex" if method == "nvm" and domain.dim == 2 and not domain.open_edges else "square"
    layout = _choice(p, "layout", "particles", ("square", "hex", "polar"), default_layout)
    count = None
    if has_spacing:
        spacing = _number(p, "spacing", "particles", required=True, exclusive_minimum=0)
    else:
        count = _number(p, "count", "particles", required=True, minimum=1, integer=True)
        per_particle = domain.area / count
        if domain.dim == 2 and layout == "hex":
            spacing = math.sqrt(per_particle / (math.sqrt(3) / 2))
        else:
            spacing = per_particle if domain.dim == 1 else math.sqrt(per_particle)
    estimate = domain.area / (spacing ** domain.dim)
    if estimate > 2e7:
        _fail("particles.spacing" if has_spacing else "particles.count",
              f"gives about {estimate:.3g} particles; at most 2e7")
    if estimate < 1.0:
        _fail("particles.spacing", f"{spacing:g} is larger than the domain")
    center = None
    if "center" in p:
        center = _vector(p["center"], "particles.center", 2)
    return ParticleSpec(spacing, layout, center, count)


def _parse_field(value, path: str, base_dir: Path | None, *, allow_raster=False,
                 nonnegative=False) -> fields.Field:
    """A scalar field: a number, or {type: constant|profile|bump|raster|dam_break|column|regions, ...}."""
    def level(d, key, default=None, required=True):
        v = _number(d, key, path, default, required=required and default is None)
        if nonnegative and v is not None and v < 0:
            _fail(f"{path}.{key}", f"must be >= 0, got {v:g}")
        return v

    if isinstance(value, (int, float)) and not isinstance(value, bool):
        v = float(value)
        if not math.isfinite(v):
            _fail(path, f"must be finite, got {v}")
        if nonnegative and v < 0:
            _fail(path, f"must be >= 0, got {v:g}")
        return fields.Constant(v)
    d = _mapping(value, path)
    types = ["constant", "dam_break", "column", "regions"] if not allow_raster else \
        ["constant", "profile", "bump", "raster"]
    ftype = _choice(d, "type", path, types, required=True)
    if ftype == "constant":
        _check_keys(d, path, ("type", "value"))
        return fields.Constant(level(d, "value"))
    if ftype == "profile":
        _check_keys(d, path, ("type", "points"))
        if "points" not in d:
            _fail(f"{path}.points", "is required ([[x, z], ...])")
        pts = _points(d["points"], f"{path}.points", 2)
        if np.any(np.diff(pts[:, 0]) <= 0):
            k = int(np.nonzero(np.diff(pts[:, 0]) <= 0)[0][0]) + 1
            _fail(f"{path}.points[{k}]", f"x must increase, got {pts[k, 0]:g} after {pts[k - 1, 0]:g}")
        return fields.Profile(pts[:, 0], pts[:, 1])
    if ftype == "bump":
        _check_keys(d, path, ("type", "center", "height", "half_width"))
        c = d.get("center", 10.0)
        if not isinstance(c, list) and (isinstance(c, bool) or not isinstance(c, (int, float))):
            _fail(f"{path}.center", f"must be a number (x) or [x, y], got {_kind(c)}")
        center = np.atleast_1d(_vector(c, f"{path}.center") if isinstance(c, list) else
                               _number(d, "center", path, 10.0))
        if center.size not in (1, 2):
            _fail(f"{path}.center", "must be a number (x) or [x, y]")
        return fields.Bump(center, _number(d, "height", path, 0.2),
                           _number(d, "half_width", path, 2.0, exclusive_minimum=0))
    if ftype == "raster":
        _check_keys(d, path, ("type", "file"))
        if not isinstance(d.get("file"), str):
            _fail(f"{path}.file", "is required (path to a .asc or .npz grid)")
        fpath = Path(d["file"])
        if not fpath.is_absolute() and base_dir is not None:
            fpath = base_dir / fpath
        if not fpath.exists():
            _fail(f"{path}.file", f"no such file: {fpath}")
        try:
            return fields.read_raster(fpath)
        except (ValueError, OSError) as err:
            _fail(f"{path}.file", f"{fpath.name}: {err}")
        except Exception as err:  # any other failure reading a user's file is still bad input
            _fail(f"{path}.file", f"{fpath.name}: cannot read ({type(err).__name__}: {err})")
    if ftype == "dam_break":
        _check_keys(d, path, ("type", "position", "direction", "upstream", "downstream", "ramp"))
        raw_dir = d.get("direction", [1.0, 0.0])
        if isinstance(raw_dir, list):
            direction = _vector(raw_dir, f"{path}.direction")
        elif isinstance(raw_dir, (int, float)) and not isinstance(raw_dir, bool):
            direction = np.array([float(_number(d, "direction", path)), 0.0])
        else:
            _fail(f"{path}.direction", f"must be [dx, dy] (or a number, the x component), got {_kind(raw_dir)}")
        if direction.size == 1:
            direction = np.array([direction[0], 0.0])
        if direction.size != 2 or np.linalg.norm(direction) == 0:
            _fail(f"{path}.direction", "must be a non-zero [dx, dy] vector")
        return fields.DamBreak(_number(d, "position", path, required=True), level(d, "upstream"),
                               level(d, "downstream"), direction,
                               _number(d, "ramp", path, 0.0, minimum=0))
    if ftype == "column":
        _check_keys(d, path, ("type", "center", "radius", "inside", "outside", "ramp"))
        if "center" not in d:
            _fail(f"{path}.center", "is required ([x, y])")
        return fields.Column(_vector(d["center"], f"{path}.center", 2),
                             _number(d, "radius", path, required=True, exclusive_minimum=0),
                             level(d, "inside"), level(d, "outside"), _number(d, "ramp", path, 0.0, minimum=0))
    # regions
    _check_keys(d, path, ("type", "default", "regions"))
    if not isinstance(d.get("regions"), list):
        _fail(f"{path}.regions", "is required (list of {polygon: [...], value: ...})")
    polys, vals = [], []
    for k, reg in enumerate(d["regions"]):
        rp = f"{path}.regions[{k}]"
        reg = _mapping(reg, rp)
        _check_keys(reg, rp, ("polygon", "value"))
        if "polygon" not in reg:
            _fail(f"{rp}.polygon", "is required")
        polys.append(_polygon(reg["polygon"], f"{rp}.polygon"))
        vals.append(_nonneg(reg, "value", rp) if nonnegative else _number(reg, "value", rp, required=True))
    return fields.Regions(level(d, "default"), polys, vals)


def _nonneg(d, key, path):
    v = _number(d, key, path, required=True)
    if v < 0:
        _fail(f"{path}.{key}", f"must be >= 0, got {v:g}")
    return v


def _parse_initial(d: dict, dim: int, base_dir) -> fields.InitialState:
    ini = _mapping(d.get("initial"), "initial") if "initial" in d else _fail("initial", "is required")
    _check_keys(ini, "initial", ("depth", "free_surface", "velocity"))
    if ("depth" in ini) == ("free_surface" in ini):
        _fail("initial", "give exactly one of depth or free_surface")
    depth = _parse_field(ini["depth"], "initial.depth", base_dir, nonnegative=True) if "depth" in ini else None
    surface = _parse_field(ini["free_surface"], "initial.free_surface", base_dir) if "free_surface" in ini else None
    vel = ini.get("velocity", 0.0)
    if isinstance(vel, (int, float)) and not isinstance(vel, bool):
        velocity = np.array([float(vel), 0.0])
    else:
        velocity = _vector(vel, "initial.velocity")
        if velocity.size == 1:
            velocity = np.array([velocity[0], 0.0])
        if velocity.size != 2:
            _fail("initial.velocity", f"must be a number or [u, v], got {velocity.size} numbers")
    if dim == 1 and velocity[1] != 0:
        _fail("initial.velocity", "a 1D case has no y velocity")
    return fields.InitialState(depth, surface, velocity)


def _parse_sph(d: dict) -> SPHParameters:
    s = d.get("sph", {}) or {}
    s = _mapping(s, "sph")
    names = list(SPHParameters.__dataclass_fields__) + ["preset"]
    _check_keys(s, "sph", names)
    spec = SPHParameters()
    if "preset" in s:
        preset = _choice(s, "preset", "sph", ("default", "source"))
        if preset == "source":
            spec = SPHParameters(**SOURCE_PRESET)
    from .sph.kernels import KERNELS
    spec.kernel = _choice(s, "kernel", "sph", tuple(KERNELS), spec.kernel)
    spec.smoothing = _number(s, "smoothing", "sph", spec.smoothing, minimum=0.5, maximum=6.0)
    spec.kappa = _number(s, "kappa", "sph", spec.kappa, minimum=1.0, maximum=5.0)
    spec.smoothing_length = _choice(s, "smoothing_length", "sph", ("variable", "fixed"), spec.smoothing_length)
    spec.correction = _choice(s, "correction", "sph", ("none", "partial", "full"), spec.correction)
    spec.viscosity = _choice(s, "viscosity", "sph", ("monaghan", "riemann"), spec.viscosity)
    spec.alpha = _number(s, "alpha", "sph", spec.alpha, minimum=0)
    spec.beta = _number(s, "beta", "sph", spec.beta, minimum=0)
    spec.eps = _number(s, "eps", "sph", spec.eps, exclusive_minimum=0, maximum=1.0)
    spec.momentum = _choice(s, "momentum", "sph", ("auto", "conservative", "balanced", "source"), spec.momentum)
    spec.initial_mass = _choice(s, "initial_mass", "sph", ("area", "fit"), spec.initial_mass)
    spec.moment_correction = _boolean(s, "moment_correction", "sph", spec.moment_correction)
    if spec.kernel == "gaussian_truncated" and spec.smoothing_length == "variable":
        _fail("sph.kernel", "gaussian_truncated jumps at its cut-off, so l cannot follow the depth; "
              "use it with smoothing_length: fixed (or use gaussian)")
    return spec


def _parse_nvm(d: dict) -> NVMParameters:
    s = _mapping(d.get("nvm", {}) or {}, "nvm")
    _check_keys(s, "nvm", list(NVMParameters.__dataclass_fields__) + ["preset"])
    spec = NVMParameters()
    if "preset" in s and _choice(s, "preset", "nvm", ("default", "source")) == "source":
        spec = NVMParameters(**NVM_SOURCE_PRESET)
    spec.momentum = _choice(s, "momentum", "nvm", ("compatible", "conservative", "source"), spec.momentum)
    spec.alpha_expansion = _number(s, "alpha_expansion", "nvm", spec.alpha_expansion, minimum=0)
    spec.alpha = _number(s, "alpha", "nvm", spec.alpha, minimum=0)
    spec.eps = _number(s, "eps", "nvm", spec.eps, exclusive_minimum=0, maximum=1.0)
    spec.viscosity = _choice(s, "viscosity", "nvm", ("rusanov", "muscl"), spec.viscosity)
    spec.interpolation = _choice(s, "interpolation", "nvm", ("laplace", "sibson"), spec.interpolation)
    spec.flux = _choice(s, "flux", "nvm", ("laplace", "mean"), spec.flux)
    spec.boundary = _choice(s, "boundary", "nvm", ("slide",), spec.boundary)
    spec.adapt = _boolean(s, "adapt", "nvm", spec.adapt)
    spec.merge_ratio = _number(s, "merge_ratio", "nvm", spec.merge_ratio, exclusive_minimum=0, maximum=0.9)
    spec.split_ratio = _number(s, "split_ratio", "nvm", spec.split_ratio, minimum=1.1)
    spec.remap = _boolean(s, "remap", "nvm", spec.remap)
    spec.cfl_limit = _number(s, "cfl_limit", "nvm", spec.cfl_limit, exclusive_minimum=0, maximum=2.0)
    spec.jitter = _number(s, "jitter", "nvm", spec.jitter, minimum=0, maximum=0.3)
    return spec


def _boolean(d: dict, key: str, path: str, default: bool) -> bool:
    if key not in d or d[key] is None:
        return default
    if not isinstance(d[key], bool):
        _fail(f"{path}.{key}", f"must be true or false, got {_kind(d[key])}")
    return d[key]


def _parse_reference(d: dict, initial: fields.InitialState, dim: int) -> ReferenceSpec | None:
    if "reference" not in d or d["reference"] is None:
        return None
    r = d["reference"]
    if isinstance(r, str):
        r = {"type": r}
    r = _mapping(r, "reference")
    _check_keys(r, "reference", ("type", "axis_y", "position", "upstream", "downstream", "level",
                                 "center", "radius", "inside", "outside", "r_max", "cells", "discharge", "flow"))
    kind = _choice(r, "type", "reference", REFERENCE_KINDS, required=True)
    params: dict[str, Any] = {}
    if kind in ("stoker", "ritter"):
        dam = initial.depth
        if not isinstance(dam, fields.DamBreak) and not all(k in r for k in ("position", "upstream")):
            _fail("reference", f"{kind} needs initial.depth of type dam_break (or position/upstream/downstream here)")
        params["position"] = _number(r, "position", "reference", dam.position if dam is not None and
                                     isinstance(dam, fields.DamBreak) else None, required=True)
        params["upstream"] = _number(r, "upstream", "reference", getattr(dam, "upstream", None),
                                     exclusive_minimum=0, required=True)
        down_default = getattr(dam, "downstream", 0.0)
        params["downstream"] = _number(r, "downstream", "reference", down_default, minimum=0)
        if kind == "stoker" and not 0 < params["downstream"] < params["upstream"]:
            _fail("reference", "stoker needs 0 < downstream < upstream depth (use ritter for a dry bed)")
        if kind == "ritter" and params["downstream"] != 0:
            _fail("reference", "ritter is the dry-bed solution: downstream depth must be 0 (use stoker)")
        if isinstance(dam, fields.DamBreak) and dam.direction[1] != 0:
            _fail("reference", f"{kind} compares along x: the dam must face the x direction")
        if dim == 2:
            params["axis_y"] = _number(r, "axis_y", "reference", None)
    if kind == "lake_at_rest":
        surface = initial.free_surface
        default = surface.value if isinstance(surface, fields.Constant) else None
        params["level"] = _number(r, "level", "reference", default, required=True)
    if kind == "radial":
        params.update(_parse_radial_reference(r, initial, dim))
    if kind == "bump":
        params.update(_parse_bump_reference(r))
    return ReferenceSpec(kind, params)


REFERENCE_KINDS = ("stoker", "ritter", "lake_at_rest", "radial", "bump")


def _parse_radial_reference(r: dict, initial: fields.InitialState, dim: int) -> dict:
    """The cylindrical dam break's column, from initial.depth (type column) unless given here."""
    if dim != 2:
        _fail("reference", "radial compares along rays from the column's centre: it needs a 2D domain")
    col = initial.depth if isinstance(initial.depth, fields.Column) else None
    if col is None and not all(k in r for k in ("center", "radius", "inside", "outside")):
        _fail("reference", "radial needs initial.depth of type column (or center/radius/inside/outside here)")
    center = _vector(r["center"], "reference.center", 2) if "center" in r else np.asarray(col.center, dtype=float)
    out = {"center": [float(v) for v in center],
           "radius": _number(r, "radius", "reference", getattr(col, "radius", None), exclusive_minimum=0,
                             required=True),
           "inside": _number(r, "inside", "reference", getattr(col, "inside", None), exclusive_minimum=0,
                             required=True),
           "outside": _number(r, "outside", "reference", getattr(col, "outside", None), exclusive_minimum=0,
                              required=True),
           "r_max": _number(r, "r_max", "reference", None, exclusive_minimum=0),   # default: farthest corner
           "cells": _number(r, "cells", "reference", 4000, minimum=100, maximum=1_000_000, integer=True)}
    return out


def _parse_bump_reference(r: dict) -> dict:
    """Steady flow over the bump: a named flow of SPEC §5, or discharge (+ outflow depth) given here."""
    from .reference import BUMP_FLOWS
    flow = _choice(r, "flow", "reference", tuple(BUMP_FLOWS), None)
    base = dict(BUMP_FLOWS[flow]) if flow else {}
    if flow is None and "discharge" not in r:
        _fail("reference.discharge", f"is required for bump (or reference.flow: {' | '.join(BUMP_FLOWS)})")
    return {"flow": flow,
            "discharge": _number(r, "discharge", "reference", base.get("discharge"), exclusive_minimum=0),
            "downstream": _number(r, "downstream", "reference", base.get("downstream"), exclusive_minimum=0)}


# --------------------------------------------------------------------------- entry points
def load_yaml(path: Path) -> dict:
    """Read a case file into a mapping; unreadable or non-YAML files are CaseErrors."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise CaseError(f"{path}: no such case file") from None
    except OSError as err:
        raise CaseError(f"{path}: cannot read ({err.strerror})") from None
    except UnicodeDecodeError as err:
        raise CaseError(f"{path}: not a text file (byte {err.start} is not UTF-8)") from None
    try:
        data = _yaml(text)
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(err, "problem", None) or "invalid YAML"
        context, cmark = getattr(err, "context", None), getattr(err, "context_mark", None)
        if context and cmark is not None and mark is not None and cmark.line != mark.line:
            problem += f" ({context} opened at line {cmark.line + 1}, column {cmark.column + 1})"
        raise CaseError(_one_line(f"{path.name}: not valid YAML{where}: {problem}")) from None
    if not isinstance(data, dict):
        raise CaseError(f"{path.name}: a case file must be a YAML mapping, got {_kind(data)}")
    return data


def apply_overrides(data: dict, overrides: list[str]) -> dict:
    """Apply `--set key.sub=value` overrides; values are parsed as YAML (numbers, lists, text)."""
    data = _deep_copy(data)
    for item in overrides:
        if "=" not in item:
            raise CaseError(_one_line(f"--set {item}: expected KEY=VALUE (e.g. --set time.end=10)"))
        key, text = item.split("=", 1)
        key = key.strip()
        if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*", key):
            raise CaseError(_one_line(f"--set {item}: KEY must be a dotted path like particles.spacing"))
        try:
            value = _yaml(text) if text.strip() else None
        except yaml.YAMLError:
            raise CaseError(_one_line(f"--set {key}: value '{text}' is not valid YAML")) from None
        node = data
        parts = key.split(".")
        for k, part in enumerate(parts[:-1]):
            nxt = node.get(part)
            if nxt is None:
                nxt = node[part] = {}
            elif not isinstance(nxt, dict):
                raise CaseError(f"--set {key}: {'.'.join(parts[:k + 1])} is not a mapping")
            node = nxt
        last = parts[-1]
        # a key that selects one of exclusive alternatives replaces its siblings
        for group in (("spacing", "count"), ("cfl", "dt"), ("depth", "free_surface"),
                      ("interval", "polygon", "rectangle"), ("output_interval", "output_times")):
            if last in group:
                for other in group:
                    if other != last:
                        node.pop(other, None)
        node[last] = value
    return data


def _deep_copy(d):
    if isinstance(d, dict):
        return {k: _deep_copy(v) for k, v in d.items()}
    if isinstance(d, list):
        return [_deep_copy(v) for v in d]
    return d


def parse_case(data: dict, source_path: Path | None = None, method_override: str | None = None) -> Case:
    """Validate a case mapping; raise CaseError naming the first problem found."""
    if not isinstance(data, dict):
        raise CaseError(f"case must be a YAML mapping, got {_kind(data)}")
    _check_keys(data, "", _TOP_KEYS)
    name = data.get("name")
    if name is None:
        _fail("name", "is required")
    if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z0-9_.\-]+", name):
        _fail("name", f"must be a word of letters, digits, '_', '-' or '.', got {_kind(name)}")
    description = data.get("description", "")
    if not isinstance(description, str):
        _fail("description", f"must be text, got {_kind(description)}")
    method = method_override or _choice(data, "method", "", METHODS, required=True)
    if method not in METHODS:
        _fail("method", f"must be one of {', '.join(METHODS)}, got '{method}'")
    base_dir = source_path.parent if source_path is not None else None
    time = _parse_time(data)
    domain = _parse_domain(data)
    particles = _parse_particles(data, domain, method)
    lowered = method == "nvm" and domain.dim == 1
    if lowered:   # NVM is a 2D method: a line is solved as a narrow channel with slip walls
        domain, particles = _interval_as_channel(domain, particles)
    bed = _parse_field(data.get("bed", 0.0), "bed", base_dir, allow_raster=True) if data.get("bed") is not None \
        else fields.Constant(0.0)
    initial = _parse_initial(data, domain.dim, base_dir)
    phys = _mapping(data.get("physics", {}) or {}, "physics")
    _check_keys(phys, "physics", ("g", "manning"))
    g = _number(phys, "g", "physics", 9.81, exclusive_minimum=0)
    manning = _number(phys, "manning", "physics", 0.0, minimum=0, maximum=1.0)
    sph = _parse_sph(data)
    nvm = _parse_nvm(data)
    if "output" in data and data["output"] is not None:
        _check_keys(_mapping(data["output"], "output"), "output", ())
    reference = _parse_reference(data, initial, domain.dim)
    case = Case(name, description, method, time, domain, particles, bed, initial, g, manning, sph,
                reference, source_path, data, nvm=nvm)
    if lowered:
        case.warnings.append(f"method nvm: the interval is solved as a channel {CHANNEL_LANES} spacings "
                             f"({CHANNEL_LANES * particles.spacing:g} m) wide with slip walls (NVM is 2D)")
    _check_consistency(case)
    return case


CHANNEL_LANES = 4   # width, in spacings, of the channel a 1D case becomes for NVM


def _interval_as_channel(domain: Domain, particles: ParticleSpec) -> tuple[Domain, ParticleSpec]:
    """The interval [a, b] as the rectangle [a, b] x [0, CHANNEL_LANES spacings] on a square lattice
    (rows of nodes across it); edge 0 (x = a) and edge 1 (x = b) keep their kinds and settings."""
    a, b = domain.vertices[0, 0], domain.vertices[1, 0]
    width = CHANNEL_LANES * particles.spacing
    rectangle_edge = {0: 3, 1: 1}   # rectangle edges: 0 bottom, 1 x = b, 2 top, 3 x = a
    kinds = ["wall"] * 4
    for end, kind in enumerate(domain.edge_kinds):
        kinds[rectangle_edge[end]] = kind
    for edge in domain.open_edges:
        edge.index = rectangle_edge[edge.index]
    channel = Domain(2, np.array([[a, 0.0], [b, 0.0], [b, width], [a, width]]), kinds, domain.open_edges,
                     along_x_only=True)
    return channel, ParticleSpec(particles.spacing, "square", None, None)


def _check_consistency(case: Case) -> None:
    """Checks that need several sections at once."""
    lo, hi = case.domain.bounds
    probe = np.column_stack([np.linspace(lo[0], hi[0], 257), np.full(257, 0.5 * (lo[1] + hi[1]))])
    depth = case.initial.depth_at(probe, case.bed)
    key = "initial.depth" if case.initial.depth is not None else "initial.free_surface"
    if not np.all(np.isfinite(depth)):
        _fail(key, "gives non-finite depths")
    if np.all(depth <= 0):
        _fail(key, "leaves the whole domain dry (depth 0 everywhere along the centre line)")
    if case.particles.layout == "polar" and case.dim == 1:
        _fail("particles.layout", "polar needs a 2D domain")
    if case.dim == 1 and isinstance(case.initial.depth or case.initial.free_surface, (fields.Column, fields.Regions)):
        _fail(key, "column and regions need a 2D domain")
    if case.method == "nvm":
        limit = case.nvm.cfl_limit
        if case.time.cfl is not None and case.time.cfl > limit:
            _fail("time.cfl", f"NVM is stable for CFL <= {limit:g} (SPEC §4), got {case.time.cfl:g}; "
                  "raise nvm.cfl_limit to accept more")
        if limit > 0.5:
            case.warnings.append(f"nvm.cfl_limit = {limit:g} allows CFL above 0.5, beyond what the "
                                 "Lagrangian scheme is known to tolerate")
    if case.time.dt is not None and case.time.end / case.time.dt > case.time.max_steps:
        _fail("time.dt", f"needs {case.time.end / case.time.dt:.3g} steps, more than time.max_steps "
              f"({case.time.max_steps})")


def load_case(path: str | Path, overrides: list[str] | None = None, method: str | None = None) -> Case:
    path = Path(path)
    data = load_yaml(path)
    if overrides:
        data = apply_overrides(data, overrides)
    return parse_case(data, path, method)
