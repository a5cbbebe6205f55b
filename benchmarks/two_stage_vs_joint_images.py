"""The Monte Carlo's model-mismatch arm: from rendered pixels through vgjax's own tracker.

In `two_stage_vs_joint.py` the pixels are the fitted model's projections plus Gaussian
noise. Here nothing the estimators see comes from their own model:

- the frames are rendered with another image formation than the tracker's corner model
  (`simulate.render(..., formation="optical")`: a sharp printed checker on an 8x8
  sub-pixel grid, a Gaussian lens PSF of 0.8 px, area integration over each pixel, photon
  noise at 2 e-/DN and 6 e- read noise, 12-bit quantisation);
- the targets are detected in frame 0, matched between the cameras along epipolar lines
  and tracked by `vgjax.tracking.track` (the pixel noise and any tracker bias are what the
  tracker makes of those images);
- both methods get calibrated cameras (`simulate.calibrated_cameras`, board RMS 0.1 px),
  not the true ones.

Then `vgjax.two_stage` and `vgjax.refine` with default settings, paired with the truth by
frequency (`vgjax.pair_modes`; the calibrated world frame differs from the truth's, so
shapes are not compared). The bound is `vgjax.crlb` at the true cameras and at the pixel
noise the joint fit reports (its `rms_px`, median over seeds; the bound scales with it).

    python benchmarks/two_stage_vs_joint_images.py [--seeds 4] [--duration 60]
"""

import argparse
import time
import warnings

import numpy as np
from _common import report
from two_stage_vs_joint import bootstrap_efficiency

import vgjax
from vgjax import simulate, tracking


