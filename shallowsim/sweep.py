"""Convergence sweeps: one run per point of the cartesian product of varied case keys.

A sweep file names a case and the keys to vary (any key `--set` takes):

    case: dambreak_1d_sph            # path (relative to this file) or bundled case name
    method: sph                      # optional: the case's own otherwise
    set: {time.end: 10}              # optional: fixed overrides for every run
    vary:
      particles.spacing: [4, 2, 1, 0.5]
      sph.smoothing: [1.6, 2.0]
    reference: stoker                # stoker | ritter | bump | lake_at_rest | radial | file:RUN_DIR | finest
    out: runs/my_sweep               # optional (default runs/<sweep file name>/)
    workers: 2                       # optional (default: the cores)

Each point runs in its own folder `<out>/<key=value,...>/` (the usual outputs plus `case.yaml`,
the resolved case, and `point.json`, what the point is), in parallel worker processes or on a
Dask cluster. The rows (varied values, particles, steps, timing, volume change and the error
norms L1, L2, Linf, E1 of analysis.reference_errors) go to `<out>/sweep.csv` and
`<out>/sweep.json` with the observed order of each norm: the least-squares slope of
log(error) against log(spacing), per combination of the other varied keys.

References: a named one is set as the case's `reference:` for every run, so each run's
summary.json carries the errors against it. `file:RUN_DIR` compares every run's last output
with another run's output at the same time, `finest` (or `file:` alone) with the finest run of
its group: the depth of the coarse run's particles against the linear interpolation of the
reference run's particle depths, weighted by particle area.
"""
from __future__ import annotations

import csv
import io
import itertools
import json
import math
import multiprocessing
import os
import re
import signal
import time
import uuid
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path

import numba

from . import simulation
from .analysis import norms, observed_order, radial_solution
from .api import numba_threads
from .case import REFERENCE_KINDS, load_case
from .catalog import resolve
from .errors import CaseError, ResultsError
from .method import method_names
from .output import atomic_write_text, write_json
from .results import find_series, interpolator, read_snapshot
from .rundir import lock_folder, run_status
from .summary import RunSummary, read_summary
from .validation import DOTTED_KEY, check_keys, choice, parse_yaml, load_yaml

SWEEP_KEYS = ("case", "method", "set", "vary", "reference", "out", "workers", "description")
MAX_RUNS = 10_000   # points of one sweep: each is validated, run and written to its own folder
NORMS = ("L1", "L2", "Linf", "E1")
RESOLUTION_KEYS = ("particles.spacing", "particles.count")
ROW_COLUMNS = ("status", "skipped", "spacing", "particles", "steps", "wall_seconds",
               "particle_steps_per_second", "volume_relative_change") + NORMS


class SweepError(CaseError):
    """Bad sweep input; a one-line message naming the key (the CLI exits with status 2)."""


@dataclass
class SweepSpec:
    name: str
    case_path: Path
    method: str | None
    fixed: list[str]                       # KEY=VALUE overrides for every run
    vary: dict[str, list]                  # key -> values, in the order given
    reference: str | dict | None = None    # a named reference set on every run's case (None: the case's own)
    file_reference: str | None = None      # "finest" or a run folder compared after the runs
    out_dir: Path = Path("runs/sweep")
    workers: int | None = None
    description: str = ""


@dataclass
class Point:
    index: int
    values: dict
    name: str
    overrides: list[str]
    out_dir: Path
    case: object = None                    # the validated Case (parent side only)


@dataclass
class SweepResult:
    spec: SweepSpec
    rows: list
    orders: list
    csv_path: Path
    json_path: Path
    interrupted: bool = False
    messages: list = field(default_factory=list)

    @property
    def all_completed(self) -> bool:
        return all(r["status"] == "completed" for r in self.rows)


# --------------------------------------------------------------------------- parsing
def _fail(key: str, message: str):
    raise SweepError(" ".join(f"{key}: {message}".split()))


