"""Real terrain (issue 15 item 5): GeoTIFF beds with their CRS, NODATA, extents; roughness by regions
and by raster."""
import math

import numpy as np
import pytest

rasterio = pytest.importorskip("rasterio")
from rasterio.transform import from_origin  # noqa: E402

import shallowsim  # noqa: E402
from shallowsim.errors import CaseError  # noqa: E402
from shallowsim.integrate import apply_friction  # noqa: E402
from shallowsim.state import ParticleState  # noqa: E402

CRS = "EPSG:32633"   # UTM 33N


def write_tif(path, values, west, north, cell, nodata=None):
    """A north-up single-band GeoTIFF; values[0] is the northern row."""
    with rasterio.open(path, "w", driver="GTiff", width=values.shape[1], height=values.shape[0], count=1,
                       dtype="float64", crs=CRS, transform=from_origin(west, north, cell, cell), nodata=nodata) as dst:
        dst.write(values, 1)
    return path


def plane_dem(tmp_path, nodata_at=None):
    """z = 0.01 x - 0.02 y over [-5, 105] x [-5, 45] m at 2 m pixels (centres from -4 to 104 and -4 to 44)."""
    x = -4.0 + 2.0 * np.arange(55)
    y = 44.0 - 2.0 * np.arange(25)          # north to south
    z = 0.01 * x[None, :] - 0.02 * y[:, None]
    if nodata_at is not None:
        z[nodata_at] = -9999.0
    return write_tif(tmp_path / "dem.tif", z, -5.0, 45.0, 2.0, nodata=-9999.0)


def box(bed, **changes):
    data = {"name": "dem_box", "method": "sph", "time": {"end": 1.0, "output_interval": 1.0},
            "domain": {"rectangle": {"x": [0, 100], "y": [0, 40]}}, "particles": {"spacing": 4.0},
            "bed": bed, "initial": {"free_surface": 2.0}, **changes}
    return data


def test_geotiff_bed_is_bilinear_on_pixel_centres_and_keeps_its_crs(tmp_path):
    dem = plane_dem(tmp_path)
    case = shallowsim.api.load_case(_write_case(tmp_path, box({"type": "raster", "file": str(dem)})))
    pts = np.array([[0.0, 0.0], [37.3, 11.9], [100.0, 40.0]])
    assert case.bed(pts) == pytest.approx(0.01 * pts[:, 0] - 0.02 * pts[:, 1], abs=1e-12)   # a plane is exact
    assert "32633" in case.bed.crs or "UTM zone 33N" in case.bed.crs
    result = shallowsim.run(case, out=tmp_path / "run")
    assert result.summary.completed and result.summary.settings["crs"] == case.bed.crs


def test_nodata_inside_the_domain_is_an_error_unless_filled(tmp_path):
    dem = plane_dem(tmp_path, nodata_at=(slice(10, 12), slice(20, 22)))   # cells around (38, 23)
    path = _write_case(tmp_path, box({"type": "raster", "file": str(dem)}))
    with pytest.raises(CaseError, match=r"^bed.file: dem.tif has NODATA where the domain reads it \(4 cells, "
                                        r"the first at \(36, 22\)\); set bed.nodata: nearest"):
        shallowsim.load_case(path)
    near = shallowsim.load_case(path, {"bed.nodata": "nearest"})
    assert np.all(np.isfinite(near.bed.values)) and near.bed(np.array([[37.0, 23.0]]))[0] == pytest.approx(
        0.01 * 37 - 0.02 * 23, abs=0.05)
    flat = shallowsim.load_case(path, {"bed.nodata": 5.0})
    assert flat.bed(np.array([[38.0, 22.0]]))[0] == pytest.approx(5.0)
    # NODATA outside the domain (the corner pixel beyond x = 100) is not read: accepted as is
    corner = plane_dem(tmp_path, nodata_at=(0, 54))
    assert shallowsim.load_case(_write_case(tmp_path, box({"type": "raster", "file": str(corner)})))