def one(seed: int, duration: float):
    ex = simulate.antenna(noise_px=0.0, duration=duration, seed=seed)
    cams, info = simulate.calibrated_cameras(ex.cameras, 0.1, seed=seed)
    videos = [simulate.render(ex, c, formation="optical", seed=seed) for c in range(len(ex.cameras))]
    t0 = time.perf_counter()
    uv0 = tracking.match_targets(cams, [tracking.detect_targets(v[0]) for v in videos])
    tracks = tracking.track(videos, uv0)
    t_track = time.perf_counter() - t0
    # tracking error against the exact positions (targets in camera 0's detection order)
    order = np.argmin(np.linalg.norm(uv0[0][:, None] - videos[0].uv_true[0][None], axis=-1), axis=1)
    err = np.stack([tracks.uv[c] - videos[c].uv_true[:, order] for c in range(len(videos))])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        modes, _ = vgjax.two_stage(cams, tracks.uv, ex.fs)
        fit = vgjax.refine(cams, tracks.uv, ex.fs, modes)
    out = {"seed": seed, "n_targets": int(uv0.shape[1]), "track_s": t_track,
           "track_rms_px": float(np.sqrt(np.nanmean(err**2))), "track_bias_px": np.nanmean(err, axis=(0, 1, 2)).tolist(),
           "calibration_stereo_rms_px": float(info["stereo_rms"][0]), "joint_rms_px": float(fit.rms_px),
           "joint_converged": bool(fit.converged)}
    f_true = np.asarray(ex.truth.frequency)
    for key, m in (("two_stage", modes), ("joint", fit.modes)):
        idx = vgjax.pair_modes(m, f_true)
        p = m.take(idx)
        out[key] = np.stack([np.asarray(p.frequency), np.asarray(p.damping)], -1).tolist()
        if key == "joint":
            out["joint_std"] = np.stack([np.asarray(p.frequency_std), np.asarray(p.damping_std)], -1).tolist()
    return out, ex


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--duration", type=float, default=60.0)
    args = ap.parse_args()
    t_start = time.perf_counter()
    runs = []
    for k in range(args.seeds):
        t0 = time.perf_counter()
        r, ex = one(50_000 + k, args.duration)
        runs.append(r)
        print(f"seed {r['seed']}: {r['n_targets']} targets, tracking {r['track_s']:.0f} s (rms error "
              f"{r['track_rms_px']:.4f} px), joint rms {r['joint_rms_px']:.4f} px, {time.perf_counter() - t0:.0f} s",
              flush=True)
    truth = ex.truth
    noise = float(np.median([r["joint_rms_px"] for r in runs]))
    bound = vgjax.crlb(ex.cameras, truth.X0, truth.modes, ex.fs, args.duration, noise)
    crlb = np.stack([bound["frequency"], bound["damping"]], -1)
    true = np.stack([truth.frequency, truth.damping], -1)
    rng = np.random.default_rng(0)
    rows, table = [], []
    for i in range(true.shape[0]):
        for q, name in enumerate(("frequency", "damping")):
            row = {"mode": i + 1, "parameter": name, "true": float(true[i, q]), "crlb_std": float(crlb[i, q])}
            for method in ("two_stage", "joint"):
                v = np.array([r[method][i][q] for r in runs], float)
                ok = np.isfinite(v)
                e = v[ok] - true[i, q]
                row[f"{method}_n"] = int(ok.sum())
                row[f"{method}_bias"] = float(np.mean(e)) if e.size else float("nan")
                row[f"{method}_rmse"] = float(np.sqrt(np.mean(e**2))) if e.size else float("nan")
                if method == "joint" and e.size:
                    row["efficiency"], row["efficiency_lo"], row["efficiency_hi"] = bootstrap_efficiency(
                        e, crlb[i, q] ** 2, rng)
                    std = np.array([r["joint_std"][i][q] for r in runs], float)[ok]
                    row["joint_reported_std"] = float(np.median(std))
                    row["joint_z_rms"] = float(np.sqrt(np.mean((e / std) ** 2)))
            row["rmse_ratio"] = row["two_stage_rmse"] / row["joint_rmse"]
            rows.append(row)
            unit = (lambda x: f"{x:.3g} Hz") if q == 0 else (lambda x: f"{100 * x:.3g} %")
            table.append([str(i + 1), name, unit(row["true"]), f"{row['two_stage_n']} / {row['joint_n']}",
                          f"{unit(row['two_stage_bias'])} / {unit(row['two_stage_rmse'])}",
                          f"{unit(row['joint_bias'])} / {unit(row['joint_rmse'])}", unit(row["crlb_std"]),
                          unit(row["joint_reported_std"]), f"{row['joint_z_rms']:.2f}",
                          f"{row['efficiency']:.2f} [{row['efficiency_lo']:.2f}, {row['efficiency_hi']:.2f}]",
                          f"{row['rmse_ratio']:.3g}"])
    wall = (time.perf_counter() - t_start) / 60
    track_rms = np.median([r["track_rms_px"] for r in runs])
    notes = (f"{args.seeds} seeds (recordings), {wall:.0f} min in all; rendering + detection + tracking "
             f"{np.median([r['track_s'] for r in runs]):.0f} s per recording (median). Tracking error against the "
             f"exact positions: {track_rms:.4f} px RMS (median over recordings); joint fit rms {noise:.4f} px. "
             "Joint fits converged: " + f"{sum(r['joint_converged'] for r in runs)}/{len(runs)}. Columns as in "
             "`two_stage_vs_joint.md`; z rms = RMS of (joint error / its reported standard error) over the seeds "
             "(1 when the reported errors are honest). With this few seeds the efficiency intervals are wide: "
             "this arm checks that the chain from pixels stays inside the statistics, not the efficiency's "
             "second digit.")
    report("two_stage_vs_joint_images", "Monte Carlo, model-mismatch arm: optical rendering, vgjax tracking, "
           "calibrated cameras",
           f"Data: antenna preset, {args.duration:g} s at 150 fps, frames rendered with formation='optical' "
           "(sharp checker, 8x8 area integration, 0.8 px PSF, photon + read noise, 12 bit), tracked by "
           "vgjax.track; cameras from simulate.calibrated_cameras at 0.1 px board RMS. Command: "
           f"`python benchmarks/two_stage_vs_joint_images.py --seeds {args.seeds} --duration {args.duration:g}`.",
           ["mode", "parameter", "true", "seeds", "two-stage bias / RMSE", "joint bias / RMSE",
            "CRLB at the fit's noise", "joint std", "z rms", "efficiency [90 %]", "ratio"], table, notes,
           {"rows": rows, "runs": runs, "noise_px": noise, "wall_min": wall})


if __name__ == "__main__":
    main()
