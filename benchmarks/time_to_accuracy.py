"""Time to accuracy: shallowsim's methods and the Eulerian peer (ANUGA) on the same case, back to back.

    python benchmarks/time_to_accuracy.py [--case channel|cylinder] [--methods sph nvm]
        [--counts 1000 10000 30000 60000 100000] [--anuga PYTHON] [--areas 250 25 8.3 4.2 2.5]
        [--targets 0.024 0.013] [--json out.json]

channel: the 1 m / 0.25 m dam break in the 2000 m x 80 m channel, sharp dam, t = 30 s
(`shallowsim run dambreak_channel --method M --threads 1 --set initial.depth.ramp=0 --set
particles.count=N`), error E1 on the axis. cylinder: the 100 m box with the 5 m column
(`shallowsim run cylindrical --method M --threads 1 --set particles.count=N`), error the
peer's perturbation L1. Every run is one thread; the wall time is the time loop's (outputs
included, start-up and compilation excluded, SPEC §7). With `--anuga PYTHON` (a venv with
`pip install anuga`) the peer driver `../shared/peers/anuga_peer.py` runs the same case in the
same invocation, interleaved with ours so both see the same machine load.

Prints one row per run (code, count, wall s, error) and, for each code, the wall time to reach
each target error, interpolated log-log between the two runs that bracket it (SPEC §7); "not
reached" when no run gets there.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import platform
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PEER = ROOT.parent / "shared" / "peers" / "anuga_peer.py"
CASES = {
    "channel": {"case": "dambreak_channel", "set": ["initial.depth.ramp=0", "time.output_interval=30"],
                "error": "E1_axis", "peer": "channel", "peer_error": "E1",
                "areas": [250, 25, 8.3, 4.2, 2.5], "targets": [0.024, 0.013]},
    "cylinder": {"case": "cylindrical", "set": ["time.output_interval=5"],
                 "error": "perturbation_L1", "peer": "cylinder", "peer_error": "L1_perturbation",
                 "areas": [1.56, 0.39], "targets": [0.26, 0.17]},
}


# named variants of a method (--methods sph sph+muscl): the method and the settings they add
VARIANTS = {"sph+muscl": ("sph", ["sph.reconstruction=muscl", "sph.viscosity=riemann", "sph.alpha=0.4"]),
            "sph+muscl_cubic": ("sph", ["sph.reconstruction=muscl", "sph.viscosity=riemann", "sph.alpha=0.5",
                                        "sph.kernel=cubic_spline"]),
            "sph+area": ("sph", ["sph.initial_mass=area", "sph.seeding=lattice"]),
            "sph+c2": ("sph", ["sph.kernel=wendland_c2", "sph.smoothing=1.6"]),   # the default before C4
            "sph+switch": ("sph", ["sph.viscosity_switch=0.02"]),
            "nvm+relax": ("nvm", ["nvm.relax=1"])}


def run_ours(case: dict, code: str, count: int, workdir: Path) -> dict:
    method, extra = VARIANTS.get(code, (code, []))
    out = workdir / f"{code}_{count}"
    cmd = [str(Path(sys.executable).with_name("shallowsim")), "run", case["case"], "--method", method,
           "--threads", "1", "--quiet", "--out", str(out), "--set", f"particles.count={count}"]
    for item in case["set"] + extra:
        cmd += ["--set", item]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    try:
        summary = json.loads((out / "summary.json").read_text())
    except (OSError, ValueError):
        return {"code": code, "count": count, "status": f"failed: {proc.stderr.strip()[-200:]}"}
    errors = summary.get("errors") or {}
    return {"code": code, "count": summary["particles"], "requested": count, "status": summary["status"],
            "wall_s": summary["wall_seconds"], "error": errors.get(case["error"]), "steps": summary["steps"],
            "diagnostics": summary.get("diagnostics", {})}


def run_peer(case: dict, python: str, area: float) -> dict:
    proc = subprocess.run([python, str(PEER), case["peer"], "--area", str(area)], capture_output=True, text=True)
    try:
        rec = json.loads(proc.stdout.strip().splitlines()[-1])
    except (IndexError, ValueError):
        return {"code": "anuga", "count": None, "area": area, "status": f"failed: {proc.stderr.strip()[-200:]}"}
    return {"code": "anuga", "count": rec["triangles"], "area": area, "status": "completed", "wall_s": rec["wall_s"],
            "error": rec[case["peer_error"]], "steps": rec["steps"]}


def time_to(rows: list[dict], target: float) -> float | None:
    """Wall time at which the error reaches `target`, log-log between the runs that bracket it."""
    pts = sorted((r["wall_s"], r["error"]) for r in rows if r.get("error") and r.get("wall_s"))
    for (t0, e0), (t1, e1) in zip(pts, pts[1:]):
        if e0 > target >= e1:
            s = (math.log(target) - math.log(e0)) / (math.log(e1) - math.log(e0))
            return math.exp(math.log(t0) + s * (math.log(t1) - math.log(t0)))
    if pts and pts[0][1] <= target:
        return pts[0][0]   # the cheapest run already gets there
    return None


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", choices=sorted(CASES), default="channel")
    ap.add_argument("--methods", nargs="+", default=["sph", "nvm"],
                    help=f"methods or variants ({', '.join(VARIANTS)})")
    ap.add_argument("--counts", nargs="+", type=float, default=[1e3, 1e4, 3e4, 6e4, 1e5])
    ap.add_argument("--anuga", default=None, metavar="PYTHON", help="a Python with anuga installed")
    ap.add_argument("--areas", nargs="+", type=float, default=None, help="ANUGA's maximum triangle areas (m^2)")
    ap.add_argument("--targets", nargs="+", type=float, default=None)
    ap.add_argument("--json", default=None, help="write the rows and times to this file")
    args = ap.parse_args()
    case = CASES[args.case]
    areas = args.areas or case["areas"]
    targets = args.targets or case["targets"]
    print(f"# time to accuracy, {args.case} ({case['case']}, error {case['error']}); one thread each; "
          f"{platform.machine()}, {os.cpu_count()} cores, python {platform.python_version()}", flush=True)
    print(f"{'code':>6} {'count':>8} {'steps':>6} {'wall s':>9} {'error':>9}", flush=True)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        # interleaved: after each count of ours one of the peer's runs, so a change in load hits both
        peer_jobs = [("peer", "anuga", a) for a in areas] if args.anuga else []
        order = []
        for n in args.counts:
            order += [("ours", m, int(n)) for m in args.methods]
            if peer_jobs:
                order.append(peer_jobs.pop(0))
        order += peer_jobs
        for kind, code, size in order:
            row = run_ours(case, code, size, Path(tmp)) if kind == "ours" else run_peer(case, args.anuga, size)
            rows.append(row)
            wall = f"{row['wall_s']:9.2f}" if row.get("wall_s") is not None else f"{'-':>9}"
            err = f"{row['error']:9.4f}" if row.get("error") is not None else f"{'-':>9}"
            print(f"{row['code']:>6} {row.get('count') or '-':>8} {row.get('steps') or '-':>6} {wall} {err}"
                  + ("" if row["status"] == "completed" else f"  {row['status']}"), flush=True)
    print()
    times = {}
    codes = list(dict.fromkeys(r["code"] for r in rows))
    for code in codes:
        mine = [r for r in rows if r["code"] == code and r["status"] == "completed"]
        times[code] = {str(t): time_to(mine, t) for t in targets}
        shown = ", ".join(f"error {t:g}: " + (f"{v:.2f} s" if v is not None else "not reached")
                          for t, v in zip(targets, times[code].values()))
        print(f"{code:>6}: {shown}")
    if "anuga" in times:
        for code in codes:
            if code == "anuga":
                continue
            ratios = []
            for t in map(str, targets):
                mine, peer = times[code][t], times["anuga"][t]
                ratios.append(f"{mine / peer:.1f}x" if mine and peer else "-")
            print(f"{code:>6} / anuga: {', '.join(ratios)}")
    if args.json:
        Path(args.json).write_text(json.dumps({"case": args.case, "rows": rows, "time_to": times}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
