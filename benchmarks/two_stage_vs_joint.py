"""Monte Carlo: two-stage (triangulate + ERA) against the joint fit, and both against the CRLB.

Data: the antenna preset (`vgjax.simulate.antenna`: 2 cameras, 18 targets, 5 modes,
150 fps), one recording per seed, independent seeds at every noise level. Each recording
goes through what a user runs, with default settings: `vgjax.two_stage` (its default ERA
horizon, `decimate="auto"`), then `vgjax.refine` started from every mode two-stage
returned (no selection by the truth; noise level estimated, not given). Each method's
modes are paired with the truth by frequency and MAC (`vgjax.pair_modes`); a recording
where a method misses a true mode counts as that method's failure and is left out of its
statistics (counts reported).

Arms:

- true cameras, at 0.02-0.5 px (model-matched: the pixels come from the fitted model and
  the cameras both methods get are the true ones);
- calibrated cameras at 0.1 px: per recording the cameras a stereo board calibration at a
  stated board RMS would give (`simulate.calibrated_cameras`: OpenCV Zhang + stereo on
  noisy board corners; camera 0's pose exact); both methods get them; the joint fit refines
  the extrinsics (default) or also the intrinsics (`intrinsics=True`).

Efficiency = CRLB / MSE per parameter (`vgjax.crlb` at the true parameters and cameras);
its 90 % interval is a percentile bootstrap over seeds (2000 resamples). Shape error:
1 - MAC against the true shape. The batched `vgjax.refine_batch` is timed against a loop
of `refine` on 6 recordings.

    python benchmarks/two_stage_vs_joint.py [--noise 0.02 0.05 0.1 0.2 0.5] [--seeds 30]
        [--seeds-main 100] [--calibration-rms 0.1 0.3] [--seeds-calibrated 30] [--duration 60]
"""

import argparse
import csv
import json
import time

import numpy as np

import vgjax
from vgjax import simulate
from _common import RESULTS, median_time, report


def paired(modes, truth_modes):
    """``(n, 2)`` frequency and damping and ``(n,)`` 1 - MAC of ``modes`` paired with the
    true ones, or None when a true mode is not identified."""
    pairs = vgjax.pair_modes(modes, truth_modes)
    if np.any(pairs < 0):
        return None
    m = modes.select(pairs)
    mac = np.diag(vgjax.mac(np.nan_to_num(np.asarray(m.shapes)), np.asarray(truth_modes.shapes)))
    return np.stack([np.asarray(m.frequency), np.asarray(m.damping)], -1), 1 - mac, m


def bootstrap_efficiency(err, var_bound, rng, n_boot=2000):
    """Efficiency var_bound / MSE and its 90 % percentile-bootstrap interval; err (N,)."""
    mse = np.mean(err**2)
    boot = np.mean(err[rng.integers(0, err.size, (n_boot, err.size))] ** 2, axis=1)
    lo, hi = np.percentile(var_bound / boot, [5, 95])
    return var_bound / mse, lo, hi


def run_level(noise, seeds, duration, *, board_rms=None, intrinsics=False):
    """One arm at one noise level: ``board_rms`` None uses the true cameras."""
    truth = simulate.antenna(noise_px=0.0, duration=duration).truth
    n = truth.frequency.size
    est = {"two_stage": [], "joint": []}
    shape_err = {"two_stage": [], "joint": []}
    joint_std, failures = [], {"two_stage": 0, "joint": 0}
    not_converged, t_two, t_joint, cal_rms = 0, 0.0, 0.0, []
    for seed in seeds:
        ex = simulate.antenna(noise_px=noise, duration=duration, seed=int(seed))
        cams, fs = ex.cameras, ex.fs
        if board_rms is not None:
            cams, info = simulate.calibrated_cameras(ex.cameras, board_rms, seed=int(seed))
            cal_rms.append(info["stereo_rms"][0])
        t0 = time.perf_counter()
        modes, _ = vgjax.two_stage(cams, ex.uv, fs)
        t_two += time.perf_counter() - t0
        two = paired(modes, truth.modes)
        if two is None:
            failures["two_stage"] += 1
        else:
            est["two_stage"].append(two[0])
            shape_err["two_stage"].append(two[1])
        if modes.n_modes == 0:
            failures["joint"] += 1
            continue
        t0 = time.perf_counter()
        fit = vgjax.refine(cams, ex.uv, fs, modes, intrinsics=intrinsics)
        fit.cost.block_until_ready()
        t_joint += time.perf_counter() - t0
        joint = paired(fit.modes, truth.modes)
        if joint is None:
            failures["joint"] += 1
            continue
        not_converged += not bool(fit.converged)
        est["joint"].append(joint[0])
        shape_err["joint"].append(joint[1])
        joint_std.append(np.stack([np.asarray(joint[2].frequency_std), np.asarray(joint[2].damping_std)], -1))
    bound = vgjax.crlb(ex.cameras, truth.X0, truth.modes, fs, duration, noise)
    return {"noise_px": noise, "board_rms_px": board_rms, "intrinsics": intrinsics, "n_seeds": len(seeds),
            "seeds": [int(s) for s in seeds], "two_stage_failures": failures["two_stage"],
            "joint_failures": failures["joint"], "joint_not_converged": not_converged,
            "truth": np.stack([truth.frequency, truth.damping], -1), "n_modes": n,
            "two_stage": np.asarray(est["two_stage"]), "joint": np.asarray(est["joint"]),
            "two_stage_shape": np.asarray(shape_err["two_stage"]), "joint_shape": np.asarray(shape_err["joint"]),
            "joint_std": np.asarray(joint_std), "calibration_stereo_rms": cal_rms,
            "crlb": np.stack([bound["frequency"], bound["damping"]], -1),
            "two_stage_s": t_two / len(seeds), "joint_s": t_joint / max(1, len(est["joint"]))}


