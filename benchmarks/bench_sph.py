"""SPH step throughput, scaling with N, peak memory, and the ratio to scipy's cKDTree.query_pairs.

    python benchmarks/bench_sph.py [--sizes 1e4 1e5 1e6] [--threads 1 2] [--steps 5]

Each (N, threads) point runs in a fresh process so peak memory is its own. The
particles sit on a square lattice of a 2D dam break (10 m / 1 m, walls all round),
with the source's parameters: Gaussian kernel, kappa = 2, fixed l = 2 dx. One
"SPH step" is one evaluation of the accelerations, i.e. ghosts + neighbour grid +
depth summation + momentum, which is what a velocity-Verlet step costs. The form is
the default (conservative, Monaghan viscosity, no correction) unless the options say otherwise.

Beside the step figure it reports a whole run: the channel dam break (`dambreak_channel`, SPH
with its defaults, flat start, `--run-count` particles, `--run-end` simulated seconds, outputs
written to a temporary folder) and its particle-steps per second of the time loop (outputs,
monitor and Python included; start-up and compilation not), over the step figure at 1e4 and over
one step with SPH's defaults (Wendland C4, variable l, on the same lattice at the run's N: the
work the run's steps do), and the share of the loop its own evaluations took (timed inside the
run: what the loop adds around them is the rest).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import time


def _warm_up(params) -> None:
    """Load the compiled code the measured step runs (its pair loop specialised for these parameters,
    as above pairs.SPECIALISE_ABOVE particles) on 16 particles, so the peak memory is not the compiler's."""
    import numpy as np
    from shallowsim import fields
    from shallowsim.geometry import Domain
    from shallowsim.sph import pairs
    from shallowsim.sph.solver import SPHSolver
    from shallowsim.state import ParticleState
    pos = np.column_stack([np.arange(16.0) % 4 + 0.5, np.arange(16.0) // 4 + 0.5])
    st = ParticleState(2, pos, np.zeros((16, 2)), np.ones(16), np.ones(16), np.zeros(16), np.arange(16))
    dom = Domain(2, np.array([[0, 0], [4, 0], [4, 4], [0, 4]], dtype=float))
    s = SPHSolver(params, dom, fields.Constant(0.0), 9.81, 1.0)
    s.initialise(st)
    limit, pairs.SPECIALISE_ABOVE = pairs.SPECIALISE_ABOVE, 0
    try:
        s.accelerations(st)
    finally:
        pairs.SPECIALISE_ABOVE = limit


def _one(n: int, threads: int, steps: int, form: str, correction: str, viscosity: str,
         defaults: bool = False) -> dict:
    import numba
    import numpy as np
    from scipy.spatial import cKDTree

    from shallowsim.geometry import Domain
    from shallowsim.sph.solver import SPHParameters, SPHSolver
    from shallowsim.state import ParticleState
    from shallowsim import fields

    numba.set_num_threads(threads)
    # area masses: the step costs the same with fitted ones, and the fit (a sparse solve whose LU fallback
    # takes ~20 KB per particle with this kernel's 47 neighbours at 1e5) would be what the peak measured
    if defaults:   # what runs use (Wendland C4, variable l): the work the whole run's steps do
        params = SPHParameters(initial_mass="area", seeding="lattice")
    else:
        params = SPHParameters(kernel="gaussian", smoothing=2.0, kappa=2.0, smoothing_length="fixed",
                               correction=correction, momentum=form, viscosity=viscosity, initial_mass="area",
                               seeding="lattice")
    _warm_up(params)   # load the compiled code before measuring memory
    side = int(round(n ** 0.5))
    dx = 1.0
    length = side * dx
    xs = (np.arange(side) + 0.5) * dx
    px, py = np.meshgrid(xs, xs)
    pos = np.ascontiguousarray(np.column_stack([px.ravel(), py.ravel()]))
    depth0 = np.where(pos[:, 0] < 0.5 * length, 10.0, 1.0)
    n = len(pos)
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    state = ParticleState(2, pos, np.zeros((n, 2)), depth0 * dx * dx, depth0.copy(), np.zeros(n),
                          np.arange(n), g=9.81)
    domain = Domain(2, np.array([[0, 0], [length, 0], [length, length], [0, length]], dtype=float))
    solver = SPHSolver(params, domain, fields.Constant(0.0), 9.81, dx)
    solver.initialise(state)
    solver.accelerations(state)          # compile / warm up
    times = []
    for _ in range(steps):
        t0 = time.perf_counter()
        solver.accelerations(state)
        times.append(time.perf_counter() - t0)
    step = float(np.median(times))
    rss1 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss   # before the k-d tree's own memory
    radius = solver.support * float(np.max(state.arrays["smoothing_length"]))
    kdtree_times = []   # as many calls as steps, and the median of each: one call is as noisy as one step
    for _ in range(steps):
        t0 = time.perf_counter()
        tree = cKDTree(pos)
        pairs = tree.query_pairs(radius, output_type="ndarray")
        kdtree_times.append(time.perf_counter() - t0)
        del tree
    kdtree = float(np.median(kdtree_times))
    return {"N": n, "threads": threads, "step_seconds": step,
            "particle_steps_per_second": n / step, "kdtree_query_pairs_seconds": kdtree,
            "step_over_query_pairs": step / kdtree, "pairs_per_particle": 2 * len(pairs) / n,
            "peak_rss_MB": rss1 / 1024, "bytes_per_particle": (rss1 - rss0) * 1024 / n}


def _whole_run(count: int, threads: int, end: float) -> dict:
    import tempfile

    import numba
    from shallowsim import api
    from shallowsim.case import load_case

    from shallowsim.sph.solver import SPHSolver

    numba.set_num_threads(threads)
    case = load_case("dambreak_channel", [f"particles.count={count}", "initial.depth.ramp=0",
                                          f"time.end={end}", f"time.output_interval={end / 5}"], "sph")
    # the evaluations' own time, timed inside the run: the same work as the loop's, so the loop's other
    # costs show against the method's evaluations of this very run and not against the bench's kernel
    evaluations = {"seconds": 0.0, "count": 0}
    evaluate = SPHSolver.accelerations

    def timed(self, state, velocity=None):
        t0 = time.perf_counter()
        try:
            return evaluate(self, state, velocity)
        finally:
            evaluations["seconds"] += time.perf_counter() - t0
            evaluations["count"] += 1

    SPHSolver.accelerations = timed
    with tempfile.TemporaryDirectory() as out:
        summary = api.run(case, out, threads=threads).summary
    SPHSolver.accelerations = evaluate
    return {"N": int(summary.particles), "threads": threads, "loop_seconds": summary.wall_seconds,
            "particle_steps_per_second": summary.particle_steps_per_second, "steps": summary.steps,
            "evaluation_share": evaluations["seconds"] / summary.wall_seconds,
            "evaluations": evaluations["count"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", nargs="+", type=float, default=[1e4, 1e5, 1e6])
    ap.add_argument("--threads", nargs="+", type=int, default=[1, os.cpu_count() or 1])
    ap.add_argument("--steps", type=int, default=5)
    ap.add_argument("--form", default="conservative", choices=["conservative", "balanced", "source"])
    ap.add_argument("--correction", default="none", choices=["none", "partial", "full"])
    ap.add_argument("--viscosity", default="monaghan", choices=["monaghan", "riemann"])
    ap.add_argument("--run-count", type=int, default=10000, help="particles of the whole run (0: none)")
    ap.add_argument("--run-end", type=float, default=30.0, help="simulated seconds of the whole run (the case's)")
    ap.add_argument("--one", nargs=2, type=int, help=argparse.SUPPRESS)
    ap.add_argument("--run", nargs=2, type=int, help=argparse.SUPPRESS)
    ap.add_argument("--defaults", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--json", help="also write the rows to this file")
    args = ap.parse_args()
    if args.run:
        print(json.dumps(_whole_run(args.run[0], args.run[1], args.run_end)))
        return
    if args.one:
        print(json.dumps(_one(args.one[0], args.one[1], args.steps, args.form, args.correction,
                              args.viscosity, args.defaults)))
        return
    print(f"# machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"python {platform.python_version()}")
    print(f"# form={args.form} viscosity={args.viscosity} correction={args.correction}, "
          "gaussian kappa=2, fixed l = 2 dx")
    header = f"{'N':>9} {'thr':>3} {'step ms':>9} {'particle-steps/s':>17} {'step/query_pairs':>16} " \
             f"{'pairs/part':>10} {'peak MB':>8} {'B/particle':>10}"
    print(header)
    rows = []
    for size in args.sizes:
        for threads in sorted(set(args.threads)):
            out = subprocess.run([sys.executable, __file__, "--one", str(int(size)), str(threads),
                                  "--steps", str(args.steps), "--form", args.form,
                                  "--correction", args.correction, "--viscosity", args.viscosity],
                                 capture_output=True, text=True, check=True)
            row = json.loads(out.stdout.strip().splitlines()[-1])
            rows.append(row)
            print(f"{row['N']:>9} {row['threads']:>3} {row['step_seconds'] * 1e3:>9.1f} "
                  f"{row['particle_steps_per_second']:>17.3e} {row['step_over_query_pairs']:>16.2f} "
                  f"{row['pairs_per_particle']:>10.1f} {row['peak_rss_MB']:>8.0f} "
                  f"{row['bytes_per_particle']:>10.0f}", flush=True)
    if args.run_count > 0:
        print(f"# whole run: dambreak_channel, SPH defaults, {args.run_end:g} s simulated, outputs written; "
              "particle-steps/s of the time loop over the step figure nearest in N (the source's parameters) "
              "and over one step at SPH's defaults (Wendland C4, variable l) at the run's N, the same work")
        for threads in sorted(set(args.threads)):
            out = subprocess.run([sys.executable, __file__, "--one", str(args.run_count), str(threads), "--defaults",
                                  "--steps", str(args.steps)], capture_output=True, text=True, check=True)
            default_step = json.loads(out.stdout.strip().splitlines()[-1])
            out = subprocess.run([sys.executable, __file__, "--run", str(args.run_count), str(threads),
                                  "--run-end", str(args.run_end)], capture_output=True, text=True, check=True)
            row = json.loads(out.stdout.strip().splitlines()[-1])
            steps = [r for r in rows if r.get("threads") == threads]
            near = min(steps, key=lambda r: abs(r["N"] - args.run_count)) if steps else None
            row["over_step_figure"] = row["particle_steps_per_second"] / near["particle_steps_per_second"] \
                if near else None
            row["default_step"] = default_step
            row["over_default_step"] = row["particle_steps_per_second"] / default_step["particle_steps_per_second"]
            rows.append({"whole_run": row})
            share = f"{100 * row['over_step_figure']:.0f} % of the step figure at N={near['N']}, " if near else ""
            print(f"{row['N']:>9} {threads:>3} whole run {row['loop_seconds']:.2f} s loop, {row['steps']} steps: "
                  f"{row['particle_steps_per_second']:.3e} particle-steps/s: {share}"
                  f"{100 * row['over_default_step']:.0f} % of a default step's "
                  f"{default_step['particle_steps_per_second']:.3e} ({default_step['step_seconds'] * 1e3:.1f} ms, "
                  f"{default_step['step_over_query_pairs']:.2f} x query_pairs); the method's "
                  f"{row['evaluations']} evaluations {100 * row['evaluation_share']:.0f} % of the loop", flush=True)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=2)


if __name__ == "__main__":
    main()
