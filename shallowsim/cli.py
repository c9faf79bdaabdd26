"""Command-line interface: `shallowsim run | check | sweep | plot | cases`. Click commands only; no numerics here.

Exit statuses: 0 completed, 1 the run failed (numerically, or writing its outputs), 2 bad input (one
line naming the key), 128 + the signal when a signal stopped it (130 SIGINT, 143 SIGTERM).
"""
from __future__ import annotations

import os
import shutil
import signal
import sys
import time
from pathlib import Path

import click

from . import catalog
from .durations import hms
from .errors import CaseError
from .interrupts import stop_on_signals

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT, EXIT_INTERRUPTED = 0, 1, 2, 130


def _bad_input(err: Exception | str):
    click.echo(f"error: {err}", err=True)
    sys.exit(EXIT_BAD_INPUT)


def _interrupted(where: str, status: int = EXIT_INTERRUPTED):
    click.echo(f"\ninterrupted {where}", err=True)
    sys.exit(status)


def _notice(signum: int) -> None:
    """Said when the first stop signal arrives (in the main thread, between two bytecodes)."""
    name = signal.Signals(signum).name
    click.echo(f"\n{name}: stopping after the current step (send it again to stop at once)", err=True)


def _load(case_arg: str, overrides, method):
    from .api import load_case   # the solver stack (numba, scipy) loads here, not for --help or `cases`
    case = load_case(case_arg, list(overrides), method)
    for warning in case.warnings:
        click.echo(f"warning: {warning}", err=True)
    return case


class Progress:
    """Simulated time, step, dt and ETA on one refreshed line (a line per 10 % when not a terminal).

    The ETA is measured from the end of the first steps (`settle` of them), so the start-up and the
    first compilation of the kernels do not count; until then it shows --:--."""

    def __init__(self, end: float, enabled: bool, clock=time.perf_counter, settle: int = 3):
        self.end = end
        self.enabled = enabled
        self.tty = sys.stderr.isatty()
        self.clock = clock
        self.settle = settle
        self.origin = None          # (wall, simulated time) once the first steps are done
        self.last = 0.0
        self.last_decile = -1
        self.shown = False          # a refreshed line is on the terminal

    def eta(self, now: float, t: float, step: int) -> float:
        if self.origin is None:
            if step >= self.settle:
                self.origin = (now, t)
            return float("nan")
        wall0, t0 = self.origin
        if t <= t0:
            return float("nan")
        return (now - wall0) * (self.end - t) / (t - t0)

    def __call__(self, t: float, end: float, step: int, dt: float) -> None:
        if not self.enabled:
            return
        now = self.clock()
        frac = min(t / end, 1.0)
        eta = self.eta(now, t, step)
        if self.tty:
            if now - self.last < 0.2 and frac < 1.0:
                return
        else:
            decile = int(frac * 10)
            if decile == self.last_decile:
                return
            self.last_decile = decile
        self.last = now
        width = 24
        bar = "#" * int(frac * width) + "-" * (width - int(frac * width))
        line = (f"t = {t:10.4f} / {end:g} s  step {step:7d}  dt {dt:.3e} s  [{bar}] {100 * frac:5.1f}%  "
                f"ETA {hms(eta)}")
        click.echo(("\r" + line) if self.tty else line, nl=not self.tty, err=True)
        self.shown = self.tty

    def warning(self, message: str) -> None:
        """A warning on its own line (below the refreshed progress line on a terminal)."""
        if self.shown:
            click.echo("", err=True)
            self.shown = False
        click.echo(f"warning: {message}", err=True)

    def close(self):
        if self.enabled and self.tty and self.shown:
            click.echo("", err=True)
            self.shown = False


