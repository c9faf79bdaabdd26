"""NVM step throughput at N = 1e4, 1e5, 1e6, and its ratio to one scipy.spatial.Delaunay of the same nodes.

    python benchmarks/bench_nvm.py [--sizes 1e4 1e5 1e6] [--threads 1 2] [--steps 3]

Nodes: a hex lattice with nodes along the walls of a 25:1 channel holding a dam break
(the `dambreak_channel` setting). One "NVM step" is what a time step costs: advect the
mass cells, repair the Delaunay triangulation (the nodes' motion followed event by event,
then flips; Qhull only if that fails), clip the Voronoi cells, interpolation weights, pressure and viscous forces.
The nodes are moved between steps by a realistic step (dt from the CFL, velocities of
a developing dam break), so the flips have work to do. Each point runs in a fresh
process so the peak memory is its own.

Beside the step figure, a short whole run of the same channel (sharp dam, WHOLE_STEPS steps of
the CFL time step, two outputs to a temporary folder) at the same N gives the whole-run
throughput (node-steps per wall second of the loop, as summary.json counts it) and its ratio to
the step figure: what the time loop, constraints, checks, monitor and outputs add to the step.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time

WHOLE_STEPS = 25     # steps of the short whole run


def _one(n: int, threads: int, steps: int) -> dict:
    import numba
    import numpy as np
    from scipy.spatial import Delaunay

    from shallowsim import simulation
    from shallowsim.case import parse_case

    numba.set_num_threads(threads)

    def case(count, ramp=15, end=1.0):
        return parse_case({"name": "bench", "method": "nvm", "time": {"end": end, "output_interval": end / 2},
                           "domain": {"rectangle": {"x": [0, 2000], "y": [0, 80]}},
                           "particles": {"count": count},
                           "initial": {"depth": {"type": "dam_break", "position": 1000, "upstream": 1.0,
                                                 "downstream": 0.25, "ramp": ramp}}})

    warm = simulation.prepare(case(500))          # compile / load the cached kernels first
    warm.method.accelerations(warm.state)
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    prep = simulation.prepare(case(n))
    state, method = prep.state, prep.method
    acc = method.accelerations(state)
    times = []
    for _ in range(steps + 1):
        dt = method.stable_dt(state, 0.4)
        state.velocity += dt * acc
        state.position += dt * state.velocity
        method.constrain(state, state.velocity)
        t0 = time.perf_counter()
        acc = method.accelerations(state)
        times.append(time.perf_counter() - t0)
    step = float(np.median(times[1:]))
    rss1 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t0 = time.perf_counter()
    Delaunay(state.position)
    qhull = time.perf_counter() - t0
    whole = _whole_run(case, n)
    return {"N": state.n, "threads": threads, "step_seconds": step, "node_steps_per_second": state.n / step,
            "whole_run_node_steps_per_second": whole["particle_steps_per_second"],
            "whole_over_step": whole["particle_steps_per_second"] * step / state.n,
            "whole_run_steps": whole["steps"], "whole_run_qhull_rebuilds": whole["qhull_rebuilds"],
            "qhull_delaunay_seconds": qhull, "step_over_delaunay": step / qhull,
            "qhull_rebuilds": method.counts["qhull_rebuilds"], "peak_rss_MB": rss1 / 1024,
            "bytes_per_node": (rss1 - rss0) * 1024 / state.n}


def _whole_run(case, n: int) -> dict:
    """A short run of the channel with a sharp dam through the ordinary time loop (api.run, outputs written)."""
    from shallowsim import api, simulation

    first = simulation.prepare(case(n, ramp=0))
    end = WHOLE_STEPS * simulation.first_dt(first)
    with tempfile.TemporaryDirectory() as folder:
        summary = api.run(case(n, ramp=0, end=end), folder).summary
    return {"particle_steps_per_second": summary.particle_steps_per_second, "steps": summary.steps,
            "qhull_rebuilds": summary.diagnostics["qhull_rebuilds"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", nargs="+", type=float, default=[1e4, 1e5, 1e6])
    ap.add_argument("--threads", nargs="+", type=int, default=[1, os.cpu_count() or 1])
    ap.add_argument("--steps", type=int, default=3)
    ap.add_argument("--one", nargs=2, type=int, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:
        print(json.dumps(_one(args.one[0], args.one[1], args.steps)))
        return
    print(f"# machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"python {platform.python_version()}")
    print(f"{'N':>9} {'thr':>3} {'step ms':>9} {'node-steps/s':>13} {'Delaunay ms':>11} {'step/Delaunay':>13} "
          f"{'qhull':>5} {'peak MB':>8} {'B/node':>7} {'whole n-s/s':>12} {'whole/step':>10}")
    for size in args.sizes:
        for threads in sorted(set(args.threads)):
            out = subprocess.run([sys.executable, __file__, "--one", str(int(size)), str(threads),
                                  "--steps", str(args.steps)], capture_output=True, text=True, check=True)
            r = json.loads(out.stdout.strip().splitlines()[-1])
            print(f"{r['N']:>9} {r['threads']:>3} {r['step_seconds'] * 1e3:>9.1f} {r['node_steps_per_second']:>13.3e} "
                  f"{r['qhull_delaunay_seconds'] * 1e3:>11.1f} {r['step_over_delaunay']:>13.2f} "
                  f"{r['qhull_rebuilds']:>5} {r['peak_rss_MB']:>8.0f} {r['bytes_per_node']:>7.0f} "
                  f"{r['whole_run_node_steps_per_second']:>12.3e} {r['whole_over_step']:>10.2f}", flush=True)


if __name__ == "__main__":
    main()
