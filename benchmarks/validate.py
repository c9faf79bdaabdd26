"""Validation suite: every bundled case with both methods at a modest resolution -> REPORT.md.

    python benchmarks/validate.py [--out validation] [--workers N] [--only CASE ...]

(`make validate`). Each (case, method) runs through the sweep machinery in its own folder
under OUT/work/ (not kept in the repository), in parallel worker processes with one numba
thread each; then OUT/figures/<case>_<method>/ gets the profile and plan-view PNGs and
OUT/REPORT.md the table: error figures against the reference, volume change, wall time,
particle-steps/s, and the pictures. A combination that cannot run or fails is reported in the
table, not fatal (NVM runs a 1D case as a channel four spacings wide).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from shallowsim import __version__  # noqa: E402
from shallowsim.case import CaseError, load_case  # noqa: E402
from shallowsim.catalog import cases_dir  # noqa: E402
from shallowsim.method import method_names  # noqa: E402
from shallowsim.results import ResultsError, interpolator, read_snapshot  # noqa: E402
from shallowsim.sweep import completed_summary, execute, row_of  # noqa: E402

METHODS = method_names()   # one column group each in the report

# Resolution and extra settings per case: small enough for the whole suite to take a few minutes
# on 2 cores, and fewer outputs (the profiles show four times).
SETTINGS = {
    "dambreak_1d_sph": ["particles.count=1000"],
    "dambreak_channel_sph": ["particles.count=2500", "time.output_interval=7.5"],
    "dambreak_channel": ["particles.count=10000", "time.output_interval=7.5"],
    "channel_converging": ["particles.count=10760", "time.output_interval=7.5"],
    "channel_diverging": ["particles.count=10760", "time.output_interval=7.5"],
    "channel_contraction_slight": ["particles.count=7490", "time.output_interval=1.25"],
    "channel_contraction_sudden": ["particles.count=2490", "time.output_interval=1.25"],
    "cylindrical": ["particles.count=10000", "reference=radial", "time.output_interval=1.25"],
    "cylindrical_square": ["particles.count=10000", "reference=radial", "time.output_interval=1.25"],
    "cylindrical_sph": ["particles.count=10000", "reference=radial"],
    "stagnation": ["particles.spacing=5", "time.end=50", "time.output_interval=12.5"],
    # the bump flows at the issue's 0.1 m, each until it has settled
    "bump_subcritical": ["time.end=60", "time.output_interval=15"],
    "bump_transcritical": ["time.end=100", "time.output_interval=25"],
    "bump_shock": ["time.output_interval=50"],
}


def _fmt(value, spec: str = ".3g") -> str:
    if value is None:
        return "–"
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    return format(value, spec)


def _mirror_asymmetry(folder: Path) -> float | None:
    """Mean |h(x, y) - h(x, y_m - (y - y_m))| over the particles (m): zero for a flow symmetric about
    the domain's mid-line y_m, which every bundled 2D case should be."""
    try:
        snap = read_snapshot(folder)
    except ResultsError:
        return None
    pos = snap.position
    if np.ptp(pos[:, 1]) == 0:
        return None
    y_mid = 0.5 * (pos[:, 1].min() + pos[:, 1].max())
    mirrored = np.column_stack([pos[:, 0], 2 * y_mid - pos[:, 1]])
    return float(np.mean(np.abs(snap.depth - interpolator(snap)(mirrored))))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="validation")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--only", nargs="*", default=None, help="case names (default: every bundled case)")
    ap.add_argument("--no-plots", action="store_true")
    ap.add_argument("--resume", action="store_true",
                    help="keep runs whose folder already holds a completed run of the same settings")
    args = ap.parse_args()
    out = Path(args.out)
    work, figures = out / "work", out / "figures"
    cases = sorted(p for p in cases_dir().glob("*.yaml") if args.only is None or p.stem in args.only)
    started = time.perf_counter()

    entries, tasks = [], []
    for path in cases:
        overrides = SETTINGS.get(path.stem, [])
        for method in METHODS:
            entry = {"case": path.stem, "method": method, "settings": overrides, "row": None, "problem": None}
            entries.append(entry)
            try:
                case = load_case(path, overrides, method)
            except CaseError as err:
                entry["problem"] = f"not run: {err}"
                continue
            entry["reference"] = case.reference.kind if case.reference else None
            name = f"{path.stem}_{method}"
            entry["folder"] = work / name
            tasks.append({"case_path": str(path), "method": method, "overrides": overrides,
                          "out_dir": str((work / name).resolve()), "name": name, "values": {},
                          "threads": 1 if args.workers > 1 else None,
                          "cache_dir": str((work / ".reference_cache").resolve()), "_entry": len(entries) - 1})

    def on_row(row, done, total):
        wall = f" in {row['wall_seconds']:.1f} s" if row.get("wall_seconds") else ""
        print(f"[{done}/{total}] {row['run']}: {row['status']}{wall}", file=sys.stderr, flush=True)

    os.environ.setdefault("SHALLOWSIM_CACHE", str((work / ".reference_cache").resolve()))
    plain = [{k: v for k, v in t.items() if k != "_entry"} for t in tasks]
    todo = []
    for task, p in zip(tasks, plain):
        summary = completed_summary(p) if args.resume else None
        if summary is not None:
            entries[task["_entry"]]["row"] = row_of(p, summary, "completed", skipped=True)
        else:
            todo.append((task, p))
    rows = execute([p for _, p in todo], args.workers, on_row=on_row)
    for (task, _), row in zip(todo, rows):
        entries[task["_entry"]]["row"] = row

    if not args.no_plots:
        from shallowsim.plot import plot_run   # VTK loads only when pictures are asked for
        for e in entries:
            row = e["row"]
            if row is None or not (e["folder"] / "summary.json").exists():
                continue
            try:
                e["figures"] = [p.relative_to(out) for p in
                                plot_run(e["folder"], figures / f"{e['case']}_{e['method']}", size=(1000, 560))]
            except Exception as err:  # a picture that fails must not lose the report
                e["plot_problem"] = f"{type(err).__name__}: {err}"
    for e in entries:
        if e["row"] is not None and e["row"]["status"] == "completed":
            e["mirror"] = _mirror_asymmetry(e["folder"])

    report = render(entries, time.perf_counter() - started, args.workers)
    (out / "REPORT.md").write_text(report)
    (out / "results.json").write_text(json.dumps(
        [{k: (str(v) if isinstance(v, Path) else v) for k, v in e.items() if k not in ("figures",)}
         | {"row": {k: v for k, v in (e["row"] or {}).items() if k not in ("errors", "folder")}}
         for e in entries], indent=1, default=str) + "\n")
    print(f"wrote {out / 'REPORT.md'} ({time.perf_counter() - started:.0f} s)", file=sys.stderr)
    return 0