class _Commands(click.Group):
    """click's group, with its usage errors on one line (`error: --threads: 0 is not in the range ...`) and
    no traceback for Ctrl-C outside a run or a closed pipe (`shallowsim cases | head`)."""

    def main(self, args=None, prog_name=None, **extra):
        try:
            return super().main(args, prog_name, standalone_mode=False, **extra)
        except click.exceptions.Exit as stop:
            sys.exit(stop.exit_code)
        except click.UsageError as err:
            command = f" {err.ctx.command_path.split(' ', 1)[1]}" if err.ctx and " " in err.ctx.command_path else ""
            click.echo(f"error: {_usage_message(err)} (see shallowsim{command} --help)", err=True)
            sys.exit(EXIT_BAD_INPUT)
        except click.Abort:
            _interrupted("")
        except KeyboardInterrupt:
            _interrupted("")
        except BrokenPipeError:   # the reader went away (`shallowsim cases | head -1`): nothing more to say
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())   # so the exit's flush cannot fail
            sys.exit(EXIT_OK)


def _usage_message(err: click.UsageError) -> str:
    message = " ".join(err.format_message().split())
    param = getattr(err, "param", None)
    if isinstance(err, click.BadParameter) and param is not None and not isinstance(err, click.MissingParameter):
        name = param.opts[0] if getattr(param, "opts", None) else param.name
        message = message.split(": ", 1)[-1] if message.startswith("Invalid value") else message
        return f"{name}: {message}"
    return message[0].lower() + message[1:] if message else "usage error"


@click.group(cls=_Commands, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="shallowsim")
def main():
    """shallowsim: Lagrangian shallow-water simulations (SPH and NVM) from YAML case files."""


_set_option = click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE",
                           help="Override a case key by dotted path, value parsed as YAML "
                                "(e.g. --set particles.spacing=0.5). Repeatable.")
_method_option = click.option("--method", default=None, metavar="NAME",
                              help="Override the case's method (sph, nvm or any registered method).")


@main.command()
@click.argument("case")
@click.option("--out", "out_dir", type=click.Path(file_okay=False), default=None,
              help="Output folder (default runs/<case name>/).")
@_method_option
@_set_option
@click.option("--threads", type=click.IntRange(1, 1024), default=None, help="Numba threads (default: all cores).")
@click.option("--quiet", is_flag=True, help="No progress bar or summary.")
def run(case, out_dir, method, overrides, threads, quiet):
    """Run CASE (a YAML file or a bundled case name) and write VTU/PVD, XDMF and summary.json."""
    with stop_on_signals(_notice) as stop:   # from here on a signal ends the run between two steps
        from . import api   # after click has parsed the command line: --help stays fast
        from .rundir import lock_folder   # with the solver stack, as above
        if threads:
            numba_threads(threads)
        try:
            case_obj = _load(case, overrides, method)
            out = Path(out_dir) if out_dir else Path("runs") / case_obj.name
            lock = lock_folder(out)   # one run per folder: before seeding, so a second run is refused at once
        except CaseError as err:
            _bad_input(err)
        except KeyboardInterrupt:
            _interrupted("before the run started")
        try:
            _warn_took_over(lock, out)
            _warn_disk(case_obj, out)
            try:
                prepared = api.prepare(case_obj)
            except CaseError as err:
                _bad_input(err)
            except KeyboardInterrupt:
                _interrupted("before the run started")
            if stop.requested:
                _interrupted(f"by {stop.name} before the run started", stop.exit_status)
            title = (f"{case_obj.name}: {case_obj.method.upper()}, {prepared.state.n} particles, "
                     f"t_end = {case_obj.time.end:g} s -> {out}/")
            summary = _execute(title, case_obj.time.end, quiet, out,
                               lambda progress: api.run(prepared, out, on_progress=progress,
                                                        on_warning=progress.warning).summary)
        finally:
            lock.release()
    _finish(summary, out, quiet)


