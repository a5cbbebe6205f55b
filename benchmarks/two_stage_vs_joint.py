"""Monte Carlo: two-stage (triangulate + ERA) against the joint fit, and both against the CRLB.

Data: the antenna preset (`vgjax.simulate.antenna`: 2 cameras, 18 targets, 5 modes,
150 fps), one recording per seed and noise level. For each recording `vgjax.two_stage`
identifies the modes; its modes matched to the truth (nearest frequency, within 5 %) start
the joint fit (cameras under the default calibration prior, pixels weighted by the known
simulated noise level: `noise_px=noise`). A
recording where two-stage misses a true mode counts as a two-stage failure and is left out
of both columns (the count is reported).

Efficiency = CRLB / MSE per parameter (`vgjax.crlb` at the true parameters); its 90 %
interval is a percentile bootstrap over seeds (2000 resamples). The Monte Carlo runs
`vgjax.refine` one recording at a time (on a CPU that has the higher throughput); the
batched `vgjax.refine_batch` is timed against that loop on 6 recordings.

    python benchmarks/two_stage_vs_joint.py [--noise 0.02 0.05 0.1 0.2 0.5] [--seeds 30]
        [--seeds-main 100] [--duration 60]
"""

import argparse
import csv
import json
import time

import numpy as np

import vgjax
from vgjax import simulate
from _common import RESULTS, median_time, report


def match(modes, truth_f, tol=0.05):
    """Indices of ``modes`` nearest each true frequency, or None if one is missing."""
    f = np.asarray(modes.frequency)
    idx = [int(np.argmin(np.abs(f - ft))) if f.size else -1 for ft in truth_f]
    if any(j < 0 or abs(f[j] / ft - 1) > tol for j, ft in zip(idx, truth_f)) or len(set(idx)) < len(idx):
        return None
    return idx


def bootstrap_efficiency(err, var_bound, rng, n_boot=2000):
    """Efficiency var_bound / MSE and its 90 % percentile-bootstrap interval; err (N,)."""
    mse = np.mean(err**2)
    boot = np.mean(err[rng.integers(0, err.size, (n_boot, err.size))] ** 2, axis=1)
    lo, hi = np.percentile(var_bound / boot, [5, 95])
    return var_bound / mse, lo, hi


def run_level(noise, seeds, duration):
    truth = simulate.antenna(noise_px=0.0, duration=duration).truth
    n = truth.frequency.size
    est = {"two_stage": [], "joint": []}
    joint_std = []
    failures, not_converged, t_two, t_joint = 0, 0, 0.0, 0.0
    for seed in seeds:
        ex = simulate.antenna(noise_px=noise, duration=duration, seed=int(seed))
        cams, fs = ex.cameras, ex.fs
        t0 = time.perf_counter()
        modes, _ = vgjax.two_stage(cams, ex.uv, fs)
        t_two += time.perf_counter() - t0
        idx = match(modes, truth.frequency)
        if idx is None:
            failures += 1
            continue
        m = modes.select(np.asarray(idx))
        est["two_stage"].append(np.stack([np.asarray(m.frequency), np.asarray(m.damping)], -1))
        t0 = time.perf_counter()
        fit = vgjax.refine(cams, ex.uv, fs, m, noise_px=noise)
        fit.cost.block_until_ready()
        t_joint += time.perf_counter() - t0
        not_converged += not fit.converged
        est["joint"].append(np.stack([np.asarray(fit.modes.frequency), np.asarray(fit.modes.damping)], -1))
        joint_std.append(np.stack([np.asarray(fit.modes.frequency_std), np.asarray(fit.modes.damping_std)], -1))
    bound = vgjax.crlb(cams, truth.X0, truth.modes, fs, duration, noise)
    return {"noise_px": noise, "n_seeds": len(seeds), "two_stage_failures": failures,
            "joint_not_converged": not_converged,
            "truth": np.stack([truth.frequency, truth.damping], -1), "n_modes": n,
            "two_stage": np.asarray(est["two_stage"]), "joint": np.asarray(est["joint"]),
            "joint_std": np.asarray(joint_std),
            "crlb": np.stack([bound["frequency"], bound["damping"]], -1),
            "two_stage_s": t_two / len(seeds), "joint_s": t_joint / max(1, len(est["joint"]))}


def summarise(level, rng):
    rows = []
    for k in range(level["n_modes"]):
        for q, name in enumerate(("frequency", "damping")):
            true = level["truth"][k, q]
            row = {"noise_px": level["noise_px"], "mode": k + 1, "parameter": name, "true": true,
                   "crlb_std": level["crlb"][k, q], "n": int(level["joint"].shape[0])}
            for method in ("two_stage", "joint"):
                err = level[method][:, k, q] - true
                row[f"{method}_bias"] = float(np.mean(err))
                row[f"{method}_rmse"] = float(np.sqrt(np.mean(err**2)))
            err = level["joint"][:, k, q] - true
            row["efficiency"], row["efficiency_lo"], row["efficiency_hi"] = bootstrap_efficiency(
                err, level["crlb"][k, q] ** 2, rng)
            row["joint_reported_std"] = float(np.median(level["joint_std"][:, k, q]))
            row["rmse_ratio"] = row["two_stage_rmse"] / row["joint_rmse"]
            rows.append(row)
    return rows