def test_domain_beyond_the_raster_is_an_error(tmp_path):
    dem = plane_dem(tmp_path)
    data = box({"type": "raster", "file": str(dem)}, domain={"rectangle": {"x": [0, 120], "y": [0, 40]}})
    with pytest.raises(CaseError, match=r"^bed.file: the domain reaches \(120, 0\), outside dem.tif's extent "
                                        r"\[-5, 105\] x \[-5, 45\]$"):
        shallowsim.load_case(_write_case(tmp_path, data))


def test_envelopes_go_back_to_geotiff_in_the_beds_crs(tmp_path):
    dem = plane_dem(tmp_path)
    data = box({"type": "raster", "file": str(dem)}, envelopes={"spacing": 10})
    result = shallowsim.run(shallowsim.load_case(_write_case(tmp_path, data)), out=tmp_path / "run")
    with rasterio.open(tmp_path / "run" / "envelopes.tif") as src:
        assert src.crs.to_epsg() == 32633 and src.count == 3 and (src.width, src.height) == (10, 4)
        assert src.descriptions == ("max_depth", "max_speed", "arrival_time")
        depth = src.read(1)
        west, north = src.transform.c, src.transform.f
    assert (west, north) == (0.0, 40.0)
    # the lake at rest: the largest depth in each cell is about 2 - z at its centre (north row first)
    xc, yc = 5.0 + 10.0 * np.arange(10), 35.0 - 10.0 * np.arange(4)
    assert depth == pytest.approx(2.0 - (0.01 * xc[None, :] - 0.02 * yc[:, None]), abs=0.15)
    assert result.summary.completed


def test_roughness_by_regions_and_by_raster(tmp_path):
    """Manning's n from land-use regions and from a raster, read at each particle: a uniform flow decays
    by the exact friction law with each particle's own n (the implicit update is exact for frozen depth)."""
    regions = {"type": "regions", "default": 0.03, "regions": [{"polygon": [[0, 0], [50, 0], [50, 40], [0, 40]],
                                                                "value": 0.06}]}
    x = -4.0 + 2.0 * np.arange(55)
    n_grid = np.tile(np.where(x < 50, 0.02, 0.05), (25, 1))
    raster = {"type": "raster", "file": str(write_tif(tmp_path / "n.tif", n_grid, -5.0, 45.0, 2.0))}
    for roughness, n_left, n_right in ((regions, 0.06, 0.03), (raster, 0.02, 0.05)):
        case = shallowsim.load_case(_write_case(tmp_path, box(0.0, physics={"manning": roughness})))
        pos = np.array([[20.0, 20.0], [80.0, 20.0]])
        state = ParticleState(2, pos, np.array([[1.0, 0.0], [1.0, 0.0]]), np.ones(2), np.ones(2), np.zeros(2),
                              np.arange(2))
        apply_friction(state, 10.0, case.manning, 9.81)
        expected = [1.0 / (1.0 + 9.81 * n * n * 10.0) for n in (n_left, n_right)]
        assert state.velocity[:, 0] == pytest.approx(expected, rel=1e-12)
    with pytest.raises(CaseError, match=r"^physics.manning: Manning's n must be <= 1, got 2$"):
        shallowsim.load_case(_write_case(tmp_path, box(0.0, physics={"manning": {**regions, "default": 2.0}})))


def _write_case(tmp_path, data):
    import yaml
    path = tmp_path / "case.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_esri_ascii_nodata_is_read_as_missing(tmp_path):
    text = ("ncols 4\nnrows 3\nxllcorner 0\nyllcorner 0\ncellsize 50\nNODATA_value -9999\n"
            "1 2 3 4\n5 -9999 7 8\n9 10 11 12\n")
    (tmp_path / "bed.asc").write_text(text)
    domain = {"rectangle": {"x": [0, 190], "y": [0, 140]}}
    with pytest.raises(CaseError, match="has NODATA where the domain reads it"):
        shallowsim.load_case(_write_case(tmp_path, box({"type": "raster", "file": "bed.asc"}, domain=domain,
                                                       initial={"free_surface": 20.0})))
    case = shallowsim.load_case(_write_case(tmp_path, box({"type": "raster", "file": "bed.asc", "nodata": "nearest"},
                                                          domain=domain, initial={"free_surface": 20.0})))
    assert math.isfinite(case.bed(np.array([[75.0, 75.0]]))[0])
