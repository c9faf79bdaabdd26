"""Checkpoints: the whole state of a run in one file, to continue it later (`shallowsim resume`).

A checkpoint holds the particles, the method object (its triangulation, mass cells, buffers and
caches as they are), what the time loop carries between steps, the probes' recorder, the series
already written and the run monitor's record. It is a pickle, written under a temporary name and
renamed, in `RUN_DIR/checkpoints/`; the last two are kept, so a run killed while writing one
still has the one before.

Reading is restricted: only classes of shallowsim, numpy and scipy (and a few plain standard
types) are looked up, and the only callables a file may invoke are numpy's array and dtype
rebuilders and those standard types. Objects of our own classes are rebuilt without running
their constructors, so a crafted file cannot run code or write files.
"""
from __future__ import annotations

import collections
import io
import pathlib
import pickle
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import ResultsError
from .output import atomic_write_bytes

FORMAT = 1
FOLDER = "checkpoints"
KEEP = 2
_NAME = re.compile(r"checkpoint_(\d{9})\.pickle")


@dataclass
class Checkpoint:
    """One run's state between two steps."""
    version: str                 # the shallowsim that wrote it
    case_name: str
    method: str
    time: float
    step: int
    state: object                # ParticleState
    solver: object               # the Method object
    carry: object                # integrate.LoopCarry
    recorder: object | None      # probes.Recorder
    series: dict                 # name -> the steps a SeriesWriter has indexed
    monitor: dict                # RunMonitor.carried()
    initial_volume: float
    history: list = field(default_factory=list)   # errors at the outputs so far (measured references)
    format: int = FORMAT


def checkpoint_path(run_dir: Path, step: int) -> Path:
    return Path(run_dir) / FOLDER / f"checkpoint_{step:09d}.pickle"


def write_checkpoint(run_dir: Path, checkpoint: Checkpoint) -> Path:
    """Write `checkpoint` whole (temporary file, fsync, rename), then drop all but the last KEEP."""
    (Path(run_dir) / FOLDER).mkdir(exist_ok=True)
    path = checkpoint_path(run_dir, checkpoint.step)
    atomic_write_bytes(path, pickle.dumps(checkpoint, protocol=4))
    for old in list_checkpoints(run_dir)[:-KEEP]:
        old.unlink(missing_ok=True)
    return path


def list_checkpoints(run_dir: Path) -> list[Path]:
    """The run's checkpoint files, oldest first."""
    folder = Path(run_dir) / FOLDER
    if not folder.is_dir():
        return []
    return sorted(p for p in folder.iterdir() if _NAME.fullmatch(p.name) and p.is_file())


def latest_checkpoint(run_dir: Path) -> Checkpoint:
    """The newest checkpoint of a run folder that reads whole (a damaged newest falls back to the one
    before). Raises ResultsError saying why there is none."""
    paths = list_checkpoints(run_dir)
    if not paths:
        raise ResultsError(f"{run_dir}: no checkpoint (run with time.checkpoint_interval to write them)")
    problems = []
    for path in reversed(paths):
        try:
            return read_checkpoint(path)
        except ResultsError as err:
            problems.append(str(err))
    raise ResultsError("; ".join(problems))


# --------------------------------------------------------------------------- restricted reading
_STANDARD = {("pathlib", "PosixPath"), ("pathlib", "WindowsPath"), ("pathlib", "PurePosixPath"),
             ("collections", "deque"), ("collections", "OrderedDict"), ("builtins", "set"),
             ("builtins", "frozenset"), ("builtins", "complex"), ("builtins", "slice"), ("builtins", "range")}
_ROOTS = ("shallowsim", "numpy", "scipy")
# the only callables a checkpoint may call with arguments of its choosing
_REBUILDERS = {np.dtype, pathlib.PosixPath, pathlib.WindowsPath, pathlib.PurePosixPath, collections.deque,
               collections.OrderedDict, set, frozenset, complex, slice, range}
for _module in ("numpy._core.multiarray", "numpy.core.multiarray"):
    try:
        _REBUILDERS.update({getattr(__import__(_module, fromlist=["_reconstruct"]), "_reconstruct"),
                            getattr(__import__(_module, fromlist=["scalar"]), "scalar")})
    except (ImportError, AttributeError):
        pass


class _RestrictedUnpickler(pickle._Unpickler):
    """The pure-Python unpickler with its REDUCE opcode limited to _REBUILDERS (objects of other
    classes are made with __new__ and their saved attributes, as pickle does for plain classes)."""
    dispatch = dict(pickle._Unpickler.dispatch)

    def find_class(self, module, name):
        allowed = (module, name) in _STANDARD or module.split(".")[0] in _ROOTS
        if not allowed:
            raise pickle.UnpicklingError(f"a checkpoint may not refer to {module}.{name}")
        obj = super().find_class(module, name)
        if not isinstance(obj, type) and obj not in _REBUILDERS:
            raise pickle.UnpicklingError(f"a checkpoint may not call {module}.{name}")
        return obj

    def load_reduce(self):
        args = self.stack.pop()
        func = self.stack[-1]
        if func not in _REBUILDERS:
            raise pickle.UnpicklingError(f"a checkpoint may not call {getattr(func, '__qualname__', func)}")
        self.stack[-1] = func(*args)

    dispatch[pickle.REDUCE[0]] = load_reduce


def read_checkpoint(path: Path) -> Checkpoint:
    """Read one checkpoint file; ResultsError with a one-line reason when it is not one we wrote."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as err:
        raise ResultsError(f"{path}: {err.strerror or err}") from None
    try:
        checkpoint = _RestrictedUnpickler(io.BytesIO(data)).load()
    except (pickle.UnpicklingError, EOFError, ValueError, TypeError, AttributeError, ImportError,
            IndexError, KeyError) as err:
        raise ResultsError(f"{path.name}: not a readable checkpoint ({' '.join(str(err).split())[:200]})") from None
    if not isinstance(checkpoint, Checkpoint) or getattr(checkpoint, "format", None) != FORMAT:
        raise ResultsError(f"{path.name}: not a checkpoint of this shallowsim (format {FORMAT})")
    return checkpoint
