"""From a validated case to a finished run: seed, build the method, loop, write outputs and summary."""
from __future__ import annotations

import math
import os
import platform
import time as _time
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path

import numba
import numpy as np

from . import __version__
from .analysis import reference_errors
from .case import Case, probe_points
from .errors import OutputError
from .integrate import LoopResult, run_loop
from .interrupts import stop_on_signals
from .machine import process_identity
from .method import Method, method_spec
from .monitor import InitialBounds, RunMonitor
from .output import SeriesWriter, write_json
from .rundir import describe_owner, lock_folder
from .state import ParticleState
from .summary import RunSummary


@dataclass
class Prepared:
    case: Case
    state: ParticleState
    method: Method


def prepare(case: Case) -> Prepared:
    """Build the case's method, seed the particles and initialise the method, without running."""
    method = method_spec(case.method).build(case)
    state = method.seed(case)
    method.initialise(state)
    return Prepared(case, state, method)


def first_dt(prepared: Prepared) -> float:
    t = prepared.case.time
    return t.dt if t.dt is not None else prepared.method.stable_dt(prepared.state, t.cfl)


def initial_bounds(case: Case, state: ParticleState) -> InitialBounds:
    """What the initial state allows: no wave or flow runs faster than |u|max + 2 sqrt(g (eta_max - z_min))
    (the deepest column released onto the lowest bed of the domain), plus the speed an inflow brings;
    open edges raise eta_max to the depth they impose or bring."""
    beds = case.bed(probe_points(case))
    z_min = float(min(np.min(beds), np.min(state.bed)))
    z_max = float(max(np.max(beds), np.max(state.bed)))
    eta_max = float(np.max(state.depth + state.bed))
    speed = float(np.max(np.linalg.norm(state.velocity, axis=1))) if state.n else 0.0
    inflow_speed = 0.0
    for edge in case.domain.open_edges:
        q = float(np.max(edge.hydrograph[:, 1])) if edge.hydrograph is not None else float(edge.discharge or 0.0)
        depth = edge.depth
        if edge.kind == "inflow" and q > 0:
            if depth is None:   # subcritical inflow: at most the critical speed (g q)^(1/3)
                depth = (q * q / case.g) ** (1.0 / 3.0)
            inflow_speed = max(inflow_speed, q / depth)
        if depth is not None:
            eta_max = max(eta_max, z_max + depth)
    signal = speed + inflow_speed + 2.0 * math.sqrt(case.g * max(eta_max - z_min, 0.0))
    return InitialBounds(signal, z_min, closed=not case.domain.open_edges)


class _Outputs:
    """The run's time series in a folder: particles (VTU/PVD and XDMF/HDF5) and the method's cells."""

    def __init__(self, out_dir: Path, case: Case, method: Method):
        self.method = method
        self.particles = SeriesWriter(out_dir, case.name)
        self.cells = SeriesWriter(out_dir, f"{case.name}_cells", formats=("vtu",)) if method.writes_cells else None

    def __call__(self, state: ParticleState) -> None:
        self.particles.write(state.time, state.position,
                             ("vertex", np.arange(state.n, dtype=np.int64).reshape(-1, 1)), state.point_fields())
        if self.cells is not None:
            points, sizes, data = self.method.cell_output(state)
            self.cells.write_polygons(state.time, points, sizes, data)

    @property
    def times(self) -> list[float]:
        return self.particles.times

    @property
    def folder_lost(self) -> bool:
        return self.particles.folder_lost or (self.cells is not None and self.cells.folder_lost)


