"""The record of one run: what summary.json holds, as a typed object.

Built by simulation.py, written as summary.json, read back by the CLI, the sweeps, the plots
and the validation report through `RunSummary.from_dict` / `read_summary`, so that every
reader sees the same fields. In the JSON file a failed or interrupted run's `status` carries
its message (`"failed: step 12, t = 3.1 s: ..."`), as it always has.
"""
from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path

from .errors import ResultsError

STATUSES = ("running", "completed", "failed", "interrupted")


@dataclass
class RunSummary:
    case: str
    method: str
    status: str                           # one of STATUSES
    message: str = ""                     # why it failed or stopped
    description: str = ""
    particles: int = 0
    steps: int = 0
    end_time: float = 0.0
    requested_end_time: float = 0.0
    wall_seconds: float = 0.0             # the time loop, outputs included, start-up excluded
    startup_seconds: float = 0.0          # first evaluation (compilation on a cold cache) and first output
    particle_steps_per_second: float | None = None
    initial_volume: float = 0.0
    final_volume: float = 0.0
    volume_relative_change: float = 0.0
    output_times: list = field(default_factory=list)
    spacing: float = 0.0
    settings: dict = field(default_factory=dict)
    machine: dict = field(default_factory=dict)
    shallowsim_version: str = ""
    started: str = ""
    command: str = ""                     # the command line that ran it
    versions: dict = field(default_factory=dict)   # python, numpy, scipy, numba, meshio, h5py
    git_commit: str | None = None         # when shallowsim runs from a git checkout ("+dirty": uncommitted changes)
    open_flow: dict | None = None         # volume_in, volume_out, ... through open edges
    probes: dict = field(default_factory=dict)   # the volume through each section
    volume_balance: float | None = None   # final - initial - in + out: round-off when all is counted
    diagnostics: dict = field(default_factory=dict)
    errors: dict = field(default_factory=dict)   # against the case's reference (analysis.py)
    pid: int | None = None                # the process that ran it, on `host`: a `running` run whose
    host: str = ""                        # process is gone was killed (rundir.run_status)
    process_started: str | None = None    # boot id and start time: tells the process from a later one of its pid
    checks: dict = field(default_factory=dict)     # the failure checks' limits and what the run reached (monitor.py)
    warnings: list = field(default_factory=list)   # what the run monitor said (slow progress, time step)
    stop_signal: str | None = None        # SIGINT, SIGTERM...: what interrupted the run
    resumed_at: float | None = None       # the checkpoint's time, when the run continued one

    @property
    def completed(self) -> bool:
        return self.status == "completed"

    @property
    def status_line(self) -> str:
        """`completed`, or the status with its message (`failed: step 3, t = ...`)."""
        return f"{self.status}: {self.message}" if self.message and self.status != "completed" else self.status

    @property
    def volume_error(self) -> float:
        """The relative volume error: with open edges the balance (end - start - in + out) over the
        initial volume, else the relative change."""
        if self.volume_balance is not None and self.initial_volume:
            return self.volume_balance / self.initial_volume
        return self.volume_relative_change

    def to_dict(self) -> dict:
        data = dataclasses.asdict(self)
        data["status"] = self.status_line
        del data["message"]
        flow = data.pop("open_flow")
        balance = data.pop("volume_balance")
        if flow is not None:   # flat in the file, as the readers of earlier runs expect
            data.update(flow)
            data["volume_balance"] = balance
        for key in ("diagnostics", "probes"):
            if not data[key]:
                del data[key]
        for key in ("stop_signal", "resumed_at"):
            if data[key] is None:
                del data[key]
        if not self.completed:   # errors are measured on completed runs only
            del data["errors"]
        return data

    @classmethod
    def from_dict(cls, data: dict) -> "RunSummary":
        known = {f.name for f in dataclasses.fields(cls)}
        values = {k: v for k, v in data.items() if k in known}
        status, _, message = str(data.get("status", "")).partition(": ")
        values["status"], values["message"] = status, message
        flow_keys = [k for k in data if k not in known and k.startswith(("volume_in", "volume_out", "particles_",
                                                                         "rows_in", "nodes_dropped"))]
        if flow_keys:
            values["open_flow"] = {k: data[k] for k in flow_keys}
        values.setdefault("case", "")
        values.setdefault("method", "")
        return cls(**values)


def read_summary(run_dir: Path) -> RunSummary:
    """The summary.json of a run folder."""
    path = Path(run_dir) / "summary.json"
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise ResultsError(f"{path}: no such file (not a run folder?)") from None
    except (OSError, ValueError) as err:
        raise ResultsError(f"{path}: cannot read ({err})") from None
    if not isinstance(data, dict):
        raise ResultsError(f"{path}: not a run summary")
    return RunSummary.from_dict(data)
