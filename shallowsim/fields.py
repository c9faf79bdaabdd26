"""Bathymetry and initial conditions as vectorised functions of position.

Every field is called with points of shape (N, 2) (y = 0 in 1D) and returns (N,).
The classes hold plain, already validated parameters; `case.py` builds them.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.interpolate import RegularGridInterpolator
from scipy.ndimage import distance_transform_edt

from .geometry import points_in_polygon


class Field:
    def __call__(self, points: np.ndarray) -> np.ndarray:  # pragma: no cover - interface
        raise NotImplementedError

    @property
    def is_constant(self) -> bool:
        return False


@dataclass
class Constant(Field):
    value: float

    def __call__(self, points):
        return np.full(len(points), float(self.value))

    @property
    def is_constant(self):
        return True


@dataclass
class Profile(Field):
    """Piecewise-linear function of x through (x, value) points, constant beyond the ends."""
    x: np.ndarray
    value: np.ndarray

    def __call__(self, points):
        return np.interp(points[:, 0], self.x, self.value)


@dataclass
class Bump(Field):
    """Parabolic bump: height * (1 - (d / half_width)^2) where d < half_width, else 0.

    d is |x - center| for a scalar center (the 1D bump of SPEC §5, by default
    z = 0.2 - 0.05 (x - 10)^2 on 8 <= x <= 12) or the distance to a 2D center.
    """
    center: np.ndarray
    height: float = 0.2
    half_width: float = 2.0

    def __call__(self, points):
        c = np.atleast_1d(self.center)
        if c.size == 1:
            d = np.abs(points[:, 0] - c[0])
        else:
            d = np.linalg.norm(points - c[None, :2], axis=1)
        return np.where(d < self.half_width, self.height * (1.0 - (d / self.half_width) ** 2), 0.0)


@dataclass
class Paraboloid(Field):
    """The basin z = -depth (1 - r^2 / radius^2), r from `center` (Thacker's, SPEC §6); in 1D r = |x - cx|."""
    center: np.ndarray
    depth: float
    radius: float

    def __call__(self, points):
        c = np.atleast_1d(np.asarray(self.center, dtype=float))
        r2 = (points[:, 0] - c[0]) ** 2 + ((points[:, 1] - c[1]) ** 2 if c.size > 1 else 0.0)
        return -self.depth * (1.0 - r2 / (self.radius * self.radius))


@dataclass
class Plane(Field):
    """A linear field: `value` at `point`, changing by `gradient` (per metre in x and y)."""
    point: np.ndarray
    value: float
    gradient: np.ndarray

    def __call__(self, points):
        return self.value + (points[:, :2] - np.asarray(self.point, dtype=float)[None, :]) @ np.asarray(self.gradient,
                                                                                                        dtype=float)


class Raster(Field):
    """Gridded values at pixel centres, bilinear in between (points beyond the outer centres take the
    edge's values: the grid covers its cells up to their outer edges). NODATA cells are NaN until
    `fill` replaces them."""

    def __init__(self, x: np.ndarray, y: np.ndarray, values: np.ndarray, crs: str | None = None,
                 name: str = "raster"):
        self.x, self.y, self.values = x, y, values
        self.crs = crs          # the coordinate reference system (WKT) of a GeoTIFF, None otherwise
        self.name = name
        self._interp = RegularGridInterpolator((y, x), values, method="linear", bounds_error=False)

    @property
    def cell(self) -> tuple[float, float]:
        return float(self.x[1] - self.x[0]), float(self.y[1] - self.y[0])

    @property
    def extent(self) -> tuple[np.ndarray, np.ndarray]:
        """(lower left, upper right) corners of the cells the grid covers."""
        half = 0.5 * np.array(self.cell)
        return np.array([self.x[0], self.y[0]]) - half, np.array([self.x[-1], self.y[-1]]) + half

    @property
    def nodata(self) -> np.ndarray:
        return ~np.isfinite(self.values)

    def filled(self, value: float | None) -> "Raster":
        """NODATA cells replaced by `value`, or by the nearest valid cell's value when None."""
        values = self.values.copy()
        missing = self.nodata
        if value is not None:
            values[missing] = value
        else:
            index = distance_transform_edt(missing, return_distances=False, return_indices=True)
            values = values[tuple(index)]
        return Raster(self.x, self.y, values, self.crs, self.name)

    def __call__(self, points):
        px = np.clip(points[:, 0], self.x[0], self.x[-1])
        py = np.clip(points[:, 1], self.y[0], self.y[-1])
        return self._interp(np.column_stack([py, px]))


def read_raster(path: Path) -> Raster:
    """Read a GeoTIFF (.tif, .tiff: rasterio, the `geo` extra), an ESRI ASCII grid (.asc) or a NumPy
    archive (.npz with arrays x, y, z[ny, nx]). NODATA cells are NaN.

    Raises ValueError with a one-line reason on malformed files.
    """
    path = Path(path)
    crs = None
    suffix = path.suffix.lower()
    if suffix in (".tif", ".tiff"):
        x, y, z, crs = _read_geotiff(path)
    elif suffix == ".npz":
        with np.load(path) as data:
            missing = [k for k in ("x", "y", "z") if k not in data]
            if missing:
                raise ValueError(f"missing array(s) {', '.join(missing)} (need x, y, z)")
            x, y, z = (np.asarray(data[k], dtype=float) for k in ("x", "y", "z"))
    elif suffix == ".asc":
        x, y, z = _read_esri_ascii(path)
    else:
        raise ValueError("raster files must be .tif (GeoTIFF), .asc (ESRI ASCII grid) or .npz (x, y, z)")
    if x.ndim != 1 or y.ndim != 1 or z.shape != (len(y), len(x)):
        raise ValueError(f"z must have shape (len(y), len(x)) = ({len(y)}, {len(x)}), got {z.shape}")
    if len(x) < 2 or len(y) < 2 or np.any(np.diff(x) <= 0) or np.any(np.diff(y) <= 0):
        raise ValueError("x and y must be increasing with at least two values each")
    if np.any(np.isinf(z)):
        raise ValueError("z contains infinite values")
    return Raster(x, y, z, crs, path.name)


def _read_esri_ascii(path: Path):
    header = {}
    with open(path) as fh:
        lines = fh.readlines()
    k = 0
    # header lines start with a key (letters and underscores: NODATA_value), data lines with a number
    while k < len(lines) and lines[k].split() and lines[k].split()[0].replace("_", "").isalpha():
        key, val = lines[k].split()[:2]
        header[key.lower()] = float(val)
        k += 1
    for key in ("ncols", "nrows", "cellsize"):
        if key not in header:
            raise ValueError(f"ESRI grid header lacks {key}")
    ncols, nrows, cs = int(header["ncols"]), int(header["nrows"]), header["cellsize"]
    grid = np.array(" ".join(lines[k:]).split(), dtype=float)
    if grid.size != ncols * nrows:
        raise ValueError(f"ESRI grid has {grid.size} values, header says {nrows} x {ncols}")
    grid = grid.reshape(nrows, ncols)[::-1]  # file rows run north to south
    if "xllcenter" in header:
        x0, y0 = header["xllcenter"], header["yllcenter"]
    else:
        x0, y0 = header.get("xllcorner", 0.0) + cs / 2, header.get("yllcorner", 0.0) + cs / 2
    nodata = header.get("nodata_value")
    if nodata is not None:
        grid[grid == nodata] = np.nan
    return x0 + cs * np.arange(ncols), y0 + cs * np.arange(nrows), grid


def _read_geotiff(path: Path):
    """Band 1 of a north-up GeoTIFF: pixel-centre coordinates, values (NODATA as NaN) and the CRS."""
    try:
        import rasterio   # optional (pip install 'shallowsim[geo]'): only for GeoTIFF files
    except ImportError:
        raise ValueError("reading GeoTIFF needs rasterio: pip install 'shallowsim[geo]'") from None
    with rasterio.open(path) as src:
        t = src.transform
        if t.b != 0 or t.d != 0:
            raise ValueError("the raster is rotated or sheared; warp it north-up first (gdalwarp)")
        z = src.read(1, masked=True).astype(float).filled(np.nan)
        crs = src.crs.to_wkt() if src.crs is not None else None
    x = t.c + t.a * (np.arange(z.shape[1]) + 0.5)
    y = t.f + t.e * (np.arange(z.shape[0]) + 0.5)
    if t.e < 0:   # rows run north to south: flip so y increases
        y, z = y[::-1], z[::-1]
    if t.a < 0:
        x, z = x[::-1], z[:, ::-1]
    return x, y, z, crs


@dataclass
class DamBreak(Field):
    """Two states separated by the line s = position, s = x · direction; optional linear ramp of width `ramp`."""
    position: float
    upstream: float
    downstream: float
    direction: np.ndarray
    ramp: float = 0.0

    def __call__(self, points):
        d = np.asarray(self.direction, dtype=float)
        s = points[:, :2] @ (d / np.linalg.norm(d)) - self.position
        if self.ramp > 0:
            w = np.clip(s / self.ramp + 0.5, 0.0, 1.0)
        else:
            w = (s > 0).astype(float)
        return self.upstream + (self.downstream - self.upstream) * w


@dataclass
class Column(Field):
    """Circular column: `inside` within `radius` of `center`, `outside` beyond; optional radial ramp."""
    center: np.ndarray
    radius: float
    inside: float
    outside: float
    ramp: float = 0.0

    def __call__(self, points):
        r = np.linalg.norm(points[:, :2] - np.asarray(self.center, dtype=float)[None, :], axis=1) - self.radius
        if self.ramp > 0:
            w = np.clip(r / self.ramp + 0.5, 0.0, 1.0)
        else:
            w = (r > 0).astype(float)
        return self.inside + (self.outside - self.inside) * w


@dataclass
class Regions(Field):
    """A default value, overridden inside each polygon in order (later regions win)."""
    default: float
    polygons: list
    values: list

    def __call__(self, points):
        out = np.full(len(points), float(self.default))
        pts = np.ascontiguousarray(points[:, :2], dtype=float)
        for poly, val in zip(self.polygons, self.values):
            out[points_in_polygon(pts, np.ascontiguousarray(poly, dtype=float))] = val
        return out


@dataclass
class InitialState:
    """Initial depth given directly or through the free surface (depth = max(eta - bed, 0))."""
    depth: Field | None
    free_surface: Field | None
    velocity: np.ndarray

    def depth_at(self, points: np.ndarray, bed: Field) -> np.ndarray:
        if self.depth is not None:   # clipped: a plane may fall below zero where the water ends
            return np.maximum(self.depth(points), 0.0)
        return np.maximum(self.free_surface(points) - bed(points), 0.0)