def format_value(value) -> str:
    """A value as written in folder names, tables and CSV (numbers as %g, lists as compact JSON)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, (list, dict)):
        return json.dumps(value, separators=(",", ":"))
    return str(value)


def _split_top_level(text: str) -> list[str]:
    """Split on commas outside brackets and braces: `4,2,[0,1500]` -> ['4', '2', '[0,1500]']."""
    parts, depth, current = [], 0, []
    for ch in text:
        if ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        if ch == "," and depth == 0:
            parts.append("".join(current))
            current = []
        else:
            current.append(ch)
    parts.append("".join(current))
    return [p.strip() for p in parts]


def parse_vary(item: str) -> tuple[str, list]:
    """`particles.spacing=4,2,1` -> ('particles.spacing', [4, 2, 1]); values read as YAML."""
    example = "(e.g. --vary particles.spacing=4,2,1)"
    if "=" not in item:
        _fail(f"--vary {item}", f"expected KEY=V1,V2,... {example}")
    key, text = item.split("=", 1)
    key = key.strip()
    if not DOTTED_KEY.fullmatch(key):
        _fail(f"--vary {item}", f"KEY must be a dotted path like particles.spacing {example}")
    pieces = _split_top_level(text)
    if not text.strip() or any(not p for p in pieces):
        _fail(f"--vary {key}", f"needs a comma-separated list of values, got '{text}' {example}")
    values = []
    for p in pieces:
        try:
            values.append(parse_yaml(p))
        except Exception:
            _fail(f"--vary {key}", f"value '{p}' is not valid YAML")
    return key, values


def _override(key: str, value) -> str:
    return f"{key}={json.dumps(value)}"


def _parse_reference(value, where: str, base_dir: Path | None):
    """-> (reference set on the case or None, file reference or None)."""
    if value is None:
        return None, None
    choices = ", ".join(REFERENCE_KINDS) + ", file:RUN_DIR or finest"
    if isinstance(value, str):
        if value == "finest" or value.strip() == "file:" or value.strip() == "file:finest":
            return None, "finest"
        if value.startswith("file:"):
            path = Path(value[5:].strip()).expanduser()
            if not path.is_absolute() and base_dir is not None and (base_dir / path).exists():
                path = base_dir / path
            try:
                find_series(path)
            except ResultsError as err:
                _fail(where, f"file reference {err}")
            return None, str(path.resolve())
        if value in REFERENCE_KINDS:
            return value, None
        _fail(where, f"must be one of {choices}, got '{value}'")
    if isinstance(value, dict):
        kind = value.get("type")
        if kind not in REFERENCE_KINDS:
            _fail(f"{where}.type", f"must be one of {', '.join(REFERENCE_KINDS)}, got {kind!r}")
        return dict(value), None
    _fail(where, f"must be a name ({choices}) or a mapping with type, got {type(value).__name__}")


def _resolve_case(name: str, base_dir: Path | None) -> Path:
    if base_dir is not None and (base_dir / name).exists():
        return base_dir / name
    return resolve(name)


def load_sweep(arg: str, vary=(), overrides=(), method: str | None = None, reference: str | None = None,
               out: str | None = None, workers: int | None = None) -> SweepSpec:
    """A sweep from a sweep file, or from a case file plus `--vary` items; command-line values win."""
    path = Path(arg)
    data = None
    if path.exists() and path.is_file():
        raw = load_yaml(path)
        if ("vary" in raw or "case" in raw) and "domain" not in raw:
            data = raw
    if data is None:                                   # a case file or bundled case name
        case_path = _resolve_case(arg, None)
        data = {"case": str(case_path)}
        name, base_dir, source = f"sweep_{case_path.stem}", None, None
    else:
        name, base_dir, source = path.stem, path.parent, path
    try:
        check_keys(data, "", SWEEP_KEYS, what="sweep key")
    except CaseError as err:
        raise SweepError(str(err)) from None
    if not isinstance(data.get("case"), str):
        _fail("case", "is required (a case file or bundled case name)")
    case_path = _resolve_case(data["case"], base_dir) if source is not None else Path(data["case"])

    fixed: list[str] = []
    given_set = data.get("set") or {}
    if isinstance(given_set, dict):
        fixed += [_override(k, v) for k, v in given_set.items()]
    elif isinstance(given_set, list) and all(isinstance(s, str) for s in given_set):
        fixed += list(given_set)
    else:
        _fail("set", "must be a mapping of dotted keys to values (or a list of KEY=VALUE)")
    fixed += list(overrides)

    varied: dict[str, list] = {}
    given_vary = data.get("vary") or {}
    if not isinstance(given_vary, dict):
        _fail("vary", "must be a mapping of dotted keys to lists of values")
    for key, values in given_vary.items():
        if not isinstance(key, str) or not DOTTED_KEY.fullmatch(key):
            _fail(f"vary.{key}", "must be a dotted path like particles.spacing")
        if not isinstance(values, list) or not values:
            _fail(f"vary.{key}", "must be a non-empty list of values")
        varied[key] = list(values)
    for item in vary:
        key, values = parse_vary(item)
        varied[key] = values
    if not varied:
        _fail("vary", "nothing to vary: give vary: in the sweep file or --vary KEY=V1,V2,...")
    for key, values in varied.items():
        shown = [format_value(v) for v in values]
        if len(set(shown)) != len(shown):
            _fail(f"vary {key}", f"repeats a value ({', '.join(shown)})")
    runs = math.prod(len(v) for v in varied.values())   # as run_count(spec)
    if runs > MAX_RUNS:
        _fail("vary", f"gives {runs:.3g} runs (the product of {' x '.join(str(len(v)) for v in varied.values())} "
              f"values); at most {MAX_RUNS}")

    method = method or data.get("method")
    if method is not None:
        try:
            choice({"method": method}, "method", "", method_names())
        except CaseError as err:
            raise SweepError(str(err)) from None
    ref_value = reference if reference is not None else data.get("reference")
    ref_where = "--reference" if reference is not None else "reference"
    case_ref, file_ref = _parse_reference(ref_value, ref_where, base_dir)

    n_workers = workers if workers is not None else data.get("workers")
    if n_workers is not None and (isinstance(n_workers, bool) or not isinstance(n_workers, int) or n_workers < 1):
        _fail("workers", f"must be a whole number >= 1, got {n_workers!r}")
    out_dir = Path(out) if out else Path(data["out"]) if isinstance(data.get("out"), str) else Path("runs") / name
    return SweepSpec(name, case_path, method, fixed, varied, case_ref, file_ref, out_dir, n_workers,
                     str(data.get("description") or ""))


def run_count(spec: SweepSpec) -> int:
    """How many runs the sweep makes (the product of its varied keys' values)."""
    return math.prod(len(v) for v in spec.vary.values())


def _folder_name(values: dict) -> str:
    text = ",".join(f"{k}={format_value(v)}" for k, v in values.items())
    return re.sub(r"[^A-Za-z0-9._=,+\-]", "_", text)[:180]


def expand(spec: SweepSpec, validate: bool = True, check_memory: bool = True) -> list[Point]:
    """The points of the sweep in product order (last key fastest), each case validated (with
    `check_memory`, each must also fit in this machine's memory: not for runs sent to a cluster)."""
    keys = list(spec.vary)
    ref_override = [_override("reference", spec.reference)] if spec.reference is not None else []
    if validate:          # the case itself, then each varied key alone, so a bad key is named as such
        def problem(overrides):
            try:
                load_case(spec.case_path, overrides, spec.method, check_memory=check_memory)
            except CaseError as err:
                return str(err)
            return None

        if problem(spec.fixed + ref_override) is None:
            for key in keys:
                err = problem(spec.fixed + [_override(key, spec.vary[key][0])] + ref_override)
                if err:
                    _fail(f"vary {key}", err)
        else:
            err = problem(spec.fixed + [_override(k, spec.vary[k][0]) for k in keys] + ref_override)
            if err:
                raise SweepError(err)
    points, names = [], set()
    for index, combo in enumerate(itertools.product(*(spec.vary[k] for k in keys))):
        values = dict(zip(keys, combo))
        name = _folder_name(values)
        if name in names:
            name = f"{name}_{index}"
        names.add(name)
        overrides = spec.fixed + [_override(k, v) for k, v in values.items()] + ref_override
        case = None
        if validate:
            try:
                case = load_case(spec.case_path, overrides, spec.method, check_memory=check_memory)
            except CaseError as err:
                _fail(f"run {name}", str(err))
        points.append(Point(index, values, name, overrides, spec.out_dir / name, case))
    return points


# --------------------------------------------------------------------------- one run (in a worker)
def _task(spec: SweepSpec, point: Point, threads: int | None, cache_dir: Path) -> dict:
    return {"case_path": str(Path(spec.case_path).resolve()), "method": spec.method,
            "overrides": list(point.overrides), "out_dir": str(Path(point.out_dir).resolve()),
            "name": point.name, "values": dict(point.values), "threads": threads,
            "cache_dir": str(Path(cache_dir).resolve())}


def _identity(task: dict) -> dict:
    return {"case": task["case_path"], "method": task["method"], "overrides": task["overrides"]}


def run_point(task: dict) -> dict:
    """Run one sweep point to its folder and return its row (never raises for a failed run)."""
    if task.get("cache_dir"):
        os.environ["SHALLOWSIM_CACHE"] = task["cache_dir"]
    with numba_threads(task.get("threads")):   # restored: a run in the caller's process leaves it as it was
        return _run_point(task)


def _run_point(task: dict) -> dict:
    out = Path(task["out_dir"])
    try:
        out.mkdir(parents=True, exist_ok=True)
        write_json(out / "point.json", _identity(task))
        case = load_case(task["case_path"], task["overrides"], task["method"])
        prepared = simulation.prepare(case)
        summary = simulation.run(prepared, out)
    except CaseError as err:
        return row_of(task, None, f"failed: {err}")
    except Exception as err:  # a crash inside the method must not sink the sweep
        return row_of(task, None, f"failed: {type(err).__name__}: {' '.join(str(err).split())}")
    return row_of(task, summary, summary.status_line)


def row_of(task: dict, summary: RunSummary | None, status: str, skipped: bool = False) -> dict:
    """The sweep table's row of a task: its varied values, status and the summary's figures."""
    row = {"run": task["name"], **task["values"], "status": status, "skipped": skipped}
    errors = summary.errors if summary is not None else {}
    if summary is None:
        figures = dict.fromkeys(("spacing", "particles", "steps", "wall_seconds", "particle_steps_per_second",
                                 "volume_relative_change"))
    else:
        figures = {"spacing": summary.spacing, "particles": summary.particles, "steps": summary.steps,
                   "wall_seconds": summary.wall_seconds,
                   "particle_steps_per_second": summary.particle_steps_per_second,
                   # with open edges, what matters is the balance V_end - V_start - V_in + V_out
                   "volume_relative_change": summary.volume_error}
    row.update(figures)
    row.update({"L1": errors.get("L1"), "L2": errors.get("L2"), "Linf": errors.get("Linf"),
                "E1": errors.get("E1_axis", errors.get("E1")),
                "reference": errors.get("reference"), "errors": errors, "folder": task["out_dir"]})
    return row


def earlier_run(task: dict) -> tuple[RunSummary | None, str | None]:
    """(the summary of a completed earlier run of this very point or None, a line on an earlier run found
    `running`: still running, or left so by a process that is gone)."""
    out = Path(task["out_dir"])
    try:
        summary = read_summary(out)
    except ResultsError:
        return None, None
    if not summary.completed:
        return None, run_status(out, summary)
    return completed_summary(task, summary), None


def completed_summary(task: dict, summary: RunSummary | None = None) -> RunSummary | None:
    """The summary of a completed earlier run of this very point, else None."""
    out = Path(task["out_dir"])
    if summary is None:
        try:
            summary = read_summary(out)
        except ResultsError:
            return None
    if not summary.completed:
        return None
    try:
        identity = json.loads((out / "point.json").read_text())
    except FileNotFoundError:
        identity = None
    except (OSError, ValueError):
        return None
    if identity is not None and identity != _identity(task):
        return None
    return summary


# --------------------------------------------------------------------------- execution
def _init_worker(threads: int | None):
    # the terminal's Ctrl-C reaches every process of the group: a worker leaves it to the parent, which
    # tells the running runs to stop with SIGTERM (their handlers then end them after the step)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if threads:
        numba.set_num_threads(max(1, min(int(threads), numba.config.NUMBA_NUM_THREADS)))


def failed_row(task: dict, message: str) -> dict:
    return row_of(task, None, " ".join(message.split()))


def execute(tasks: list[dict], workers: int = 1, scheduler: str | None = None, dask_cluster: bool = False,
            on_row=None) -> list[dict]:
    """Run the tasks; rows in task order. Locally in `workers` processes (in this process for 1),
    or on a Dask cluster (`scheduler` address, or `dask_cluster`: the configured scheduler or a
    local one). KeyboardInterrupt propagates after the pending runs are cancelled; the rows of
    what finished are in the exception's `rows` attribute."""
    rows: dict[int, dict] = {}

    def done(i, row):
        rows[i] = row
        if on_row is not None:
            on_row(row, len(rows), len(tasks))
        if row["status"].startswith("interrupted"):    # Ctrl-C reached the run: stop the sweep
            raise KeyboardInterrupt

    try:
        if scheduler or dask_cluster:
            _execute_dask(tasks, workers, scheduler, done)
        elif workers <= 1 or len(tasks) <= 1:
            for i, task in enumerate(tasks):
                done(i, run_point(task))
        else:
            _execute_pool(tasks, workers, done)
    except KeyboardInterrupt as err:
        err.rows = [rows.get(i) for i in range(len(tasks))]
        raise
    return [rows[i] for i in range(len(tasks))]


def _execute_pool(tasks, workers, done):
    threads = tasks[0].get("threads") if tasks else None
    pool = ProcessPoolExecutor(max_workers=min(workers, len(tasks)), mp_context=multiprocessing.get_context("spawn"),
                               initializer=_init_worker, initargs=(threads,))
    futures = {}
    try:
        futures = {pool.submit(run_point, task): i for i, task in enumerate(tasks)}
        for fut in as_completed(futures):
            i = futures[fut]
            try:
                row = fut.result()
            except BrokenProcessPool:
                row = failed_row(tasks[i], "failed: the worker process died (out of memory?)")
            except Exception as err:
                row = failed_row(tasks[i], f"failed: {type(err).__name__}: {err}")
            done(i, row)
    except KeyboardInterrupt:
        # the running runs end after their step as interrupted (SIGTERM: a worker that already has the
        # terminal's SIGINT is not made to stop at once by a second one), the others are cancelled
        running = list((getattr(pool, "_processes", None) or {}).values())
        for fut in futures:
            fut.cancel()   # the ones not started
        for proc in running:
            try:
                os.kill(proc.pid, signal.SIGTERM)
            except OSError:
                pass
        pool.shutdown(wait=True, cancel_futures=True)
        for fut, i in futures.items():   # what the stopped runs report goes in the tables
            if fut.done() and not fut.cancelled() and fut.exception() is None:
                try:
                    done(i, fut.result())
                except KeyboardInterrupt:
                    pass
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _execute_dask(tasks, workers, scheduler, done):
    try:
        import distributed   # optional (the cluster extra): imported only when a sweep asks for Dask
    except ImportError:
        raise SweepError("--scheduler / --dask-cluster need dask.distributed: "
                         "pip install 'shallowsim[cluster]'") from None
    cluster = None
    where = f"--scheduler {scheduler}" if scheduler else "--dask-cluster"
    try:
        if scheduler:
            client = distributed.Client(scheduler, timeout="20s")
        else:
            import dask   # optional, as above
            address = dask.config.get("scheduler-address", None)
            if address:
                client = distributed.Client(address, timeout="20s")
            else:
                cluster = distributed.LocalCluster(n_workers=workers, threads_per_worker=1, dashboard_address=None)
                client = distributed.Client(cluster)
    except (OSError, TimeoutError, ValueError) as err:
        raise SweepError(f"{where}: cannot connect to the Dask scheduler ({' '.join(str(err).split())})") from None
    token = uuid.uuid4().hex[:8]
    futures = {}
    try:
        for i, task in enumerate(tasks):
            futures[client.submit(run_point, task, key=f"shallowsim-{token}-{i}", pure=False, retries=0)] = i
        for fut in distributed.as_completed(list(futures)):
            i = futures[fut]
            try:
                row = fut.result()
            except Exception as err:  # a worker lost or a task error: reported in the row
                row = failed_row(tasks[i], f"failed: {type(err).__name__}: {err}")
            done(i, row)
    except KeyboardInterrupt:
        client.cancel(list(futures))
        raise
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def run_sweep(spec: SweepSpec, workers: int | None = None, threads: int | None = None,
              scheduler: str | None = None, dask_cluster: bool = False, resume: bool = False,
              on_row=None, points: list[Point] | None = None) -> SweepResult:
    """Run the sweep (or what `resume` finds missing), write sweep.csv / sweep.json, return the result."""
    points = points if points is not None else expand(spec)
    out = Path(spec.out_dir)
    lock = lock_folder(out, "sweep folder")   # two sweeps in one folder would write each other's tables
    try:
        return _run_sweep(spec, points, out, workers, threads, scheduler, dask_cluster, resume, on_row)
    finally:
        lock.release()


def _run_sweep(spec, points, out, workers, threads, scheduler, dask_cluster, resume, on_row) -> SweepResult:
    cache_dir = Path(os.environ.get("SHALLOWSIM_CACHE") or out / ".reference_cache")
    workers = workers or spec.workers or os.cpu_count() or 1
    if threads is None:
        threads = 1 if (workers > 1 or scheduler or dask_cluster) else None
    tasks = [_task(spec, p, threads, cache_dir) for p in points]

    _prepare_references(points, cache_dir)
    rows: list[dict | None] = [None] * len(tasks)
    todo = []
    messages = []
    for i, task in enumerate(tasks):
        summary, left = earlier_run(task) if resume else (None, None)
        if summary is not None:
            rows[i] = row_of(task, summary, "completed", skipped=True)
        else:
            todo.append(i)
            if left is not None:
                messages.append(f"resume: run {task['name']} {left}" + ("; running it again" if "gone" in left else ""))
    if not (scheduler or dask_cluster):
        _check_memory_at_once([points[i] for i in todo], workers)
    if resume:
        messages.append(f"resume: {len(tasks) - len(todo)} of {len(tasks)} runs already completed, "
                        f"running {len(todo)}")
    interrupted = False
    try:
        new = execute([tasks[i] for i in todo], workers, scheduler, dask_cluster, on_row)
    except KeyboardInterrupt as err:
        new = getattr(err, "rows", [None] * len(todo))
        interrupted = True
    for i, row in zip(todo, new):
        rows[i] = row if row is not None else failed_row(tasks[i], "not run (interrupted)")
    if spec.file_reference is not None:
        _file_reference_norms(spec, rows)
    orders = observed_orders(rows, list(spec.vary))
    csv_path, json_path = write_tables(spec, rows, orders)
    result = SweepResult(spec, rows, orders, csv_path, json_path, interrupted, messages)
    if interrupted:
        raise SweepInterrupted(result)
    return result


def _check_memory_at_once(points: list[Point], workers: int) -> None:
    """The `workers` largest runs side by side must fit in this machine's memory."""
    estimates = sorted((p.case.memory for p in points if p.case is not None and p.case.memory is not None),
                       key=lambda e: e.total, reverse=True)[:max(1, workers)]
    if len(estimates) < 2 or estimates[0].available is None:
        return
    need = sum(e.total for e in estimates)
    if need > estimates[0].available:
        _fail("--workers", f"{len(estimates)} runs at once need about {need / 2 ** 30:.3g} GB, more than the "
              f"{estimates[0].available / 2 ** 30:.3g} GB available; use fewer workers")


class SweepInterrupted(KeyboardInterrupt):
    """Ctrl-C during a sweep: the tables of what finished are written; `result` holds them."""

    def __init__(self, result: SweepResult):
        super().__init__("sweep interrupted")
        self.result = result


def _prepare_references(points: list[Point], cache_dir: Path) -> None:
    """Compute the radial reference once per parameter set, into the cache the workers read."""
    done = set()
    previous = os.environ.get("SHALLOWSIM_CACHE")
    os.environ["SHALLOWSIM_CACHE"] = str(cache_dir)
    try:
        for p in points:
            case = p.case
            if case is None or case.reference is None or case.reference.kind != "radial":
                continue
            key = (json.dumps(case.reference.params, sort_keys=True), case.time.end, case.g)
            if key not in done:
                radial_solution(case, case.time.end)
                done.add(key)
    finally:
        if previous is None:
            os.environ.pop("SHALLOWSIM_CACHE", None)
        else:
            os.environ["SHALLOWSIM_CACHE"] = previous


# --------------------------------------------------------------------------- file references, orders
def _group_key(row: dict, keys: list[str]) -> tuple:
    return tuple(format_value(row.get(k)) for k in keys if k not in RESOLUTION_KEYS)


def _file_reference_norms(spec: SweepSpec, rows: list[dict]) -> None:
    keys = list(spec.vary)
    reference_of: dict[tuple, str] = {}
    if spec.file_reference == "finest":
        for row in rows:
            if row["status"] != "completed" or row.get("spacing") is None:
                continue
            g = _group_key(row, keys)
            best = reference_of.get(g)
            if best is None or row["spacing"] < next(r["spacing"] for r in rows if r["folder"] == best):
                reference_of[g] = row["folder"]
    cache: dict[str, object] = {}
    for row in rows:
        for norm in NORMS:
            row[norm] = None
        ref_dir = reference_of.get(_group_key(row, keys)) if spec.file_reference == "finest" else spec.file_reference
        row["reference"] = f"file:{ref_dir}" if ref_dir else "file: (no completed run)"
        row["is_reference"] = ref_dir == row["folder"]
        if row["status"] != "completed" or ref_dir is None or row["is_reference"]:
            continue
        try:
            snap = read_snapshot(row["folder"])
            ref = read_snapshot(ref_dir, time=snap.time)
            if abs(ref.time - snap.time) > 1e-6 * max(1.0, abs(snap.time)):
                row["status"] = f"failed: reference {ref_dir} has no output at t = {snap.time:g}"
                continue
            sample = cache.get((ref_dir, ref.time))
            if sample is None:
                sample = cache[(ref_dir, ref.time)] = interpolator(ref)
            row.update(norms(snap.depth - sample(snap.position), snap.area))
        except ResultsError as err:
            row["status"] = f"failed: {err}"


def observed_orders(rows: list[dict], keys: list[str]) -> list[dict]:
    """Per group of the non-resolution varied keys: the fitted order of each norm against spacing."""
    groups: dict[tuple, list] = {}
    for row in rows:
        groups.setdefault(_group_key(row, keys), []).append(row)
    out = []
    for g, members in groups.items():
        usable = [r for r in members if r["status"] == "completed" and not r.get("is_reference")
                  and r.get("spacing")]
        entry = {"group": {k: members[0].get(k) for k in keys if k not in RESOLUTION_KEYS},
                 "runs": len(usable), "spacings": [r["spacing"] for r in usable]}
        for norm in NORMS:
            pts = [(r["spacing"], r[norm]) for r in usable
                   if r.get(norm) is not None and math.isfinite(r[norm]) and r[norm] > 0]
            entry[norm] = observed_order(*zip(*pts)) if len({s for s, _ in pts}) >= 2 else None
        out.append(entry)
    return out


# --------------------------------------------------------------------------- tables
def _columns(keys: list[str]) -> list[str]:
    return ["run", *keys, *ROW_COLUMNS]


def write_tables(spec: SweepSpec, rows: list[dict], orders: list[dict]) -> tuple[Path, Path]:
    out = Path(spec.out_dir)
    cols = _columns(list(spec.vary))
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(cols)
    for row in rows:
        writer.writerow(["" if row.get(c) is None else
                         (format_value(row[c]) if c in spec.vary else
                          repr(row[c]) if isinstance(row[c], float) else row[c]) for c in cols])
    csv_path, json_path = out / "sweep.csv", out / "sweep.json"
    atomic_write_text(csv_path, buf.getvalue())
    write_json(json_path, {
        "sweep": {"name": spec.name, "case": str(spec.case_path), "method": spec.method,
                  "set": spec.fixed, "vary": spec.vary, "description": spec.description,
                  "reference": spec.reference if spec.file_reference is None else
                  ("finest" if spec.file_reference == "finest" else f"file:{spec.file_reference}")},
        "columns": cols, "rows": rows, "orders": orders,
        "written": time.strftime("%Y-%m-%dT%H:%M:%S")})
    return csv_path, json_path


def _cell(value, column: str = "") -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else ""
    if isinstance(value, float):
        if column == "wall_seconds":
            return f"{value:.2f}"
        if column in ("volume_relative_change", "particle_steps_per_second") or column in NORMS:
            return f"{value:.3e}"
    return format_value(value)


def format_table(result: SweepResult) -> str:
    keys = list(result.spec.vary)
    shown = [*keys, "status", "particles", "steps", "wall_seconds", "particle_steps_per_second",
             "volume_relative_change", *NORMS]
    heads = [*keys, "status", "particles", "steps", "wall s", "p-steps/s", "volume chg", *NORMS]
    table = [heads] + [[_cell(r.get(c), c) if c != "status" else
                        (r["status"] if len(r["status"]) <= 40 else r["status"][:37] + "...")
                        + (" (kept)" if r.get("skipped") else "") + (" (ref)" if r.get("is_reference") else "")
                        for c in shown] for r in result.rows]
    lines = _align(table)
    lines.append("")
    group_keys = [k for k in keys if k not in RESOLUTION_KEYS]
    order_table = [[*group_keys, "runs", *(f"order {n}" for n in NORMS)]]
    for o in result.orders:
        order_table.append([*(format_value(o["group"].get(k)) for k in group_keys), str(o["runs"]),
                            *("-" if o[n] is None else f"{o[n]:.3f}" for n in NORMS)])
    lines.append("observed order (least-squares slope of log error against log spacing):")
    lines += _align(order_table)
    return "\n".join(lines)


def _align(table: list[list[str]]) -> list[str]:
    widths = [max(len(row[i]) for row in table) for i in range(len(table[0]))]
    return ["  ".join(cell.rjust(w) if i else cell.ljust(w) for i, (cell, w) in enumerate(zip(row, widths))).rstrip()
            for row in table]