@main.command()
@click.argument("run_dir", type=click.Path(exists=True, file_okay=False))
@_set_option
@click.option("--threads", type=click.IntRange(1, 1024), default=None, help="Numba threads (default: all cores).")
@click.option("--quiet", is_flag=True, help="No progress bar or summary.")
def resume(run_dir, overrides, threads, quiet):
    """Continue the run in RUN_DIR from its newest checkpoint (time.checkpoint_interval writes them);
    --set may change time.end, the output and checkpoint intervals and checks."""
    with stop_on_signals(_notice) as stop:
        from . import api   # the solver stack loads after argument parsing
        from .rundir import lock_folder   # with the solver stack, as above
        if threads:
            numba_threads(threads)
        out = Path(run_dir)
        try:
            lock = lock_folder(out)   # before reading the checkpoint: a run still writing there is refused
        except CaseError as err:
            _bad_input(err)
        try:
            _warn_took_over(lock, out)
            try:
                case_obj, checkpoint = api.read_resume(out, list(overrides))
            except CaseError as err:
                _bad_input(err)
            if stop.requested:
                _interrupted(f"by {stop.name} before the run resumed", stop.exit_status)
            title = (f"{case_obj.name}: {case_obj.method.upper()}, {checkpoint.state.n} particles, from the "
                     f"checkpoint at t = {checkpoint.time:g} s to {case_obj.time.end:g} s -> {out}/")
            summary = _execute(title, case_obj.time.end, quiet, out,
                               lambda progress: api.resume(out, on_progress=progress, on_warning=progress.warning,
                                                           loaded=(case_obj, checkpoint)).summary)
        finally:
            lock.release()
    _finish(summary, out, quiet)


def _execute(title: str, end: float, quiet: bool, out: Path, start):
    """Run `start(progress)` with a progress line, turning what escapes the time loop into exits."""
    if not quiet:
        click.echo(title, err=True)
    progress = Progress(end, not quiet)
    try:
        return start(progress)
    except CaseError as err:
        progress.close()
        _bad_input(err)
    except OSError as err:
        progress.close()
        click.echo(f"error: writing outputs in {out}/ failed: {err.strerror or err}"
                   + (f" ({err.filename})" if err.filename else ""), err=True)
        sys.exit(EXIT_FAILED)
    except KeyboardInterrupt:   # outside the time loop (which catches its own), e.g. while writing
        progress.close()
        _interrupted("while writing outputs")
    finally:
        progress.close()


def _finish(summary, out: Path, quiet: bool):
    """The summary on the console and the exit status of a run."""
    if not quiet:
        _print_summary(summary, out)
    if summary.completed:
        sys.exit(EXIT_OK)
    click.echo(f"error: {summary.status_line}", err=True)
    if summary.status == "interrupted":
        sys.exit(128 + signal.Signals[summary.stop_signal].value if summary.stop_signal in signal.Signals.__members__
                 else EXIT_INTERRUPTED)
    sys.exit(EXIT_FAILED)


def _warn_took_over(lock, out: Path) -> None:
    """Say that the folder's lock was left by a run that is gone (killed or crashed) and is ours now."""
    from .rundir import describe_owner   # with the solver stack, loaded by the caller
    if lock.took_over:
        click.echo(f"warning: --out {out}: took over the lock left by a run that is gone "
                   f"({describe_owner(lock.took_over)})", err=True)


def _warn_disk(case_obj, out: Path) -> None:
    """Say before the run when its outputs will not fit on the disk (it would stop when the disk fills)."""
    from .case import describe_bytes   # with the solver stack, loaded by the caller
    try:
        free = shutil.disk_usage(out).free
    except OSError:
        return
    need = case_obj.memory.disk if case_obj.memory is not None else 0.0
    if need > free:
        click.echo(f"warning: --out {out}: the outputs need about {describe_bytes(need)}, the disk has "
                   f"{describe_bytes(free)} free; the run will stop when it is full (fewer outputs: "
                   "time.output_interval)", err=True)


def numba_threads(threads: int) -> None:
    """Use `threads` numba threads for the rest of the process (capped at what numba started with)."""
    import numba   # with the solver stack, after argument parsing
    numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))


