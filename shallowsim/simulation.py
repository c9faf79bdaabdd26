"""From a validated case to a finished run: seed, build the method, loop, write outputs and summary."""
from __future__ import annotations

import os
import platform
import shlex
import subprocess
import sys
import time as _time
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
from .case import Case
from .integrate import LoopResult, run_loop
from .method import Method, method_spec
from .output import RunLog, SeriesWriter, atomic_write_text, deferred_interrupt, write_json
from .probes import Recorder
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


class _Outputs:
    """The run's time series in a folder: particles (VTU/PVD and XDMF/HDF5) and the method's cells."""

    def __init__(self, out_dir: Path, case: Case, method: Method):
        self.method = method
        self.particles = SeriesWriter(out_dir, case.name)
        self.cells = SeriesWriter(out_dir, f"{case.name}_cells", formats=("vtu",)) if method.writes_cells else None

    def __call__(self, state: ParticleState) -> None:
        with deferred_interrupt():  # Ctrl-C during a write takes effect once the step is complete
            self.particles.write(state.time, state.position,
                                 ("vertex", np.arange(state.n, dtype=np.int64).reshape(-1, 1)), state.point_fields())
            if self.cells is not None:
                points, sizes, data = self.method.cell_output(state)
                self.cells.write_polygons(state.time, points, sizes, data)

    @property
    def times(self) -> list[float]:
        return self.particles.times


def run(prepared: Prepared, out_dir: Path | None = None, on_progress=None,
        recorder: Recorder | None = None) -> RunSummary:
    """Run to the end time; with `out_dir`, write the time series and summary.json there (without,
    nothing is written). Returns the summary. The case's gauges, sections and envelopes go to
    `recorder` (made here when None)."""
    case, state, method = prepared.case, prepared.state, prepared.method
    if recorder is None and not case.probes.empty:
        recorder = Recorder(case.probes, case.domain, case.bed, method, Path(out_dir) if out_dir else None)
    initial_volume = state.total_volume
    started = _time.time()
    outputs = _Outputs(Path(out_dir), case, method) if out_dir is not None else None
    summary_path = Path(out_dir) / "summary.json" if out_dir is not None else None
    command, versions, commit = shlex.join(sys.argv), _versions(), _git_commit()
    log = RunLog(Path(out_dir) / "run.log") if out_dir is not None else None
    if out_dir is not None:
        write_case(Path(out_dir) / "case.yaml", case)
        log.write(f"shallowsim {__version__}: {command}" + (f" (git {commit})" if commit else ""))
        log.write(f"case {case.name} ({case.source_path or 'in memory'}), method {case.method}, {state.n} particles, "
                  f"t_end {case.time.end:g} s; " + ", ".join(f"{k} {v}" for k, v in versions.items()))
        for warning in case.warnings:
            log.write(f"warning: {warning}")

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
                      case.method: method.settings(), "crs": getattr(case.bed, "crs", None)},
            machine={"node": platform.node(), "processor": platform.processor() or platform.machine(),
                     "cpus": os.cpu_count(), "numba_threads": _numba_threads()},
            shallowsim_version=__version__,
            started=_time.strftime("%Y-%m-%dT%H:%M:%S", _time.localtime(started)),
            command=command, versions=versions, git_commit=commit,
            # water through the open edges: the balance must be round-off small
            open_flow=flow, probes=recorder.report() if recorder is not None else {},
            volume_balance=(final_volume - initial_volume - flow["volume_in"] + flow["volume_out"]
                            if flow is not None else None),
            diagnostics=method.diagnostics())

    history = []   # errors at every output time, for the references that are measured so

    def on_output(s: ParticleState) -> None:
        if log is not None:
            log.write(f"output t = {s.time:.6g} s, step {s.step}, {_time.time() - started:.1f} s since the start")
        if recorder is not None:
            if s.step == 0:
                recorder.start(s)
            else:
                recorder.after_step(s)    # this step's samples belong to this output
            recorder.at_output(s)
        if outputs is not None:
            outputs(s)
        if tracks_history(case):
            history.append(reference_errors(case, method, s))

    def on_step(t, end, step, dt) -> None:
        if recorder is not None:
            recorder.after_step(state)
        if on_progress is not None:
            on_progress(t, end, step, dt)

    if summary_path is not None:
        write_json(summary_path, summary(None, "running").to_dict())
    try:
        result = run_loop(state, method, case.time, g=case.g, manning=case.manning, on_output=on_output,
                          on_progress=on_step)
    except OSError as err:  # disk full, folder removed...: keep what was written and say why
        result = LoopResult("failed", f"cannot write outputs in {out_dir}: {err.strerror or err}",
                            state.step, 0.0)
    if outputs is not None:
        result.output_times = outputs.times   # what is on disk and indexed
    message = "" if result.status == "completed" else result.message
    record = summary(result, result.status, message)
    if result.status == "completed":
        record.errors = worst_of(history) if history else reference_errors(case, method, state)
    if summary_path is not None:
        write_json(summary_path, record.to_dict())
        log.write(f"{record.status_line}; {record.steps} steps, loop {record.wall_seconds:.2f} s; water "
                  f"{record.initial_volume:.10g} -> {record.final_volume:.10g}"
                  + "".join(f"; {k} {v:.5g}" for k, v in record.errors.items() if isinstance(v, float)))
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