def arm_name(level):
    if level["board_rms_px"] is None:
        return "true cameras"
    return (f"calibrated, board RMS {level['board_rms_px']:g} px"
            + (", intrinsics refined" if level["intrinsics"] else ""))


def summarise(level, rng):
    rows = []
    for k in range(level["n_modes"]):
        for q, name in enumerate(("frequency", "damping", "shape")):
            true = level["truth"][k, q] if q < 2 else 0.0
            row = {"arm": arm_name(level), "noise_px": level["noise_px"], "mode": k + 1, "parameter": name,
                   "true": true, "crlb_std": level["crlb"][k, q] if q < 2 else float("nan"),
                   "n_two_stage": int(level["two_stage"].shape[0]), "n_joint": int(level["joint"].shape[0]),
                   "n": int(level["joint"].shape[0])}
            for method in ("two_stage", "joint"):
                values = level[method][:, k, q] if q < 2 else level[f"{method}_shape"][:, k]
                err = values - true
                row[f"{method}_bias"] = float(np.mean(err)) if err.size else float("nan")
                row[f"{method}_rmse"] = float(np.sqrt(np.mean(err**2))) if err.size else float("nan")
            if q < 2 and level["joint"].shape[0]:
                err = level["joint"][:, k, q] - true
                row["efficiency"], row["efficiency_lo"], row["efficiency_hi"] = bootstrap_efficiency(
                    err, level["crlb"][k, q] ** 2, rng)
                row["joint_reported_std"] = float(np.median(level["joint_std"][:, k, q]))
            else:
                row["efficiency"] = row["efficiency_lo"] = row["efficiency_hi"] = row["joint_reported_std"] = \
                    float("nan")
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
        inits.append(modes.select(vgjax.pair_modes(modes, truth_f)))  # one layout: the same modes in each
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