def run(prepared: Prepared, out_dir: Path | None = None, on_progress=None, on_warning=None) -> RunSummary:
    """Run to the end time; with `out_dir`, write the time series and summary.json there (without,
    nothing is written). Returns the summary.

    Stop signals (SIGINT, SIGTERM, SIGHUP) end the run after the step in progress (status
    interrupted); with `out_dir` the folder is locked for the run (FolderBusy, a CaseError, when
    another live run holds it). `on_warning(message)` hears what the run monitor says."""
    case, state, method = prepared.case, prepared.state, prepared.method
    initial_volume = state.total_volume
    started = _time.time()
    identity = process_identity()
    warnings: list[str] = []

    def warn(message: str) -> None:
        warnings.append(message)
        if on_warning is not None:
            on_warning(message)

    monitor = RunMonitor(case.checks, initial_bounds(case, state), case.g, on_warning=warn)

    def summary(result: LoopResult | None, status: str, message: str = "") -> RunSummary:
        final_volume = state.total_volume
        wall = result.wall_seconds if result else 0.0
        flow = method.open_flow()
        return RunSummary(
            case=case.name, description=case.description, method=case.method, status=status, message=message,
            particles=int(state.n), steps=int(state.step), end_time=float(state.time),
            requested_end_time=case.time.end, wall_seconds=wall,
            startup_seconds=result.startup_seconds if result else 0.0,
            particle_steps_per_second=(result.particle_steps / wall) if result and wall > 0 else None,
            initial_volume=initial_volume, final_volume=final_volume,
            volume_relative_change=(final_volume - initial_volume) / initial_volume,
            output_times=result.output_times if result else [], spacing=case.particles.spacing,
            settings={"time": dict(case.time.__dict__), "layout": case.particles.layout,
                      "checks": dict(case.checks.__dict__), case.method: method.settings()},
            machine={"node": platform.node(), "processor": platform.processor() or platform.machine(),
                     "cpus": os.cpu_count(), "numba_threads": _numba_threads()},
            shallowsim_version=__version__,
            started=_time.strftime("%Y-%m-%dT%H:%M:%S", _time.localtime(started)),
            pid=identity["pid"], host=identity["host"], process_started=identity["started"],
            # water through the open edges: the balance must be round-off small
            open_flow=flow,
            volume_balance=(final_volume - initial_volume - flow["volume_in"] + flow["volume_out"]
                            if flow is not None else None),
            diagnostics=method.diagnostics(), checks=monitor.report(), warnings=list(warnings),
            stop_signal=result.stop_signal if result else None)

    with ExitStack() as stack:
        stop = stack.enter_context(stop_on_signals())
        summary_path = None
        outputs = None
        result = None
        if out_dir is not None:
            lock = lock_folder(Path(out_dir))
            stack.callback(lock.release)
            if lock.took_over and lock.depth == 1:   # a caller that took the lock first has said it
                warn(f"{out_dir}: took over the lock left by a run that is gone ({describe_owner(lock.took_over)})")
            summary_path = Path(out_dir) / "summary.json"
            try:
                outputs = _Outputs(Path(out_dir), case, method)
                write_json(summary_path, summary(None, "running").to_dict())
            except (OutputError, OSError) as err:
                result = LoopResult("failed", f"cannot write outputs in {out_dir}: {_cause(err)}", state.step, 0.0)
        if result is None:
            result = run_loop(state, method, case.time, g=case.g, manning=case.manning,
                              on_output=outputs if outputs is not None else (lambda s: None), on_progress=on_progress,
                              monitor=monitor, stop=stop)
        if outputs is not None:
            result.output_times = outputs.times   # what is on disk and indexed
        message = "" if result.status == "completed" else result.message
        record = summary(result, result.status, message)
        if result.status == "completed":
            with np.errstate(invalid="ignore", divide="ignore"):   # a run of zero length has empty windows
                record.errors = reference_errors(case, method, state)
        if summary_path is not None and not (outputs is not None and outputs.folder_lost):   # not ours any more
            try:
                write_json(summary_path, record.to_dict())
            except OSError as err:   # the disk filled: the run could not leave its record
                if record.status != "failed":
                    record.status, record.message = "failed", f"cannot write {summary_path}: {_cause(err)}"
                    record.errors = {}
    return record


def _cause(err: BaseException) -> str:
    if isinstance(err, OSError) and err.strerror:
        return f"{err.strerror}" + (f" ({err.filename})" if err.filename else "")
    return " ".join(str(err).split())


def _numba_threads() -> int:
    return int(numba.get_num_threads())