def table(entries) -> list[str]:
    lines = ["| case | method | particles | reference | E1 | L1 (m) | L2 (m) | L∞ (m) | mirror L1 (m) "
             "| volume change | wall s | particle-steps/s |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for e in entries:
        row = e["row"]
        if row is None or row["status"] != "completed":
            status = e["problem"] or (row["status"] if row else "not run")
            lines.append(f"| `{e['case']}` | {e['method'].upper()} | {_fmt(row and row.get('particles'), 'd')} "
                         f"| {e.get('reference') or '–'} | {status.replace('|', '/')} | | | | | | | |")
            continue
        errors = row.get("errors") or {}
        ref = e.get("reference") or "–"
        e1 = row.get("E1")
        if ref == "lake_at_rest":
            e1_text = f"max \\|u\\| {errors.get('max_speed', float('nan')):.1e} m/s"
        else:
            e1_text = _fmt(e1, ".3f") if e1 is not None else "–"
        lines.append(
            f"| `{e['case']}` | {e['method'].upper()} | {row['particles']} | {ref} | {e1_text} "
            f"| {_fmt(row.get('L1'), '.2e')} | {_fmt(row.get('L2'), '.2e')} | {_fmt(row.get('Linf'), '.2e')} "
            f"| {_fmt(e.get('mirror'), '.1e')} | {_fmt(row.get('volume_relative_change'), '.1e')} "
            f"| {_fmt(row.get('wall_seconds'), '.1f')} | {_fmt(row.get('particle_steps_per_second'), '.2e')} |")
    return lines


def _summary_cells(e) -> list[str]:
    row = e["row"]
    if row is None or row["status"] != "completed":
        reason = e["problem"] or (row["status"] if row else "not run")
        short = "n/a (1D)" if "needs a 2D domain" in reason else "n/a (dry bed)" if "dry" in reason else "failed"
        return [short, "", ""]
    errors = row.get("errors") or {}
    if e.get("reference") == "lake_at_rest":
        first = f"max \\|u\\| {errors.get('max_speed', float('nan')):.0e}"
    elif row.get("E1") is not None:
        first = f"{row['E1']:.3f}"
    else:
        first = f"mirror {e['mirror']:.0e}" if e.get("mirror") is not None else "–"
    return [first, _fmt(row.get("L1"), ".1e"), _fmt(row.get("wall_seconds"), ".1f")]


def summary_table(entries) -> list[str]:
    """The methods side by side, one line per case (the README's Validation table)."""
    heads = " | ".join(f"{m.upper()}: E1 | L1 (m) | wall s" for m in METHODS)
    lines = [f"| case | reference | particles | {heads} |", "|---" * (3 + 3 * len(METHODS)) + "|"]
    for name in dict.fromkeys(e["case"] for e in entries):
        pair = {e["method"]: e for e in entries if e["case"] == name}
        ref = next((e.get("reference") for e in pair.values() if e.get("reference")), None) or "–"
        counts = [pair[m]["row"]["particles"] if m in pair and pair[m]["row"] is not None
                  and pair[m]["row"].get("particles") else None for m in METHODS]   # in the columns' order
        shown = " / ".join(f"{c:,}".replace(",", " ") if c else "–" for c in counts)
        lines.append(f"| `{name}` | {ref} | {shown} | "
                     + " | ".join(cell for m in METHODS for cell in _summary_cells(pair[m])) + " |")
    return lines


def render(entries, total_seconds: float, workers: int) -> str:
    rows = [e["row"] for e in entries if e["row"] is not None]
    loops = sum(r.get("wall_seconds") or 0.0 for r in rows)
    reused = sum(1 for r in rows if r.get("skipped"))
    out = ["# Validation report", "",
           f"Every bundled case with both methods (`make validate`, `benchmarks/validate.py`). "
           f"shallowsim {__version__}, {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
           f"{workers} runs at a time with one numba thread each. {len(rows)} runs, their time loops "
           f"{loops:.0f} s in all" + (f" ({reused} kept from an earlier invocation by `--resume`)" if reused else "")
           + f"; this invocation {total_seconds:.0f} s with the pictures. "
           f"Written {time.strftime('%Y-%m-%d %H:%M')}.", "",
           "Error figures are those of `summary.json` (see `shallowsim/analysis.py`): E1 is the windowed, "
           "normalised L1 error of the depth on the axis for the dam breaks (Stoker) and its analogue on 8 rays "
           "for the cylindrical dam breaks (the 1D radial finite-volume reference); L1, L2 and L∞ are norms of "
           "the depth error in metres on the same samples (for the lake at rest: the free surface against the "
           "level at the particles). *mirror L1* is the mean depth difference between each particle and the "
           "mirror point across the domain's mid-line (linear interpolation between the particles there): zero "
           "for the symmetric flow every 2D case should keep, up to that interpolation's error, which is largest "
           "at shocks and where the lattice is not itself symmetric. "
           "Cases without an analytic reference (the channels with contractions and width changes) have only "
           "that and the volume check (with open edges: the balance V_end - V_start - V_in + V_out, relative). Wall time is the time loop with its outputs (one thread).", ""]
    out += [f"## {' and '.join(m.upper() for m in METHODS)} side by side", "",
            "E1 where the case has a reference (the lake at rest: the largest speed left), else the mirror "
            "measure; L1 of the depth error; wall time of the time loop (one thread).", ""]
    out += summary_table(entries)
    out += ["", "## All figures", ""]
    out += table(entries)
    out += ["", "## Resolutions and settings", "",
            "| case | settings (`--set`) |", "|---|---|"]
    for name in dict.fromkeys(e["case"] for e in entries):
        settings = next(e["settings"] for e in entries if e["case"] == name)
        out.append(f"| `{name}` | {', '.join(f'`{s}`' for s in settings) or 'as bundled'} |")
    out += ["", "## Pictures", ""]
    for name in dict.fromkeys(e["case"] for e in entries):
        out += [f"### `{name}`", ""]
        for e in (x for x in entries if x["case"] == name):
            if e.get("figures"):
                out += [f"{e['method'].upper()}:", ""]
                out.append(" ".join(f'<img src="{p.as_posix()}" width="49%" alt="{e["method"]} {p.stem}">'
                                    for p in e["figures"]))
                out.append("")
            elif e.get("plot_problem"):
                out += [f"{e['method'].upper()}: the pictures failed ({e['plot_problem']})", ""]
            else:
                reason = e["problem"] or (e["row"]["status"] if e["row"] else "not run")
                out += [f"{e['method'].upper()}: {reason}", ""]
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    sys.exit(main())
