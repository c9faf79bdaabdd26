"""Peak memory of whole runs against the estimate the input layer makes before seeding.

    python benchmarks/bench_memory.py [--sizes 1e4 1e5 4e5] [--methods sph nvm] [--steps 3]

Each point runs `dambreak_channel_sph` with `particles.count=N` through the API, with its outputs
(VTU/PVD, XDMF/HDF5, summary.json) written to a temporary folder, in a fresh process, one numba
thread. The baseline is the process after a small run of the same method (interpreter, libraries,
compiled kernels loaded); the figure per particle is (peak - baseline) / N. The estimate is what
`shallowsim check` prints (`case.memory_estimate`).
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


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _one(method: str, n: int, steps: int) -> dict:
    import numba
    import shallowsim
    from shallowsim.case import memory_estimate

    numba.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        warm = shallowsim.load_case("dambreak_channel_sph", {"particles.count": 2500, "time.end": 0.5}, method)
        shallowsim.run(warm, out=os.path.join(tmp, "warm"))
        baseline = _rss_mb()
        case = shallowsim.load_case("dambreak_channel_sph", {"particles.count": n, "time.max_steps": steps,
                                                             "time.end": 1e3, "time.output_interval": 1e3},
                                    method)
        estimate = memory_estimate(case)
        summary = shallowsim.run(case, out=os.path.join(tmp, "run")).summary
        peak = _rss_mb()
    return {"method": method, "N": summary.particles, "steps": summary.steps, "baseline_MB": baseline,
            "peak_MB": peak, "bytes_per_particle": (peak - baseline) * 2 ** 20 / summary.particles,
            "estimate_MB": estimate.total / 2 ** 20, "estimate_bytes_per_particle": estimate.bytes_per_particle,
            "estimate_particles": estimate.particles}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", nargs="+", type=float, default=[1e4, 1e5, 4e5])
    ap.add_argument("--methods", nargs="+", default=["sph", "nvm"])
    ap.add_argument("--steps", type=int, default=3)
    ap.add_argument("--one", nargs=2, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:
        print(json.dumps(_one(args.one[0], int(float(args.one[1])), args.steps)))
        return
    print(f"# machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"python {platform.python_version()}; whole runs of dambreak_channel_sph, {args.steps} steps, one thread")
    print(f"{'method':>6} {'N':>9} {'baseline MB':>11} {'peak MB':>8} {'B/particle':>10} "
          f"{'estimate MB':>11} {'est. B/particle':>15} {'estimate / peak':>15}")
    for method in args.methods:
        for size in args.sizes:
            out = subprocess.run([sys.executable, __file__, "--one", method, str(size), "--steps", str(args.steps)],
                                 capture_output=True, text=True)
            if out.returncode != 0:
                print(f"{method:>6} {int(size):>9} failed: {out.stderr.strip().splitlines()[-1:]}")
                continue
            r = json.loads(out.stdout.strip().splitlines()[-1])
            print(f"{method:>6} {r['N']:>9} {r['baseline_MB']:>11.0f} {r['peak_MB']:>8.0f} "
                  f"{r['bytes_per_particle']:>10.0f} {r['estimate_MB']:>11.0f} "
                  f"{r['estimate_bytes_per_particle']:>15.0f} {r['estimate_MB'] / r['peak_MB']:>15.2f}", flush=True)


if __name__ == "__main__":
    main()
