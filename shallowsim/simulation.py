"""From a validated case to a finished run: seed, build the method, loop, write outputs and summary."""
from __future__ import annotations

import os
import platform
import time as _time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import __version__
from .analysis import reference_errors
from .case import Case, CaseError
from .geometry import seed_particles
from .integrate import LoopResult, run_loop
from .output import SeriesWriter, deferred_interrupt, write_json
from .state import ParticleState


def seed_state(case: Case) -> ParticleState:
    """Particles on the case's lattice, each carrying (initial depth x cell area) of water.

    Cells that would be dry (depth 0) get no particle.
    """
    seeding = seed_particles(case.domain, case.particles.spacing, case.particles.layout or "square",
                             case.particles.center, case.particles.count_requested)
    pos = seeding.position
    depth = case.initial.depth_at(pos, case.bed)
    wet = depth > 0
    pos, depth, area = pos[wet], depth[wet], seeding.area[wet]
    n = len(depth)
    if n == 0:
        raise CaseError("initial: no particle is wet; check initial.depth / free_surface against the bed")
    velocity = np.tile(case.initial.velocity, (n, 1))
    return ParticleState(case.dim, np.ascontiguousarray(pos), velocity, depth * area, depth.copy(),
                         case.bed(pos), np.arange(n, dtype=np.int64), g=case.g)


def make_method(case: Case, spacing: float):
    if case.method == "sph":
        from .sph.solver import SPHSolver
        return SPHSolver(case.sph, case.domain, case.bed, case.g, spacing)
    from .nvm.solver import NVMSolver
    return NVMSolver(case.nvm, case.domain, case.bed, case.g, spacing)


@dataclass
class Prepared:
    case: Case
    state: ParticleState
    method: object


def prepare(case: Case) -> Prepared:
    """Seed the particles and initialise the method (depth by summation etc.) without running."""
    method = make_method(case, case.particles.spacing)
    state = method.seed(case) if hasattr(method, "seed") else seed_state(case)
    method.initialise(state)
    return Prepared(case, state, method)


def first_dt(prepared: Prepared) -> float:
    t = prepared.case.time
    return t.dt if t.dt is not None else prepared.method.stable_dt(prepared.state, t.cfl)


def run(prepared: Prepared, out_dir: Path, on_progress=None) -> dict:
    """Run to the end time writing the time series in `out_dir`; returns the summary (also summary.json)."""
    case, state, method = prepared.case, prepared.state, prepared.method
    out_dir = Path(out_dir)
    writer = SeriesWriter(out_dir, case.name)
    initial_volume = state.total_volume
    summary_path = out_dir / "summary.json"
    started = _time.time()

    def summary(result: LoopResult | None, status: str) -> dict:
        final_volume = state.total_volume
        wall = result.wall_seconds if result else 0.0
        data = {
            "case": case.name,
            "description": case.description,
            "method": case.method,
            "status": status,
            "particles": int(state.n),
            "steps": int(state.step),
            "end_time": float(state.time),
            "requested_end_time": case.time.end,
            "wall_seconds": wall,
            "startup_seconds": result.startup_seconds if result else 0.0,
            "particle_steps_per_second": (result.particle_steps / wall) if result and wall > 0 else None,
            "initial_volume": initial_volume,
            "final_volume": final_volume,
            "volume_relative_change": (final_volume - initial_volume) / initial_volume,
            "output_times": result.output_times if result else [],
            "spacing": case.particles.spacing,
            "settings": _settings(case, method),
            "machine": {"node": platform.node(), "processor": platform.processor() or platform.machine(),
                        "cpus": os.cpu_count(), "numba_threads": _numba_threads()},
            "shallowsim_version": __version__,
            "started": _time.strftime("%Y-%m-%dT%H:%M:%S", _time.localtime(started)),
        }
        open_flow = getattr(method, "open_flow", None)
        flow = open_flow() if open_flow else None
        if flow is not None:   # water through the open edges: the balance must be round-off small
            data.update(flow)
            data["volume_balance"] = final_volume - initial_volume - flow["volume_in"] + flow["volume_out"]
        diagnostics = getattr(method, "diagnostics", None)
        if diagnostics:
            data["diagnostics"] = diagnostics()
        return data

    write_json(summary_path, summary(None, "running"))

    cell_writer = SeriesWriter(out_dir, f"{case.name}_cells", formats=("vtu",)) \
        if hasattr(method, "cell_output") else None

    def on_output(s):
        with deferred_interrupt():  # Ctrl-C during a write takes effect once the step is complete
            writer.write(s.time, s.position, ("vertex", np.arange(s.n, dtype=np.int64).reshape(-1, 1)),
                         s.point_fields())
            if cell_writer is not None:
                points, sizes, data = method.cell_output(s)
                cell_writer.write_polygons(s.time, points, sizes, data)

    try:
        result = run_loop(state, method, case.time, g=case.g, manning=case.manning,
                          on_output=on_output, on_progress=on_progress)
    except OSError as err:  # disk full, folder removed...: keep what was written and say why
        result = LoopResult("failed", f"cannot write outputs in {out_dir}: {err.strerror or err}",
                            state.step, 0.0)
    result.output_times = writer.times   # what is on disk and indexed
    data = summary(result, result.status if result.status != "failed" else f"failed: {result.message}")
    if result.status == "completed":
        data["errors"] = reference_errors(case, method, state)
    elif result.status == "interrupted":
        data["status"] = f"interrupted: {result.message}"
    write_json(summary_path, data)
    return data


def _settings(case: Case, method) -> dict:
    out = {"time": {k: v for k, v in case.time.__dict__.items()}, "layout": case.particles.layout}
    if case.method == "sph":
        out["sph"] = dict(case.sph.__dict__)
        out["sph"]["momentum"] = getattr(method, "momentum", case.sph.momentum)
    else:
        out["nvm"] = dict(case.nvm.__dict__)
    return out


def _numba_threads() -> int:
    try:
        import numba
        return int(numba.get_num_threads())
    except Exception:  # pragma: no cover - numba always present in practice
        return 1
