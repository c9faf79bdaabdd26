"""Bathymetry and initial conditions as vectorised functions of position.

Every field is called with points of shape (N, 2) (y = 0 in 1D) and returns (N,).
The classes hold plain, already validated parameters; `case.py` builds them.
"""
from __future__ import annotations

import zipfile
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


MAX_RASTER_VALUES = 10 ** 8   # 0.8 GB as floats: a DEM beyond this is cut to the domain first


def _npz_arrays(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """x, y, z of a NumPy archive, their sizes checked from the headers before anything is read."""
    with open(path, "rb") as fh:
        magic = fh.read(4)
    if magic != b"PK\x03\x04":
        raise ValueError("not a NumPy .npz archive (it does not start as a zip file does)")
    try:
        archive = zipfile.ZipFile(path)
    except zipfile.BadZipFile as err:
        raise ValueError(f"not a NumPy .npz archive ({err})") from None
    with archive:
        names = {Path(n).stem: n for n in archive.namelist() if n.endswith(".npy")}
        missing = [k for k in ("x", "y", "z") if k not in names]
        if missing:
            raise ValueError(f"missing array(s) {', '.join(missing)} (need x, y, z)")
        arrays = []
        for key in ("x", "y", "z"):
            with archive.open(names[key]) as member:
                try:
                    version = np.lib.format.read_magic(member)
                    shape, _, dtype = _npy_header(member, version)
                except ValueError as err:
                    raise ValueError(f"array {key}: not a .npy array ({err})") from None
                if dtype.hasobject:
                    raise ValueError(f"array {key} holds Python objects, not numbers")
                if int(np.prod(shape, dtype=float)) > MAX_RASTER_VALUES:
                    raise ValueError(f"array {key} has {np.prod(shape, dtype=float):.3g} values; at most "
                                     f"{MAX_RASTER_VALUES:.0e}")
            with archive.open(names[key]) as member:
                arrays.append(np.asarray(np.lib.format.read_array(member, allow_pickle=False), dtype=float))
    return arrays[0], arrays[1], arrays[2]


def _npy_header(member, version):
    if version == (1, 0):
        return np.lib.format.read_array_header_1_0(member)
    if version == (2, 0):
        return np.lib.format.read_array_header_2_0(member)
    raise ValueError(f"unknown .npy version {version}")


def _esri_grid(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    header = {}
    with open(path) as fh:
        lines = fh.readlines()
    k = 0
    # header lines start with a key (letters and underscores: NODATA_value), data lines with a number
    while k < len(lines) and lines[k].split() and lines[k].split()[0].replace("_", "").isalpha():
        parts = lines[k].split()
        if len(parts) < 2:
            raise ValueError(f"ESRI grid header line {k + 1} has no value")
        try:
            header[parts[0].lower()] = float(parts[1])
        except ValueError:
            raise ValueError(f"ESRI grid header line {k + 1}: {parts[1][:20]!r} is not a number") from None
        k += 1
    for key in ("ncols", "nrows", "cellsize"):
        if key not in header:
            raise ValueError(f"ESRI grid header lacks {key}")
    for key, value in header.items():
        if not np.isfinite(value):
            raise ValueError(f"ESRI grid header: {key} is {value}")
    ncols, nrows, cs = header["ncols"], header["nrows"], header["cellsize"]
    if not (ncols >= 2 and nrows >= 2 and float(ncols).is_integer() and float(nrows).is_integer()):
        raise ValueError(f"ESRI grid header: ncols and nrows must be whole numbers >= 2, got {ncols:g} x {nrows:g}")
    if ncols * nrows > MAX_RASTER_VALUES:
        raise ValueError(f"ESRI grid of {ncols * nrows:.3g} values; at most {MAX_RASTER_VALUES:.0e}")
    if not cs > 0:
        raise ValueError(f"ESRI grid header: cellsize must be > 0, got {cs:g}")
    ncols, nrows = int(ncols), int(nrows)
    try:
        grid = np.array(" ".join(lines[k:]).split(), dtype=float)
    except ValueError as err:
        raise ValueError(f"ESRI grid values: {err}") from None
    if grid.size != ncols * nrows:
        raise ValueError(f"ESRI grid has {grid.size} values, header says {nrows} x {ncols}")
    grid = grid.reshape(nrows, ncols)[::-1]  # file rows run north to south
    if "xllcenter" in header:
        x0, y0 = header["xllcenter"], header.get("yllcenter", 0.0)
    else:
        x0, y0 = header.get("xllcorner", 0.0) + cs / 2, header.get("yllcorner", 0.0) + cs / 2
    nodata = header.get("nodata_value")
    if nodata is not None:
        grid[grid == nodata] = np.nan
    return x0 + cs * np.arange(ncols), y0 + cs * np.arange(nrows), grid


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
        x, y, z = _npz_arrays(path)
    elif suffix == ".asc":
        try:
            x, y, z = _esri_grid(path)
        except UnicodeDecodeError as err:
            raise ValueError(f"not a text file (byte {err.start} is not UTF-8)") from None
    else:
        raise ValueError("raster files must be .tif (GeoTIFF), .asc (ESRI ASCII grid) or .npz (x, y, z)")
    if x.ndim != 1 or y.ndim != 1 or z.shape != (len(y), len(x)):
        raise ValueError(f"z must have shape (len(y), len(x)) = ({len(y)}, {len(x)}), got {z.shape}")
    if len(x) < 2 or len(y) < 2 or np.any(np.diff(x) <= 0) or np.any(np.diff(y) <= 0):
        raise ValueError("x and y must be increasing with at least two values each")
    if np.any(np.isinf(z)) or not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        raise ValueError("x, y or z contains non-finite values (z may hold NaN for NODATA)")
    return Raster(x, y, z, crs, path.name)


def _read_geotiff(path: Path):
    """Band 1 of a north-up GeoTIFF: pixel-centre coordinates, values (NODATA as NaN) and the CRS."""
    try:
        import rasterio   # optional (pip install 'shallowsim[geo]'): only for GeoTIFF files
    except ImportError:
        raise ValueError("reading GeoTIFF needs rasterio: pip install 'shallowsim[geo]'") from None
    with rasterio.open(path) as src:
        t = src.transform
        if src.width * src.height > MAX_RASTER_VALUES:
            raise ValueError(f"a raster of {src.width * src.height:.3g} values; at most {MAX_RASTER_VALUES:.0e} "
                             "(cut it to the domain first: gdal_translate -projwin)")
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