def _print_summary(s, out: Path) -> None:
    rate = s.particle_steps_per_second
    lines = [f"status: {s.status_line}",
             f"steps: {s.steps}, simulated {s.end_time:g} s in {s.wall_seconds:.2f} s wall"
             + (f" ({rate:.3g} particle-steps/s)" if rate else "")]
    if s.open_flow is not None and s.volume_balance is not None:
        # with open edges the change is mostly what came in and went out: the balance is what matters
        lines.append(f"water volume: {s.initial_volume:.10g} -> {s.final_volume:.10g}, in "
                     f"{s.open_flow.get('volume_in', 0.0):.10g}, out {s.open_flow.get('volume_out', 0.0):.10g}, "
                     f"balance {s.volume_balance:.3g} (relative {s.volume_error:.2e})")
    else:
        lines.append(f"water volume: {s.initial_volume:.10g} -> {s.final_volume:.10g} "
                     f"(relative change {s.volume_relative_change:.2e})")
    if s.warnings:
        lines.append(f"warnings: {len(s.warnings)} (in summary.json)")
    for key, val in s.errors.items():
        if isinstance(val, (float, int, str)):   # the per-output history stays in summary.json
            lines.append(f"{key}: {val:.5g}" if isinstance(val, float) else f"{key}: {val}")
    lines.append(f"outputs: {out / (s.case + '.pvd')}, {out / (s.case + '.xdmf')}, {out / 'summary.json'}")
    click.echo("\n".join(lines), err=True)


@main.command()
@click.argument("case")
@_method_option
@_set_option
def check(case, method, overrides):
    """Validate CASE and print what would run, without running it."""
    with stop_on_signals() as stop:   # a signal while seeding ends the check once the seeding is done
        from . import api   # after click has parsed the command line: --help stays fast
        try:
            case_obj = _load(case, overrides, method)
            prepared = api.prepare(case_obj)
        except CaseError as err:
            _bad_input(err)
        except KeyboardInterrupt:
            _interrupted("during the check")
    if stop.requested:
        _interrupted(f"by {stop.name} during the check", stop.exit_status)
    from .case import describe_bytes   # with the solver stack, loaded above
    c, st = case_obj, prepared.state
    lo, hi = c.domain.bounds
    times = c.time.output_times()
    dt = api.first_dt(prepared)
    extent = f"[{lo[0]:g}, {hi[0]:g}]" if c.dim == 1 else f"[{lo[0]:g}, {hi[0]:g}] x [{lo[1]:g}, {hi[1]:g}]"
    rows = [("case", c.name), ("description", c.description or "-"), ("method", c.method),
            ("dimension", f"{c.dim}D, domain {extent}, {'length' if c.dim == 1 else 'area'} {c.domain.area:g}"),
            ("particles", f"{int(st.fluid.sum())} ({c.particles.layout} layout, spacing {c.particles.spacing:.6g} m)"
             + (f" + {st.n - int(st.fluid.sum())} in the buffers beyond open edges" if not st.fluid.all() else "")),
            ("water volume", f"{st.total_volume:.10g}"),
            ("time step", (f"fixed {c.time.dt:g} s" if c.time.dt is not None else
                           f"CFL {c.time.cfl:g}, first dt {dt:.4g} s") + f", integrator {c.time.integrator}"),
            ("outputs", f"{len(times)} " + (f"(every {c.time.output_interval:g} s to {c.time.end:g} s)"
                                            if c.time.output_interval is not None else
                                            f"(at t = {_list_times(times)} s)")
             + (f", about {describe_bytes(c.memory.disk)} on disk" if c.memory is not None else ""))]
    rows.append((c.method, prepared.method.describe()))
    for edge in c.domain.open_edges:   # which edge is which: the numbering is the case file's
        a, b = (c.domain.vertices[0], c.domain.vertices[1]) if c.dim == 1 else \
            (c.domain.edges()[edge.index][0], c.domain.edges()[edge.index][1])
        where = f"x = {c.domain.vertices[edge.index, 0]:g}" if c.dim == 1 else \
            f"({a[0]:g}, {a[1]:g}) to ({b[0]:g}, {b[1]:g})"
        rows.append((edge.name, f"{edge.kind}, {where}"))
    probes = c.probes
    if not probes.empty:
        rows.append(("probes", f"{len(probes.gauges)} gauges, {len(probes.sections)} sections"
                     + (f", envelopes every {probes.envelope.spacing:g} m" if probes.envelope else "")))
    if c.reference is not None:
        rows.append(("reference", c.reference.kind))
    if c.memory is not None:
        rows.append(("memory", c.memory.describe()))
    ck = c.checks
    rows.append(("checks", (f"stop above {ck.max_speed:g} m/s" if ck.max_speed is not None else
                            f"stop above {ck.speed_factor:g} x the fastest initial signal")
                 + (f", on {100 * ck.energy_growth:g} % energy growth" if ck.energy_growth is not None
                    and not c.domain.open_edges else "")
                 + (f", when dt falls below {ck.dt_failure:g} x its first value (warn at {ck.dt_warning:g})"
                    if c.time.dt is None else "")))
    width = max(len(k) for k, _ in rows)
    for k, v in rows:
        click.echo(f"{k:>{width}}: {v}")