def fmt(r, v):
    if r["parameter"] == "damping":
        return f"{100 * v:.3g} %"
    return f"{v:.3g}" if r["parameter"] == "shape" else f"{v:.3g} Hz"


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--noise", type=float, nargs="*", default=[0.02, 0.05, 0.1, 0.2, 0.5])
    ap.add_argument("--seeds", type=int, default=30, help="seeds per noise level")
    ap.add_argument("--seeds-main", type=int, default=100, help="seeds at 0.1 px")
    ap.add_argument("--calibration-rms", type=float, nargs="*", default=[0.1, 0.3],
                    help="board RMS of the calibrated-camera arms, px (at 0.1 px image noise)")
    ap.add_argument("--seeds-calibrated", type=int, default=30, help="seeds per calibrated-camera arm")
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--replot", action="store_true", help="only redraw the figure from results/*.json")
    args = ap.parse_args()
    if args.replot:
        rows = json.loads((RESULTS / "two_stage_vs_joint.json").read_text())["rows"]
        plot(rows, RESULTS / "figures" / "two_stage_vs_joint.png")
        return
    rng = np.random.default_rng(0)
    t_start = time.perf_counter()
    arms = [(noise, args.seeds_main if np.isclose(noise, 0.1) else args.seeds, None, False) for noise in args.noise]
    arms += [(0.1, args.seeds_calibrated, b, intr) for b in args.calibration_rms for intr in (False, True)]
    levels, rows = [], []
    for k, (noise, count, board_rms, intrinsics) in enumerate(arms):
        t0 = time.perf_counter()
        seeds = 10_000 * (k + 1) + np.arange(count)  # independent draws in every arm and level
        lv = run_level(noise, seeds, args.duration, board_rms=board_rms, intrinsics=intrinsics)
        levels.append(lv)
        rows += summarise(lv, rng)
        print(f"{arm_name(lv)}, noise {noise} px: {count} seeds in {time.perf_counter() - t0:.0f} s "
              f"(two-stage {lv['two_stage_s']:.2f} s, joint {lv['joint_s']:.2f} s per recording; failures: "
              f"two-stage {lv['two_stage_failures']}, joint {lv['joint_failures']}; "
              f"{lv['joint_not_converged']} joint fits not converged)", flush=True)
    loop_s, batch_s = batch_vs_loop(args.duration)
    wall_min = (time.perf_counter() - t_start) / 60
    RESULTS.mkdir(exist_ok=True)
    with open(RESULTS / "two_stage_vs_joint.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    (RESULTS / "figures").mkdir(exist_ok=True)
    plot(rows, RESULTS / "figures" / "two_stage_vs_joint.png")
    table = [[r["arm"], f"{r['noise_px']:g}", str(r["mode"]), r["parameter"], fmt(r, r["true"]),
              f"{r['n_two_stage']} / {r['n_joint']}",
              f"{fmt(r, r['two_stage_bias'])} / {fmt(r, r['two_stage_rmse'])}",
              f"{fmt(r, r['joint_bias'])} / {fmt(r, r['joint_rmse'])}",
              "—" if np.isnan(r["crlb_std"]) else fmt(r, r["crlb_std"]),
              "—" if np.isnan(r["joint_reported_std"]) else fmt(r, r["joint_reported_std"]),
              "—" if np.isnan(r["efficiency"]) else
              f"{r['efficiency']:.2f} [{r['efficiency_lo']:.2f}, {r['efficiency_hi']:.2f}]", f"{r['rmse_ratio']:.3g}"]
             for r in rows]
    cmd = (f"python benchmarks/two_stage_vs_joint.py --noise {' '.join(map(str, args.noise))} --seeds {args.seeds} "
           f"--seeds-main {args.seeds_main} --calibration-rms {' '.join(map(str, args.calibration_rms))} "
           f"--seeds-calibrated {args.seeds_calibrated} --duration {args.duration:g}")
    notes = [f"Wall time of the whole run: {wall_min:.0f} min. Per recording (warm, 0.1 px, mean of 6): joint fit "
             f"in a Python loop of `refine` {loop_s:.2f} s, in `refine_batch` {batch_s:.2f} s "
             f"({loop_s / batch_s:.2f}× throughput).",
             "Columns: seeds = recordings in each method's statistics (two-stage / joint; the rest are failures); "
             "bias / RMSE over them (shape: 1 − MAC to the true shape); CRLB = the bound's standard deviation "
             "(true cameras, known noise); 'joint std' = the median of the standard errors `refine` reports; "
             "efficiency = CRLB² / MSE with its 90 % bootstrap interval; ratio = two-stage RMSE / joint RMSE.",
             "Failures (a true mode not identified) and joint fits that stopped before convergence (kept) per arm: "
             + "; ".join(f"{arm_name(lv)} at {lv['noise_px']:g} px: two-stage {lv['two_stage_failures']}/"
                         f"{lv['n_seeds']}, joint {lv['joint_failures']}/{lv['n_seeds']}, not converged "
                         f"{lv['joint_not_converged']}" for lv in levels),
             "Calibrated arms: mean stereo RMS of the simulated calibrations "
             + ", ".join(f"{lv['board_rms_px']:g} px board: {np.mean(lv['calibration_stereo_rms']):.3f} px"
                         for lv in levels if lv["board_rms_px"] is not None and not lv["intrinsics"]) + ".",
             "Figure (true cameras): `benchmarks/results/figures/two_stage_vs_joint.png`."]
    report("two_stage_vs_joint", "Two-stage vs joint fit: Monte Carlo against the Cramér–Rao bound",
           f"Data: antenna preset, {args.duration:g} s at 150 fps; seeds independent per arm and level "
           f"(seed = 10000 × (arm index + 1) + k). Command: `{cmd}`.",
           ["cameras", "noise [px]", "mode", "parameter", "true", "seeds", "two-stage bias / RMSE",
            "joint bias / RMSE", "CRLB", "joint std", "efficiency [90 %]", "ratio"], table, "\n\n".join(notes),
           {"rows": rows, "loop_s_per_recording": loop_s, "batch_s_per_recording": batch_s, "wall_min": wall_min,
            "arms": [{k: v for k, v in lv.items() if not isinstance(v, np.ndarray)} for lv in levels]})


if __name__ == "__main__":
    main()
