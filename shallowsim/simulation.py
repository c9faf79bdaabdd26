"""From a validated case to a finished run: seed, build the method, loop, write outputs and summary."""
from __future__ import annotations

import math
import os
import platform
import shlex
import subprocess
import sys
import time as _time
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path

import h5py
import meshio
import numba
import numpy as np
import scipy
import yaml

from . import __version__
from .analysis import reference_errors, tracks_history, worst_of
from .case import Case, probe_points
from .checkpoint import Checkpoint, write_checkpoint
from .errors import OutputError, error_cause
from .integrate import LoopCarry, LoopResult, run_loop
from .interrupts import stop_on_signals
from .machine import process_identity
from .method import Method, method_spec
from .monitor import InitialBounds, RunMonitor
from .output import RunLog, SeriesWriter, atomic_write_text, write_json
from .probes import Recorder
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

    def __init__(self, out_dir: Path, case: Case, method: Method, series: dict | None = None):
        """New series, or with `series` (a checkpoint's) the continuation of those written."""
        series = series or {}
        self.method = method
        self.particles = SeriesWriter(out_dir, case.name, steps=series.get("particles"), background=True)
        self.cells = (SeriesWriter(out_dir, f"{case.name}_cells", formats=("vtu",), steps=series.get("cells"),
                                   background=True) if method.writes_cells else None)
        self.last_time = float(case.time.output_times()[-1])

    def __call__(self, state: ParticleState) -> None:
        self.particles.write(state.time, state.position,
                             ("vertex", np.arange(state.n, dtype=np.int64).reshape(-1, 1)), state.point_fields())
        if self.cells is not None:
            points, sizes, data = self.method.cell_output(state)
            self.cells.write_polygons(state.time, points, sizes, data)
        if state.time >= self.last_time:   # the run ends here: its time includes the files reaching the disk
            self.finish()

    def finish(self) -> None:
        """Wait for both series' last commits; raise the first OutputError."""
        errors = []
        for writer in (self.particles, self.cells):
            if writer is not None:
                try:
                    writer.finish()
                except OutputError as err:
                    errors.append(err)
        if errors:
            raise errors[0]

    @property
    def times(self) -> list[float]:
        return self.particles.times

    @property
    def folder_lost(self) -> bool:
        return self.particles.folder_lost or (self.cells is not None and self.cells.folder_lost)

    @property
    def series(self) -> dict:
        """The steps each series has indexed, as a checkpoint keeps them."""
        out = {"particles": list(self.particles.steps)}
        if self.cells is not None:
            out["cells"] = list(self.cells.steps)
        return out

