"""Full runs of the bundled cases: wall time, particle-steps per second and error figures.

    python benchmarks/bench_cases.py [CASE ...] [--method sph|nvm] [--threads N] [--set KEY=VALUE ...]

Each case runs through the CLI in a fresh process (outputs under runs/bench/), so the
figures are those a user sees; compilation is excluded (it is reported apart as
startup_seconds and is near zero once numba's cache is warm).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
from pathlib import Path

DEFAULT = ["dambreak_1d_sph", "dambreak_channel_sph", "cylindrical_sph", "stagnation"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("cases", nargs="*", default=DEFAULT)
    ap.add_argument("--threads", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    ap.add_argument("--method", default=None, help="override each case's method (any registered method)")
    args = ap.parse_args()
    exe = Path(sys.executable).with_name("shallowsim")
    print(f"# machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores; "
          f"{args.threads} numba threads")
    print(f"{'case':<22} {'particles':>9} {'steps':>6} {'wall s':>8} {'startup s':>9} {'particle-steps/s':>16} "
          f"{'volume change':>13}  errors")
    for name in args.cases:
        out = Path("runs/bench") / name
        cmd = [str(exe), "run", name, "--out", str(out), "--quiet", "--threads", str(args.threads)]
        for item in args.overrides:
            cmd += ["--set", item]
        if args.method:
            cmd += ["--method", args.method]
        proc = subprocess.run(cmd, capture_output=True, text=True)
        summary = json.loads((out / "summary.json").read_text())
        errors = ", ".join(f"{k} {v:.3g}" for k, v in (summary.get("errors") or {}).items()
                           if isinstance(v, float))
        print(f"{name:<22} {summary['particles']:>9} {summary['steps']:>6} {summary['wall_seconds']:>8.2f} "
              f"{summary['startup_seconds']:>9.2f} {summary['particle_steps_per_second'] or 0:>16.3e} "
              f"{summary['volume_relative_change']:>13.1e}  {errors or summary['status']}", flush=True)
        if proc.returncode != 0:
            print(proc.stderr.strip().splitlines()[-1], file=sys.stderr)


if __name__ == "__main__":
    main()