def batch_vs_loop(duration, n=6):
    """Per-recording warm time of refine_batch against a loop of refine (0.1 px)."""
    truth_f = simulate.antenna(noise_px=0.0, duration=duration).truth.frequency
    exs = [simulate.antenna(noise_px=0.1, duration=duration, seed=1000 + s) for s in range(n)]
    inits = []
    for ex in exs:
        modes, _ = vgjax.two_stage(ex.cameras, ex.uv, ex.fs)
        inits.append(modes.select(np.asarray(match(modes, truth_f))))
    cams, fs = exs[0].cameras, exs[0].fs
    uv = np.stack([ex.uv for ex in exs])
    loop = median_time(lambda: [vgjax.refine(cams, ex.uv, fs, m, noise_px=0.1).cost.block_until_ready()
                                for ex, m in zip(exs, inits)], 1) / n
    batch = median_time(lambda: vgjax.refine_batch(cams, uv, fs, inits, noise_px=0.1).cost.block_until_ready(),
                        1) / n
    return loop, batch


def plot(rows, path):
    import matplotlib

    matplotlib.use("Agg")
    from vgjax import plot as vplot

    vplot.monte_carlo(rows, path=path)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--noise", type=float, nargs="*", default=[0.02, 0.05, 0.1, 0.2, 0.5])
    ap.add_argument("--seeds", type=int, default=30, help="seeds per noise level")
    ap.add_argument("--seeds-main", type=int, default=100, help="seeds at 0.1 px")
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--replot", action="store_true", help="only redraw the figure from results/*.json")
    args = ap.parse_args()
    if args.replot:
        rows = json.loads((RESULTS / "two_stage_vs_joint.json").read_text())["rows"]
        plot(rows, RESULTS / "figures" / "two_stage_vs_joint.png")
        return
    rng = np.random.default_rng(0)
    levels, rows = [], []
    for noise in args.noise:
        count = args.seeds_main if np.isclose(noise, 0.1) else args.seeds
        t0 = time.perf_counter()
        lv = run_level(noise, np.arange(count), args.duration)
        levels.append(lv)
        rows += summarise(lv, rng)
        print(f"noise {noise} px: {count} seeds in {time.perf_counter() - t0:.0f} s "
              f"(two-stage {lv['two_stage_s']:.2f} s, joint {lv['joint_s']:.2f} s per recording; "
              f"{lv['two_stage_failures']} two-stage failures, {lv['joint_not_converged']} joint fits not converged)", flush=True)
    loop_s, batch_s = batch_vs_loop(args.duration)
    RESULTS.mkdir(exist_ok=True)
    with open(RESULTS / "two_stage_vs_joint.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    (RESULTS / "figures").mkdir(exist_ok=True)
    plot(rows, RESULTS / "figures" / "two_stage_vs_joint.png")
    fmt = lambda r, v: f"{100 * v:.3g} %" if r["parameter"] == "damping" else f"{v:.3g} Hz"  # noqa: E731
    table = [[f"{r['noise_px']:g}", str(r["mode"]), r["parameter"], fmt(r, r["true"]), str(r["n"]),
              f"{fmt(r, r['two_stage_bias'])} / {fmt(r, r['two_stage_rmse'])}",
              f"{fmt(r, r['joint_bias'])} / {fmt(r, r['joint_rmse'])}", fmt(r, r["crlb_std"]),
              fmt(r, r["joint_reported_std"]),
              f"{r['efficiency']:.2f} [{r['efficiency_lo']:.2f}, {r['efficiency_hi']:.2f}]", f"{r['rmse_ratio']:.3g}"]
             for r in rows]
    cmd = (f"python benchmarks/two_stage_vs_joint.py --noise {' '.join(map(str, args.noise))} --seeds {args.seeds} "
           f"--seeds-main {args.seeds_main} --duration {args.duration:g}")
    main_rows = [r for r in rows if np.isclose(r["noise_px"], 0.1)]
    worst = min(main_rows, key=lambda r: r["efficiency"]) if main_rows else None
    notes = [f"Per recording (warm, 0.1 px, mean of 6): joint fit in a Python loop of `refine` {loop_s:.2f} s, "
             f"in `refine_batch` {batch_s:.2f} s ({loop_s / batch_s:.2f}× throughput).",
             "Columns: bias / RMSE over the seeds; CRLB = the bound's standard deviation; 'joint std' = the "
             "median of the standard errors `refine` reports; efficiency = CRLB² / MSE with its 90 % bootstrap "
             "interval; ratio = two-stage RMSE / joint RMSE."]
    if worst is not None:
        notes.append(f"Lowest joint efficiency at 0.1 px: {worst['efficiency']:.2f} (mode {worst['mode']} "
                     f"{worst['parameter']}).")
    notes += ["Two-stage failures (a true mode not identified) per level: "
              + ", ".join(f"{lv['noise_px']:g} px: {lv['two_stage_failures']}/{lv['n_seeds']}" for lv in levels),
              "Joint fits that stopped before convergence (kept in the statistics) per level: "
              + ", ".join(f"{lv['noise_px']:g} px: {lv['joint_not_converged']}" for lv in levels),
              "Figure: `benchmarks/results/figures/two_stage_vs_joint.png`."]
    report("two_stage_vs_joint", "Two-stage vs joint fit: Monte Carlo against the Cramér–Rao bound",
           f"Data: antenna preset, {args.duration:g} s at 150 fps. Command: `{cmd}`.",
           ["noise [px]", "mode", "parameter", "true", "seeds", "two-stage bias / RMSE", "joint bias / RMSE",
            "CRLB", "joint std", "efficiency [90 %]", "ratio"], table, "\n\n".join(notes),
           {"rows": rows, "loop_s_per_recording": loop_s, "batch_s_per_recording": batch_s,
            "failures": {str(lv["noise_px"]): lv["two_stage_failures"] for lv in levels},
            "joint_not_converged": {str(lv["noise_px"]): lv["joint_not_converged"] for lv in levels}})


if __name__ == "__main__":
    main()
