"""The Python API, the layer the command line calls.

    import shallowsim
    case = shallowsim.load_case("dambreak_1d_sph", overrides={"particles.count": 500})
    result = shallowsim.run(case)                 # in memory: nothing is written
    result.summary.errors["E1_axis"], result.state.depth
    shallowsim.run(case, out="runs/dambreak")     # the VTU/XDMF series and summary.json

Bad input raises `shallowsim.CaseError` (one line naming the key); a run that fails
numerically returns a summary whose status is "failed", with the message saying where and when.
"""
from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numba

from . import simulation
from .case import Case, load_case, load_resumed_case
from .checkpoint import Checkpoint, latest_checkpoint
from .probes import Recorder
from .interrupts import stop_on_signals
from .simulation import Prepared, first_dt
from .state import ParticleState
from .summary import RunSummary

__all__ = ["load_case", "prepare", "run", "read_resume", "resume", "first_dt", "Prepared", "RunResult", "numba_threads"]


@dataclass
class RunResult:
    summary: RunSummary
    state: ParticleState          # the particles at the end (position, depth, velocity, volume...)
    case: Case
    out: Path | None = None       # where the outputs were written, None for a run in memory
    gauges: list = field(default_factory=list)     # (time, gauge, depth, free_surface, velocity_x, velocity_y)
    sections: list = field(default_factory=list)   # (time, section, discharge, volume, flux)


@contextmanager
def numba_threads(threads: int | None):
    """Run the block with `threads` numba threads (all of them when None), then restore the count."""
    if not threads:
        yield
        return
    previous = numba.get_num_threads()
    numba.set_num_threads(max(1, min(int(threads), numba.config.NUMBA_NUM_THREADS)))
    try:
        yield
    finally:
        numba.set_num_threads(previous)


def prepare(case: Case | str | Path) -> Prepared:
    """The case seeded and its method initialised, ready to run (`shallowsim check` shows this)."""
    return simulation.prepare(case if isinstance(case, Case) else load_case(case))


def run(case: Case | Prepared | str | Path, out: str | Path | None = None, *, threads: int | None = None,
        on_progress=None, on_warning=None) -> RunResult:
    """Run a case (a Case, a prepared one, a file or a bundled case's name) to its end time. With
    `out`, the time series and summary.json go to that folder (created and locked for the run: a
    folder another live run writes into raises FolderBusy, a CaseError); with `out=None` the run
    stays in memory. `on_progress(t, end, step, dt)` is called after every step, `on_warning(message)`
    when the run monitor warns (slow progress, a falling time step). Ctrl-C (SIGINT) and SIGTERM end
    the run after the step in progress: the summary's status is then "interrupted"."""
    out_dir = Path(out) if out is not None else None
    with numba_threads(threads), stop_on_signals():   # a signal while seeding stops the run before its first step
        prepared = case if isinstance(case, Prepared) else prepare(case)
        probes = prepared.case.probes
        recorder = None if probes.empty else Recorder(probes, prepared.case.domain, prepared.case.bed,
                                                      prepared.method, out_dir)
        summary = simulation.run(prepared, out_dir, on_progress=on_progress, on_warning=on_warning,
                                    recorder=recorder)
    return _result(summary, prepared, out_dir, recorder)


def read_resume(run_dir: str | Path, overrides=None) -> tuple[Case, Checkpoint]:
    """The case a run folder continues with (its case.yaml and `overrides`) and its newest checkpoint;
    CaseError (ResultsError) when there is none or the overrides would make it another run."""
    checkpoint = latest_checkpoint(Path(run_dir))
    case = load_resumed_case(run_dir, overrides, checkpoint_time=checkpoint.time,
                             checkpoint_case=checkpoint.case_name, checkpoint_method=checkpoint.method)
    return case, checkpoint


def resume(run_dir: str | Path, overrides=None, *, threads: int | None = None, on_progress=None,
           on_warning=None, loaded: tuple[Case, Checkpoint] | None = None) -> RunResult:
    """Continue the run in `run_dir` from its newest checkpoint (time.checkpoint_interval writes
    them), in the same folder: its series, probe files and summary go on. `overrides` may change
    only when it ends and what it writes (`time.end`, the output and checkpoint intervals, `checks`);
    `loaded` is what read_resume returned, when the caller has read it already. A run resumed from
    its checkpoint at 15 s to 30 s takes the same steps as a straight run to 30 s."""
    run_dir = Path(run_dir)
    case, checkpoint = loaded if loaded is not None else read_resume(run_dir, overrides)
    prepared = Prepared(case, checkpoint.state, checkpoint.solver)
    with numba_threads(threads), stop_on_signals():
        summary = simulation.run(prepared, run_dir, on_progress=on_progress, on_warning=on_warning,
                                 resume=checkpoint)
    return _result(summary, prepared, run_dir, checkpoint.recorder)


def _result(summary, prepared: Prepared, out: Path | None, recorder) -> RunResult:
    rows = (recorder.gauge_rows, recorder.section_rows) if recorder is not None else ([], [])
    return RunResult(summary, prepared.state, prepared.case, out, *rows)