def _list_times(times) -> str:
    shown = [f"{t:g}" for t in times]
    return ", ".join(shown if len(shown) <= 8 else shown[:4] + ["..."] + shown[-3:])


_terminated = []


def _terminate_as_interrupt(signum, frame):
    _terminated.append(signum)
    raise KeyboardInterrupt


@main.command()
@click.argument("sweep_file", metavar="SWEEP")
@click.option("--vary", multiple=True, metavar="KEY=V1,V2,...",
              help="Vary a case key over values (e.g. --vary particles.spacing=4,2,1). Repeatable: "
                   "the runs are the cartesian product.")
@_method_option
@_set_option
@click.option("--reference", default=None, metavar="NAME",
              help="stoker | ritter | bump | lake_at_rest | radial | file:RUN_DIR | finest "
                   "(default: the sweep file's, else the case's).")
@click.option("--out", "out_dir", type=click.Path(file_okay=False), default=None,
              help="Sweep folder (default runs/<sweep name>/); one sub-folder per run.")
@click.option("--workers", type=click.IntRange(1, 4096), default=None,
              help="Parallel runs (default: the cores).")
@click.option("--threads", type=click.IntRange(1, 1024), default=None,
              help="Numba threads per run (default 1 with several workers, else all cores).")
@click.option("--scheduler", default=None, metavar="tcp://HOST:PORT",
              help="Send the runs to this Dask distributed scheduler (pip install 'shallowsim[cluster]').")
@click.option("--dask-cluster", is_flag=True,
              help="Use Dask: the configured scheduler (DASK_SCHEDULER_ADDRESS), else a local cluster.")
@click.option("--resume", is_flag=True, help="Skip runs whose folder holds a completed summary.json.")
@click.option("--quiet", is_flag=True, help="No per-run progress lines.")
def sweep(sweep_file, vary, method, overrides, reference, out_dir, workers, threads, scheduler, dask_cluster,
          resume, quiet):
    """Run a convergence sweep: SWEEP is a sweep file, or a case with --vary; writes sweep.csv / sweep.json."""
    # the parent only waits on its workers: SIGTERM ends the sweep as Ctrl-C does (the running runs
    # are told to stop, the tables of what finished are written)
    previous = signal.signal(signal.SIGTERM, _terminate_as_interrupt)
    try:
        _sweep(sweep_file, vary, method, overrides, reference, out_dir, workers, threads, scheduler, dask_cluster,
               resume, quiet)
    finally:
        signal.signal(signal.SIGTERM, previous)