def run(prepared: Prepared, out_dir: Path | None = None, on_progress=None, on_warning=None,
        recorder: Recorder | None = None, resume: Checkpoint | None = None) -> RunSummary:
    """Run to the end time; with `out_dir`, write the time series and summary.json there (without,
    nothing is written). Returns the summary. The case's gauges, sections and envelopes go to
    `recorder` (made here when None).

    Stop signals (SIGINT, SIGTERM, SIGHUP) end the run after the step in progress (status
    interrupted); with `out_dir` the folder is locked for the run (FolderBusy, a CaseError, when
    another live run holds it). `on_warning(message)` hears what the run monitor says.

    With `resume` (a checkpoint read from `out_dir`, whose state and method `prepared` holds) the
    run continues from it: the series, the probe files and the record go on where it left them.
    With time.checkpoint_interval and `out_dir`, checkpoints go to `out_dir/checkpoints/`."""
    case, state, method = prepared.case, prepared.state, prepared.method
    if resume is not None:
        recorder = resume.recorder
    if recorder is None and not case.probes.empty:
        recorder = Recorder(case.probes, case.domain, case.bed, method, Path(out_dir) if out_dir else None)
    initial_volume = resume.initial_volume if resume is not None else state.total_volume
    started = _time.time()
    identity = process_identity()
    command, versions, commit = shlex.join(sys.argv), _versions(), _git_commit()
    warnings: list[str] = []
    log: RunLog | None = None

    def warn(message: str) -> None:
        warnings.append(message)
        if log is not None:
            log.write(f"warning: {message}")
        if on_warning is not None:
            on_warning(message)

    monitor = RunMonitor(case.checks, initial_bounds(case, state), case.g, on_warning=warn)
    if resume is not None:
        monitor.carry_on(resume.monitor, state)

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
                      "checks": dict(case.checks.__dict__), case.method: method.settings(),
                      "crs": getattr(case.bed, "crs", None)},
            machine={"node": platform.node(), "processor": platform.processor() or platform.machine(),
                     "cpus": os.cpu_count(), "numba_threads": _numba_threads()},
            shallowsim_version=__version__,
            started=_time.strftime("%Y-%m-%dT%H:%M:%S", _time.localtime(started)),
            command=command, versions=versions, git_commit=commit,
            pid=identity["pid"], host=identity["host"], process_started=identity["started"],
            # water through the open edges: the balance must be round-off small
            open_flow=flow, probes=recorder.report() if recorder is not None else {},
            volume_balance=(final_volume - initial_volume - flow["volume_in"] + flow["volume_out"]
                            if flow is not None else None),
            diagnostics=method.diagnostics(), checks=monitor.report(), warnings=list(warnings),
            stop_signal=result.stop_signal if result else None,
            resumed_at=resume.time if resume is not None else None)

    history = list(resume.history) if resume is not None else []   # errors at every output time, where measured so

    def on_output(s: ParticleState) -> None:
        if outputs is not None:   # first: it finds a folder removed or replaced before anything else writes there
            outputs(s)
        if recorder is not None:
            if s.step == 0:
                recorder.start(s)
            else:
                recorder.after_step(s)    # this step's samples belong to this output
            recorder.at_output(s)
        if log is not None:
            log.write(f"output t = {s.time:.6g} s, step {s.step}, {_time.time() - started:.1f} s since the start")
        if tracks_history(case):
            history.append(reference_errors(case, method, s))

    def on_checkpoint(s: ParticleState, carry: LoopCarry) -> None:
        record = Checkpoint(__version__, case.name, case.method, float(s.time), int(s.step), s, method, carry,
                            recorder, outputs.series, monitor.carried(), initial_volume, list(history))
        try:
            path = write_checkpoint(Path(out_dir), record)
        except OSError as err:
            raise OutputError(f"writing a checkpoint in {out_dir} failed: {error_cause(err)}") from None
        log.write(f"checkpoint t = {s.time:.6g} s, step {s.step}: {path.name}")

    def on_step(t, end, step, dt) -> None:
        if recorder is not None:
            recorder.after_step(state)
        if on_progress is not None:
            on_progress(t, end, step, dt)

    with ExitStack() as stack:
        stop = stack.enter_context(stop_on_signals())
        summary_path = None
        outputs = None
        result = None
        if out_dir is not None:
            lock = lock_folder(Path(out_dir))
            stack.callback(lock.release)
            summary_path = Path(out_dir) / "summary.json"
            try:
                log = RunLog(Path(out_dir) / "run.log")
                write_case(Path(out_dir) / "case.yaml", case)
                log.write(f"shallowsim {__version__}: {command}" + (f" (git {commit})" if commit else ""))
                log.write(f"case {case.name} ({case.source_path or 'in memory'}), method {case.method}, "
                          f"{state.n} particles, t_end {case.time.end:g} s; "
                          + ", ".join(f"{k} {v}" for k, v in versions.items()))
                if resume is not None:
                    log.write(f"resumed from the checkpoint at t = {resume.time:.6g} s, step {resume.step}")
                for warning in case.warnings:
                    log.write(f"warning: {warning}")
                if lock.took_over and lock.depth == 1:   # a caller that took the lock first has said it
                    warn(f"{out_dir}: took over the lock left by a run that is gone ({describe_owner(lock.took_over)})")
                outputs = _Outputs(Path(out_dir), case, method, resume.series if resume is not None else None)
                if resume is not None and recorder is not None:
                    recorder.continue_files()
                write_json(summary_path, summary(None, "running").to_dict())
            except (OutputError, OSError) as err:
                log = None
                result = LoopResult("failed", f"cannot write outputs in {out_dir}: {error_cause(err)}", state.step, 0.0)
        if result is None:
            try:
                checkpoints = on_checkpoint if outputs is not None and case.time.checkpoint_interval else None
                result = run_loop(state, method, case.time, g=case.g, manning=case.manning, on_output=on_output,
                                  on_progress=on_step, monitor=monitor, stop=stop,
                                  carry=resume.carry if resume is not None else None, on_checkpoint=checkpoints)
            except OSError as err:  # a probe file that cannot be written: keep what was written and say why
                result = LoopResult("failed", f"cannot write outputs in {out_dir}: {error_cause(err)}", state.step, 0.0)
        if outputs is not None:
            try:   # an interrupted or failed run's last output may still be committing
                outputs.finish()
            except OutputError as err:
                if result.status == "completed":
                    result = LoopResult("failed", f"step {state.step}, t = {state.time:.6g} s: {err}", result.steps,
                                        result.wall_seconds, result.output_times, result.particle_steps,
                                        result.startup_seconds)
            result.output_times = outputs.times   # what is on disk and indexed
        message = "" if result.status == "completed" else result.message
        record = summary(result, result.status, message)
        if result.status == "completed":
            with np.errstate(invalid="ignore", divide="ignore"):   # a run of zero length has empty windows
                record.errors = worst_of(history) if history else reference_errors(case, method, state)
        if summary_path is not None and not (outputs is not None and outputs.folder_lost):   # not ours any more
            try:
                write_json(summary_path, record.to_dict())
                if log is not None:
                    log.write(f"{record.status_line}; {record.steps} steps, loop {record.wall_seconds:.2f} s; water "
                              f"{record.initial_volume:.10g} -> {record.final_volume:.10g}"
                              + "".join(f"; {k} {v:.5g}" for k, v in record.errors.items() if isinstance(v, float)))
            except OSError as err:   # the disk filled: the run could not leave its record
                if record.status != "failed":
                    record.status, record.message = "failed", f"cannot write {summary_path}: {error_cause(err)}"
                    record.errors = {}
    return record


def write_case(path: Path, case: Case) -> None:
    """The resolved case as a case file: running it again reproduces the run."""
    header = f"# resolved case of run {case.name}: overrides applied, files by absolute path\n"
    if case.source_path is not None:
        header += f"# source: {Path(case.source_path).resolve()}\n"
    atomic_write_text(path, header + yaml.safe_dump(case.resolved(), sort_keys=False))


def _versions() -> dict:
    return {"python": platform.python_version(), "numpy": np.__version__, "scipy": scipy.__version__,
            "numba": numba.__version__, "meshio": meshio.__version__, "h5py": h5py.__version__,
            "shallowsim": __version__}


def _git_commit() -> str | None:
    """The commit of the checkout shallowsim runs from, if it is one ("+dirty" with uncommitted changes)."""
    root = Path(__file__).resolve().parent.parent
    if not (root / ".git").exists():
        return None
    try:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True,
                              timeout=10)
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    if head.returncode != 0:
        return None
    return head.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")


def _numba_threads() -> int:
    return int(numba.get_num_threads())
