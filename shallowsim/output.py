"""Time-series output: VTU files with a PVD index, HDF5 files with an XDMF index, summary.json.

Every file is written under a temporary name and renamed into place, and the two
indexes are rewritten (atomically) after each step, so an interrupted run leaves
valid files for every step it finished. meshio writes the VTU; the PVD and XDMF
indexes are a few lines of XML. Unlike meshio's XDMF TimeSeriesWriter, which
stores the mesh once, each XDMF step carries its own geometry, as moving
particles need.
"""
from __future__ import annotations

import json
import os
import signal
import threading
import time
from contextlib import contextmanager
import re
from pathlib import Path
from xml.sax.saxutils import escape, quoteattr

import h5py
import meshio
import numpy as np


def _fsync(path: Path) -> None:
    """Flush a finished temporary file to disk before it is renamed into place."""
    with open(path, "rb+") as fh:
        os.fsync(fh.fileno())


@contextmanager
def deferred_interrupt():
    """Hold SIGINT until the block ends, then raise KeyboardInterrupt: files and indexes stay in step."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    received = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: received.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if received:
        raise KeyboardInterrupt


class RunLog:
    """run.log: what happened, one timestamped line per event, each flushed to disk as it is written."""

    def __init__(self, path: Path):
        self.path = Path(path)

    def write(self, line: str) -> None:
        with open(self.path, "a") as fh:
            fh.write(f"{time.strftime('%Y-%m-%d %H:%M:%S')}  {line}\n")
            fh.flush()
            os.fsync(fh.fileno())


def atomic_write_text(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w") as fh:
        fh.write(text)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def write_json(path: Path, data: dict) -> None:
    atomic_write_text(Path(path), json.dumps(data, indent=2, default=_json_default) + "\n")


def _json_default(obj):
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


_XDMF_TOPOLOGY = {"vertex": ("Polyvertex", 1), "triangle": ("Triangle", 3), "quad": ("Quadrilateral", 4)}


class SeriesWriter:
    """One time series, `<name>.pvd` + `<name>_NNNNN.vtu` and `<name>.xdmf` + `<name>_NNNNN.h5`.

    `write` takes points (N, 2 or 3), one block of cells as (meshio cell type,
    connectivity) with type vertex, triangle or quad, and dicts of point and cell data.
    """

    def __init__(self, directory: Path, name: str, formats=("vtu", "xdmf")):
        self.directory = Path(directory)
        self.name = name
        self.formats = tuple(formats)
        self.steps: list[tuple[float, str, str]] = []   # (time, vtu file, xdmf grid xml)
        self.directory.mkdir(parents=True, exist_ok=True)
        self._remove_stale()

    def _remove_stale(self) -> None:
        """Delete files of an earlier run of the same series so no index points at old data.

        Only this series' own names match (`<name>_NNNNN.vtu/.h5`, the two indexes, their
        `.tmp` leftovers and summary.json.tmp): another series in the same folder whose
        name starts with `<name>_` followed by a digit (e.g. `case` and `case_2d`) is left alone.
        """
        name = re.escape(self.name)
        own = re.compile(rf"(?:{name}_\d{{5,}}\.(?:vtu|h5)|{name}\.(?:pvd|xdmf))(?:\.tmp)?|summary\.json\.tmp")
        for path in self.directory.iterdir():
            if own.fullmatch(path.name) and path.is_file():
                path.unlink()

    @property
    def times(self) -> list[float]:
        """Output times written and indexed so far."""
        return [t for t, _, _ in self.steps]

    @property
    def pvd_path(self) -> Path:
        return self.directory / f"{self.name}.pvd"

    @property
    def xdmf_path(self) -> Path:
        return self.directory / f"{self.name}.xdmf"

    def write(self, time: float, points: np.ndarray, cells: tuple[str, np.ndarray], point_data: dict,
              cell_data: dict | None = None):
        index = len(self.steps)
        stem = f"{self.name}_{index:05d}"
        time = float(time)   # a numpy scalar's repr ("np.float64(1.0)") is no XDMF time value
        points = np.asarray(points, dtype=float)
        if points.shape[1] == 2:
            points = np.column_stack([points, np.zeros(len(points))])
        cell_data = cell_data or {}
        vtu_name = f"{stem}.vtu"
        if "vtu" in self.formats:
            mesh = meshio.Mesh(points, [meshio.CellBlock(cells[0], np.asarray(cells[1]))],
                               point_data=point_data,
                               cell_data={k: [np.asarray(v)] for k, v in cell_data.items()})
            tmp = self.directory / f"{vtu_name}.tmp"
            meshio.write(tmp, mesh, file_format="vtu")
            _fsync(tmp)
            os.replace(tmp, self.directory / vtu_name)
        grid_xml = ""
        if "xdmf" in self.formats:
            grid_xml = self._write_h5(stem, index, time, points, cells, point_data, cell_data)
        self.steps.append((float(time), vtu_name, grid_xml))
        self._write_indexes()

    def write_polygons(self, time: float, points: np.ndarray, sizes: np.ndarray, cell_data: dict) -> None:
        """One VTU of polygons (VTU series only): consecutive runs of `sizes[k]` points form polygon k.

        meshio keeps polygons of one vertex count per cell block, so the cells are grouped
        by size and the cell data follows the same grouping.
        """
        if "xdmf" in self.formats:
            raise ValueError("polygon series are written as VTU only")
        index = len(self.steps)
        vtu_name = f"{self.name}_{index:05d}.vtu"
        points = np.asarray(points, dtype=float)
        if points.shape[1] == 2:
            points = np.column_stack([points, np.zeros(len(points))])
        sizes = np.asarray(sizes)
        starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
        blocks, data = [], {k: [] for k in cell_data}
        for size in np.unique(sizes):
            sel = np.nonzero(sizes == size)[0]
            conn = starts[sel, None] + np.arange(size)[None, :]
            blocks.append(meshio.CellBlock("polygon" if size > 4 else ("triangle" if size == 3 else "quad"),
                                           conn))
            for k, v in cell_data.items():
                data[k].append(np.asarray(v)[sel])
        mesh = meshio.Mesh(points, blocks, cell_data=data)
        tmp = self.directory / f"{vtu_name}.tmp"
        meshio.write(tmp, mesh, file_format="vtu")
        _fsync(tmp)
        os.replace(tmp, self.directory / vtu_name)
        self.steps.append((float(time), vtu_name, ""))
        self._write_indexes()

    def _write_h5(self, stem, index, time, points, cells, point_data, cell_data) -> str:
        h5_name = f"{stem}.h5"
        tmp = self.directory / f"{h5_name}.tmp"
        n = len(points)
        cell_type, conn = cells
        conn = np.asarray(conn, dtype=np.int64).reshape(len(cells[1]), -1)
        with h5py.File(tmp, "w") as f:
            f.create_dataset("geometry", data=points)
            f.create_dataset("topology", data=conn)
            for key, val in point_data.items():
                f.create_dataset(f"point/{key}", data=_h5_array(val))
            for key, val in cell_data.items():
                f.create_dataset(f"cell/{key}", data=_h5_array(val))
        _fsync(tmp)
        os.replace(tmp, self.directory / h5_name)
        ncell = len(conn)
        xdmf_type, per = _XDMF_TOPOLOGY[cell_type]
        topo = (f'<Topology TopologyType="{xdmf_type}" NumberOfElements="{ncell}" NodesPerElement="{per}">'
                f'{_item(h5_name, "topology", (ncell, per), np.int64)}</Topology>')
        parts = [f'<Grid Name={quoteattr(stem)} GridType="Uniform">', f'<Time Value="{time!r}"/>', topo,
                 f'<Geometry GeometryType="XYZ">{_item(h5_name, "geometry", (n, 3), np.float64)}</Geometry>']
        for center, data, group in (("Node", point_data, "point"), ("Cell", cell_data, "cell")):
            for key, val in data.items():
                arr = _h5_array(val)
                kind = "Vector" if arr.ndim == 2 else "Scalar"
                parts.append(f'<Attribute Name={quoteattr(key)} AttributeType="{kind}" Center="{center}">'
                             f'{_item(h5_name, f"{group}/{key}", arr.shape, arr.dtype)}</Attribute>')
        parts.append("</Grid>")
        return "\n      ".join(parts)

    def _write_indexes(self) -> None:
        if "vtu" in self.formats:
            rows = "\n".join(f'    <DataSet timestep="{t!r}" group="" part="0" file={quoteattr(f)}/>'
                             for t, f, _ in self.steps)
            atomic_write_text(self.pvd_path, '<?xml version="1.0"?>\n'
                              '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">\n'
                              f"  <Collection>\n{rows}\n  </Collection>\n</VTKFile>\n")
        if "xdmf" in self.formats:
            grids = "\n".join(f"    {xml}" for _, _, xml in self.steps)
            atomic_write_text(self.xdmf_path, '<?xml version="1.0"?>\n'
                              '<Xdmf Version="3.0" xmlns:xi="http://www.w3.org/2001/XInclude">\n<Domain>\n'
                              '  <Grid Name="TimeSeries" GridType="Collection" CollectionType="Temporal">\n'
                              f"{grids}\n  </Grid>\n</Domain>\n</Xdmf>\n")


def _h5_array(val) -> np.ndarray:
    arr = np.asarray(val)
    if arr.dtype == np.bool_ or arr.dtype == np.int8:
        arr = arr.astype(np.int32)
    return arr


def _item(h5_name: str, dataset: str, shape, dtype) -> str:
    dtype = np.dtype(dtype)
    number = "Float" if dtype.kind == "f" else "Int"
    dims = " ".join(str(s) for s in shape)
    return (f'<DataItem Dimensions="{dims}" NumberType="{number}" Precision="{dtype.itemsize}" '
            f'Format="HDF">{escape(h5_name)}:/{escape(dataset)}</DataItem>')