def _sweep(sweep_file, vary, method, overrides, reference, out_dir, workers, threads, scheduler, dask_cluster,
           resume, quiet):
    from . import sweep as sweeps   # the solver stack loads after argument parsing
    try:
        spec = sweeps.load_sweep(sweep_file, vary, overrides, method, reference, out_dir, workers)
        runs = sweeps.run_count(spec)
        if runs > 100 and not quiet:   # validating each run takes a moment: say so
            click.echo(f"sweep {spec.name}: validating {runs} runs ...", err=True)
        points = sweeps.expand(spec, check_memory=not (scheduler or dask_cluster))
    except CaseError as err:
        _bad_input(err)
    except KeyboardInterrupt:
        _interrupted("before the sweep started")
    n_workers = workers or spec.workers or os.cpu_count() or 1
    if not quiet:
        where = f"Dask scheduler {scheduler}" if scheduler else "Dask" if dask_cluster else \
            f"{min(n_workers, len(points))} worker process{'es' if min(n_workers, len(points)) > 1 else ''}"
        click.echo(f"sweep {spec.name}: {len(points)} runs of {spec.case_path.name} on {where} -> {spec.out_dir}/",
                   err=True)

    def on_row(row, done, total):
        if not quiet:
            wall = f" in {row['wall_seconds']:.1f} s" if row.get("wall_seconds") else ""
            click.echo(f"[{done}/{total}] {row['run']}: {row['status']}{wall}", err=True)

    try:
        result = sweeps.run_sweep(spec, workers=n_workers, threads=threads, scheduler=scheduler,
                                  dask_cluster=dask_cluster, resume=resume, on_row=on_row, points=points)
    except sweeps.SweepInterrupted as stop:
        click.echo(sweeps.format_table(stop.result))
        _interrupted(f"(finished runs are in {stop.result.csv_path}; rerun with --resume)",
                     128 + signal.SIGTERM if _terminated else EXIT_INTERRUPTED)
    except CaseError as err:
        _bad_input(err)
    except OSError as err:
        click.echo(f"error: writing the sweep in {spec.out_dir}/ failed: {err.strerror or err}", err=True)
        sys.exit(EXIT_FAILED)
    for message in result.messages:
        click.echo(message, err=True)
    click.echo(sweeps.format_table(result))
    click.echo(f"\n{result.csv_path}, {result.json_path}", err=True)
    failed = [r["run"] for r in result.rows if r["status"] != "completed"]
    if failed:
        click.echo(f"error: {len(failed)} of {len(result.rows)} runs did not complete: {', '.join(failed)}", err=True)
        sys.exit(EXIT_FAILED)
    sys.exit(EXIT_OK)


@main.command()
@click.argument("run_dir", type=click.Path(exists=True, file_okay=False))
@click.option("--out", "out_dir", type=click.Path(file_okay=False), default=None,
              help="Folder for the PNGs (default: RUN_DIR).")
@click.option("--times", default=None, metavar="T1,T2,...",
              help="Output times of the depth profiles (nearest written; default: four across the run).")
@click.option("--case", "case_arg", default=None,
              help="The run's case, for its reference (default: RUN_DIR/case.yaml, else the bundled case).")
@click.option("--size", default="1200x700", metavar="WxH", help="Image size in pixels.")
@click.option("--animate", is_flag=True, help="Also animation.gif: the plan view at every output time (2D runs).")
def plot(run_dir, out_dir, times, case_arg, size, animate):
    """Write PNGs of a run (depth profiles against the reference, plan view) or a sweep (convergence)."""
    from . import plot as plots   # VTK loads only for pictures
    from .rundir import run_status   # with the plots, as above
    from .summary import read_summary   # with the plots, as above
    try:
        if (Path(run_dir) / "summary.json").exists():
            state = run_status(Path(run_dir), read_summary(Path(run_dir)))
            if state is not None:
                click.echo(f"warning: {run_dir}: the run {state}", err=True)
        width, height = plots.parse_size(size)
        wanted = plots.parse_times(times) if times else None
        case_path = catalog.resolve(case_arg) if case_arg else None
        written = plots.plot(Path(run_dir), Path(out_dir) if out_dir else None, wanted, case_path,
                             (width, height), animate)
    except CaseError as err:
        _bad_input(err)
    except KeyboardInterrupt:
        _interrupted("while plotting")
    for path in written:
        click.echo(str(path))


@main.command(name="cases")
def list_cases():
    """List the bundled cases with a one-line description each."""
    cases = catalog.bundled()
    if not cases:
        click.echo(f"no bundled cases found in {catalog.cases_dir()}", err=True)
        sys.exit(EXIT_FAILED)
    width = max(len(name) for name, _ in cases)
    for name, description in cases:
        click.echo(f"{name:<{width}}  {description}")


if __name__ == "__main__":  # pragma: no cover
    main()
