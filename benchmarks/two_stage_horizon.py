"""Two-stage ERA with the default time horizon against the full rate (issue bar).

Antenna preset, 0.1 px, 60 s at 150 fps; `vgjax.two_stage` with its defaults
(`decimate="auto"`: 10x to 15 Hz, 29 block rows = 1.9 s) and with `decimate=None` (the
full rate: 29 block rows = 0.19 s), on the same seeds. Each method's modes are paired with
the truth by frequency and MAC (`vgjax.pair_modes`). Bar: mean damping within 10 % of the
truth for every mode, no mode missed. The pixels come from the model with the true
cameras (model-matched data): this measures ERA's horizon bias, nothing else.

    python benchmarks/two_stage_horizon.py [--seeds 8]
"""

import argparse
import time

import numpy as np
from _common import report

import vgjax
from vgjax import simulate


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=8)
    ap.add_argument("--duration", type=float, default=60.0)
    args = ap.parse_args()
    arms = {"default (decimate=\"auto\")": "auto", "full rate (decimate=None)": None}
    est = {a: {"f": [], "z": []} for a in arms}
    times, chosen = {a: [] for a in arms}, set()
    for seed in range(args.seeds):
        ex = simulate.antenna(noise_px=0.1, duration=args.duration, seed=100 + seed)
        truth = ex.truth
        for arm, dec in arms.items():
            t0 = time.perf_counter()
            modes, _, diagram = vgjax.two_stage(ex.cameras, ex.uv, ex.fs, decimate=dec, return_diagram=True)
            times[arm].append(time.perf_counter() - t0)
            if dec == "auto":
                chosen.add((diagram.decimation, diagram.fs, diagram.block_rows))
            paired = modes.take(vgjax.pair_modes(modes, truth.modes))
            est[arm]["f"].append(paired.frequency)
            est[arm]["z"].append(paired.damping)
    rows, data = [], {"seeds": args.seeds, "duration_s": args.duration, "auto_choice": sorted(chosen), "arms": {}}
    for arm in arms:
        Z = np.array(est[arm]["z"])
        F = np.array(est[arm]["f"])
        missed = np.isnan(Z).sum(axis=0)
        mean_z = np.nanmean(Z, axis=0)
        rel = mean_z / truth.damping - 1
        sem = np.nanstd(Z, axis=0, ddof=1) / np.sqrt(np.maximum(1, (~np.isnan(Z)).sum(axis=0)))
        ok = bool(np.all(np.abs(rel) <= 0.10) and missed.sum() == 0)
        for i in range(truth.frequency.size):
            rows.append([arm, f"{i + 1} ({truth.frequency[i]:.2f} Hz)", f"{100 * truth.damping[i]:.3f}",
                         f"{100 * mean_z[i]:.4f} ± {100 * sem[i]:.4f}", f"{100 * rel[i]:+.1f} %",
                         f"{np.nanmean(F[:, i]) / truth.frequency[i] - 1:+.2e}", str(int(missed[i]))])
        data["arms"][arm] = {"mean_damping": mean_z.tolist(), "rel_error": rel.tolist(), "sem": sem.tolist(),
                             "missed": missed.tolist(), "bar_met": ok, "median_time_s": float(np.median(times[arm])),
                             "damping": Z.tolist(), "frequency": F.tolist()}
    q, fs_d, r = sorted(chosen)[0]
    report("two_stage_horizon", "Two-stage ERA: default time horizon against the full rate",
           f"Data: antenna preset, 0.1 px, {args.duration:g} s at 150 fps, seeds 100–{99 + args.seeds} "
           "(model-matched: pixels from the modal model and the true cameras). Command: "
           f"`python benchmarks/two_stage_horizon.py --seeds {args.seeds}`.",
           ["two_stage", "mode", "true ζ [%]", f"mean ζ over {args.seeds} seeds [%] ± s.e.", "mean ζ error",
            "mean f rel. error", "missed"], rows,
           f"The default chose decimation {q}× to {fs_d:g} Hz with {r} block rows ({r / fs_d:.2f} s) on every seed "
           f"({len(chosen)} distinct choice(s)). Bar (default: every mode's mean damping within 10 %, none missed): "
           f"{'met' if data['arms'][next(iter(arms))]['bar_met'] else 'NOT met'}. Median time per call: "
           + ", ".join(f"{a} {data['arms'][a]['median_time_s']:.2f} s" for a in arms) + ".", data)


if __name__ == "__main__":
    main()
