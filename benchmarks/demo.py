"""What `vgjax demo` prints, as a results file: step times, the modal table, the joint fit.

Runs the README's commands `vgjax demo` and `vgjax demo --from-images` (default settings:
60 s, seed 0) in a temporary folder, as a user would, and records each step's time (as the
command prints it), the comparison table (its `comparison.json`), the joint fit's steps,
rms and convergence. The README's demo figures come from `benchmarks/results/demo.md`.

    python benchmarks/demo.py [--runs 3] [--from-images-runs 1] [--duration 60]
"""

import argparse
import json
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from _common import RESULTS, report

STEP = re.compile(r"\[(\d+)/(\d+)\] (.*?) \.\.\..*?done in ([0-9.]+) s", re.S)


def run_demo(extra: list[str], duration: float) -> dict:
    with tempfile.TemporaryDirectory() as folder:
        out = Path(folder) / "demo"
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", "vgjax.cli", "demo", "--out", str(out),
                               "--duration", f"{duration:g}", *extra], capture_output=True, text=True)
        wall = time.perf_counter() - t0
        if proc.returncode != 0:
            raise RuntimeError(f"vgjax demo {' '.join(extra)} failed: {proc.stderr}")
        steps = [{"step": m.group(3).split(" (")[0].split(";")[0], "s": float(m.group(4))}
                 for m in STEP.finditer(proc.stdout)]
        doc = json.loads((out / "comparison.json").read_text())
    table = [line for line in proc.stdout.splitlines()
             if "|" in line or (line.startswith("  ") and "frames (" not in line)]  # not the progress lines
    return {"wall_s": wall, "steps": steps, "comparison": doc, "printed_table": table,
            "warnings": [line for line in proc.stderr.splitlines() if "warning" in line]}


def step_time(run: dict, prefix: str) -> float:
    return next(s["s"] for s in run["steps"] if s["step"].startswith(prefix))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=3, help="runs of `vgjax demo`")
    ap.add_argument("--from-images-runs", type=int, default=1, help="runs of `vgjax demo --from-images`")
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--rewrite", action="store_true", help="only rewrite demo.md from results/demo.json")
    args = ap.parse_args()
    kinds = {"vgjax demo": ([], args.runs), "vgjax demo --from-images": (["--from-images"], args.from_images_runs)}
    rows, data = [], {"duration_s": args.duration}
    old = json.loads((RESULTS / "demo.json").read_text()) if args.rewrite else None
    for name, (extra, runs) in kinds.items():
        if old is not None:
            done = old[name]
            for r in done:
                r["printed_table"] = [line for line in r["printed_table"] if "frames (" not in line]
        else:
            done = [run_demo(extra, args.duration) for _ in range(runs)]
        total = [r["wall_s"] for r in done]
        joint = [step_time(r, "joint refinement") for r in done]
        first = done[0]["comparison"]
        row = [f"`{name}`", f"{np.median(total):.0f} ({min(total):.0f}–{max(total):.0f})",
               f"{np.median(joint):.1f} ({min(joint):.1f}–{max(joint):.1f})", str(first["joint_steps"]),
               f"{first['joint_rms_px']:.4f}", "yes" if first["joint_converged"] else "**no**"]
        if extra:
            tracking = [step_time(r, "rendering the frames") for r in done]
            row.append(f"{np.median(tracking):.0f} ({min(tracking):.0f}–{max(tracking):.0f})")
        else:
            row.append("—")
        rows.append(row)
        data[name] = done
    tables = "\n\n".join(f"`{name}` (first run), as printed:\n\n```\n" + "\n".join(data[name][0]["printed_table"])
                         + "\n```" for name in kinds)
    report("demo", "What `vgjax demo` does and prints",
           f"Command: `python benchmarks/demo.py --runs {args.runs} --from-images-runs {args.from_images_runs} "
           f"--duration {args.duration:g}` (the CLI as a user runs it; {args.duration:g} s at 150 fps, seed 0, default "
           "noise: 0.1 px, or 1 % image noise with --from-images).",
           ["command", "total wall s: median (range)", "joint stage s (two solves, compilation included)",
            "joint LM steps (both solves)", "joint rms [px]", "converged",
            "rendering + detection + tracking s (--from-images)"], rows,
           "Times are what each command prints for its steps; total wall time includes Python start-up and "
           "JAX compilation (every run is a new process, so every run is cold).\n\n" + tables, data)


if __name__ == "__main__":
    main()
