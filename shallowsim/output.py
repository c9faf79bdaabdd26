"""Time-series output: VTU files with a PVD index, HDF5 files with an XDMF index, summary.json.

Every file is written under a temporary name and renamed into place, and the two
indexes are rewritten (atomically) after each step, so an interrupted run leaves
valid files for every step it finished; a write that fails (OutputError) leaves the
indexes listing exactly the files that exist and are whole. meshio writes the VTU; the PVD and XDMF
indexes are a few lines of XML. Unlike meshio's XDMF TimeSeriesWriter, which
stores the mesh once, each XDMF step carries its own geometry, as moving
particles need.
"""
from __future__ import annotations

import json
import os
import time
import re
import threading
from pathlib import Path
from xml.sax.saxutils import escape, quoteattr

import h5py
import meshio
import numpy as np

from .errors import OutputError, error_cause


def _discard(*paths: Path) -> None:
    """Remove temporary files of a write that failed (best effort: the folder may be gone)."""
    for path in paths:
        try:
            Path(path).unlink()
        except OSError:
            pass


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
    """Write `text` under a temporary name, flush it to disk and rename it into place."""
    atomic_write_bytes(path, text.encode())


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write `data` under a temporary name, flush it to disk and rename it into place."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        _discard(tmp)
        raise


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

    A step is written whole or not at all: its data files and the new indexes are written under
    temporary names first, then renamed. Any failure (disk full, file-size limit, an HDF5 error,
    the folder removed or replaced, indexed files deleted) raises OutputError naming the file and
    the cause; the indexes then list exactly the files that exist and are whole.

    With `background=True` the last part of a `write` (flushing its files to disk, the indexes, the
    renames) runs in a thread while the caller goes on computing: fsync waits on the disk, about
    half of a write. `finish()` waits for it and raises its OutputError; the next write, `steps` and
    `times` call it first. A process killed before then leaves that step under temporary names only.
    """

    def __init__(self, directory: Path, name: str, formats=("vtu", "xdmf"), steps: list | None = None,
                 background: bool = False):
        """A new series (earlier files of the name are removed), or with `steps` (those a checkpoint
        recorded) the continuation of one: its later steps' files go, its indexes list `steps`."""
        self.directory = Path(directory)
        self.name = name
        self.formats = tuple(formats)
        self._steps: list[tuple[float, str, str]] = [tuple(s) for s in steps or []]   # (time, vtu, xdmf xml)
        self.background = background
        self._committing: threading.Thread | None = None   # the last write's commit, if still running
        self._commit_error: BaseException | None = None
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
            kept = {f for step in self._steps for f in self._files_of(step)}
            if self._steps:   # the indexes are replaced whole below, never missing in between
                kept |= {self.pvd_path.name, self.xdmf_path.name}
            self._remove_stale(keep=kept)
            info = os.stat(self.directory)
        except OSError as err:
            raise OutputError(f"{self.directory}: {error_cause(err)}") from None
        self.identity = (info.st_dev, info.st_ino)   # a folder removed and made again is not ours
        self.folder_lost = False                     # removed or replaced: nothing more is written there
        if self._steps:
            self._check_folder()       # every step it continues from must still be there
            try:
                self._replace_indexes()
            except OSError as err:
                raise OutputError(f"writing the indexes of {self.name} in {self.directory} failed: "
                                  f"{error_cause(err)}") from None

    def _remove_stale(self, keep: set = frozenset()) -> None:
        """Delete files of an earlier run of the same series so no index points at old data.

        Only this series' own names match (`<name>_NNNNN.vtu/.h5`, the two indexes, their
        `.tmp` leftovers and summary.json.tmp): another series in the same folder whose
        name starts with `<name>_` followed by a digit (e.g. `case` and `case_2d`) is left alone.
        """
        name = re.escape(self.name)
        own = re.compile(rf"(?:{name}_\d{{5,}}\.(?:vtu|h5)|{name}\.(?:pvd|xdmf))(?:\.tmp)?|summary\.json\.tmp")
        for path in self.directory.iterdir():
            if own.fullmatch(path.name) and path.is_file() and path.name not in keep:
                path.unlink()

    @property
    def steps(self) -> list[tuple[float, str, str]]:
        """(time, VTU name, XDMF grid) of every step written and indexed so far."""
        self.finish()
        return self._steps

    @property
    def times(self) -> list[float]:
        """Output times written and indexed so far."""
        return [t for t, _, _ in self.steps]

    def finish(self) -> None:
        """Wait for the last write's commit; raise its OutputError (once)."""
        if self._committing is not None:
            self._committing.join()
            self._committing = None
        error, self._commit_error = self._commit_error, None
        if isinstance(error, OutputError):   # said again now: the folder may have been mid-removal then
            raise OutputError(self._folder_problem() or str(error)) from None
        if error is not None:
            raise error

    @property
    def pvd_path(self) -> Path:
        return self.directory / f"{self.name}.pvd"

    @property
    def xdmf_path(self) -> Path:
        return self.directory / f"{self.name}.xdmf"

    # ------------------------------------------------------------------ the folder still ours
    def _check_folder(self) -> None:
        """The folder must still be the one the series started in, with every indexed file in it."""
        problem = self._folder_problem()
        if problem:
            raise OutputError(problem)
        try:
            present = {entry.name for entry in os.scandir(self.directory)}
        except OSError as err:
            raise OutputError(f"the output folder {self.directory}: {error_cause(err)}") from None
        missing = [step for step in self._steps if not self._files_of(step) <= present]
        if missing:
            names = sorted(self._files_of(missing[0]) - present)
            self._steps = [step for step in self._steps if self._files_of(step) <= present]
            try:   # what is left indexed must exist
                self._replace_indexes()
            except OSError:
                pass
            more = f" (and {len(missing) - 1} more step{'s' if len(missing) > 2 else ''})" if len(missing) > 1 else ""
            raise OutputError(f"{names[0]}{more} in {self.directory} was deleted during the run")

    def _files_of(self, step) -> set:
        _, vtu_name, grid_xml = step
        files = {vtu_name} if "vtu" in self.formats else set()
        if grid_xml:
            files.add(vtu_name[:-len(".vtu")] + ".h5")
        return files

    # ------------------------------------------------------------------ writing
    def write(self, time: float, points: np.ndarray, cells: tuple[str, np.ndarray], point_data: dict,
              cell_data: dict | None = None):
        self.finish()
        self._check_folder()
        index = len(self._steps)
        stem = f"{self.name}_{index:05d}"
        time = float(time)   # a numpy scalar's repr ("np.float64(1.0)") is no XDMF time value
        points = np.asarray(points, dtype=float)
        if points.shape[1] == 2:
            points = np.column_stack([points, np.zeros(len(points))])
        cell_data = cell_data or {}
        vtu_name = f"{stem}.vtu"
        staged = []   # (temporary, final) pairs, renamed together once all are written
        try:
            if "vtu" in self.formats:
                mesh = meshio.Mesh(points, [meshio.CellBlock(cells[0], np.asarray(cells[1]))],
                                   point_data=point_data,
                                   cell_data={k: [np.asarray(v)] for k, v in cell_data.items()})
                staged.append(self._stage_vtu(vtu_name, mesh))
            grid_xml = ""
            if "xdmf" in self.formats:
                grid_xml, pair = self._stage_h5(stem, index, time, points, cells, point_data, cell_data)
                staged.append(pair)
            self._commit(staged, (time, vtu_name, grid_xml))
        except BaseException:
            _discard(*(tmp for tmp, _ in staged))
            raise

    def write_polygons(self, time: float, points: np.ndarray, sizes: np.ndarray, cell_data: dict) -> None:
        """One VTU of polygons (VTU series only): consecutive runs of `sizes[k]` points form polygon k.

        meshio keeps polygons of one vertex count per cell block, so the cells are grouped
        by size and the cell data follows the same grouping.
        """
        if "xdmf" in self.formats:
            raise ValueError("polygon series are written as VTU only")
        self.finish()
        self._check_folder()
        index = len(self._steps)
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
        staged = []
        try:
            staged.append(self._stage_vtu(vtu_name, meshio.Mesh(points, blocks, cell_data=data)))
            self._commit(staged, (float(time), vtu_name, ""))
        except BaseException:
            _discard(*(tmp for tmp, _ in staged))
            raise

    def _stage_vtu(self, vtu_name: str, mesh) -> tuple[Path, Path]:
        tmp = self.directory / f"{vtu_name}.tmp"
        try:
            # uncompressed binary: zlib took 90 % of a write (10k nodes: 0.76 s of 0.88 s) for files 2.6-3.4x smaller
            meshio.write(tmp, mesh, file_format="vtu", compression=None)
        except (OSError, ValueError) as err:
            _discard(tmp)
            raise OutputError(self._folder_problem() or f"writing {vtu_name} in {self.directory} failed: "
                              f"{error_cause(err)}") from None
        except BaseException:
            _discard(tmp)
            raise
        return tmp, self.directory / vtu_name

    def _commit(self, staged: list, step) -> None:
        """Commit the staged files (`_commit_now`), in the background if so made.

        The commit works through a descriptor of the folder opened now, while it is known to be
        ours: a folder removed and made again meanwhile gets nothing (the renames fail instead)."""
        try:
            folder = os.open(self.directory, os.O_RDONLY)
            info = os.fstat(folder)
        except OSError as err:
            raise OutputError(self._folder_problem() or f"the output folder {self.directory}: "
                              f"{error_cause(err)}") from None
        if (info.st_dev, info.st_ino) != self.identity:
            os.close(folder)
            self.folder_lost = True
            raise OutputError(f"the output folder {self.directory} was replaced during the run")
        if not self.background:
            self._commit_now(folder, staged, step)
            return

        def commit():
            try:
                self._commit_now(folder, staged, step)
            except BaseException as err:   # raised by finish(), in the caller's thread
                self._commit_error = err
        self._committing = threading.Thread(target=commit, name=f"commit {self.name}", daemon=True)
        self._committing.start()

    def _commit_now(self, folder: int, staged: list, step) -> None:
        """The staged files flushed to disk, the new indexes under temporary names, then every file
        renamed into place, data first; all in the folder `folder` (a descriptor, closed here)."""
        steps = self._steps + [step]
        made = [(tmp.name, final.name) for tmp, final in staged]
        what = "writing"
        try:
            for tmp, final in made:
                what = f"writing {final}"
                fd = os.open(tmp, os.O_RDWR, dir_fd=folder)
                try:
                    os.fsync(fd)
                finally:
                    os.close(fd)
            what = f"writing the indexes of {self.name}"
            for path, text in self._index_texts(steps):
                made.append((path.name + ".tmp", path.name))
                fd = os.open(made[-1][0], os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o666, dir_fd=folder)
                with open(fd, "w") as fh:
                    fh.write(text)
                    fh.flush()
                    os.fsync(fh.fileno())
            for tmp, final in made:
                what = f"writing {final}"
                os.replace(tmp, final, src_dir_fd=folder, dst_dir_fd=folder)
        except BaseException as err:
            for tmp, _ in made:
                try:
                    os.unlink(tmp, dir_fd=folder)
                except OSError:
                    pass
            if isinstance(err, OSError):
                raise OutputError(self._folder_problem() or f"{what} in {self.directory} failed: "
                                  f"{error_cause(err)}") from None
            raise
        finally:
            os.close(folder)
        self._steps = steps

    def _folder_problem(self) -> str | None:
        """What is wrong with the output folder (removed, replaced, unreadable), or None."""
        try:
            info = os.stat(self.directory)
        except FileNotFoundError:
            self.folder_lost = True
            return f"the output folder {self.directory} was removed during the run"
        except OSError as err:
            return f"the output folder {self.directory}: {error_cause(err)}"
        if (info.st_dev, info.st_ino) != self.identity:
            self.folder_lost = True
            return f"the output folder {self.directory} was replaced during the run"
        return None

    def _stage_h5(self, stem, index, time, points, cells, point_data, cell_data) -> tuple[str, tuple[Path, Path]]:
        h5_name = f"{stem}.h5"
        tmp = self.directory / f"{h5_name}.tmp"
        n = len(points)
        cell_type, conn = cells
        conn = np.asarray(conn, dtype=np.int64).reshape(len(cells[1]), -1)
        try:
            with h5py.File(tmp, "w") as f:
                f.create_dataset("geometry", data=points)
                f.create_dataset("topology", data=conn)
                for key, val in point_data.items():
                    f.create_dataset(f"point/{key}", data=_h5_array(val))
                for key, val in cell_data.items():
                    f.create_dataset(f"cell/{key}", data=_h5_array(val))
        except (OSError, RuntimeError, ValueError) as err:   # h5py reports a failed write as RuntimeError too
            _discard(tmp)
            raise OutputError(self._folder_problem() or f"writing {h5_name} in {self.directory} failed: "
                              f"{error_cause(err)}") from None
        except BaseException:
            _discard(tmp)
            raise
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
        return "\n      ".join(parts), (tmp, self.directory / h5_name)

    def _index_texts(self, steps) -> list[tuple[Path, str]]:
        out = []
        if "vtu" in self.formats:
            rows = "\n".join(f'    <DataSet timestep="{t!r}" group="" part="0" file={quoteattr(f)}/>'
                             for t, f, _ in steps)
            out.append((self.pvd_path, '<?xml version="1.0"?>\n'
                        '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">\n'
                        f"  <Collection>\n{rows}\n  </Collection>\n</VTKFile>\n"))
        if "xdmf" in self.formats:
            grids = "\n".join(f"    {xml}" for _, _, xml in steps)
            out.append((self.xdmf_path, '<?xml version="1.0"?>\n'
                        '<Xdmf Version="3.0" xmlns:xi="http://www.w3.org/2001/XInclude">\n<Domain>\n'
                        '  <Grid Name="TimeSeries" GridType="Collection" CollectionType="Temporal">\n'
                        f"{grids}\n  </Grid>\n</Domain>\n</Xdmf>\n"))
        return out

    def _replace_indexes(self) -> None:
        for path, text in self._index_texts(self._steps):
            atomic_write_text(path, text)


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
