"""Joint fit with missing data and unsynchronised cameras (antenna preset, 0.1 px).

Three cases on the same seeds, each started from the same perturbed truth (frequency
+0.1 %, damping ×1.5, shapes ×1.05: this measures the estimator, not the start; with
36 % of the frames short of two views, two-stage ERA misses the 0.21 Hz mode on most
degraded recordings and cannot supply a start for it):

* complete: every observation present;
* degraded: 20 % of the observations dropped at random and targets 0, 6, 12 occluded in
  camera 1 for 1 s (20–21 s into the record);
* degraded + sync: as degraded, camera 1 sampling 0.3 frame late, `time_offsets=True`.

Reported: per mode the RMSE of frequency and damping over the seeds, the degraded /
complete RMSE ratio (target <= 2), and the time-offset error in frames (target <= 0.02).

    python benchmarks/joint_missing_sync.py [--seeds 20] [--duration 60]
"""

import argparse
import time

import numpy as np
from _common import report

import vgjax
from vgjax import simulate

OFFSET_FRAMES = 0.3
OCCLUSION = (1, [0, 6, 12], 20.0, 21.0)


def fit_case(seed, duration, degraded, offset):
    fs = 150.0
    kw = dict(missing=0.2, occlusions=[OCCLUSION]) if degraded else {}
    if offset:
        kw["time_offsets"] = [0.0, OFFSET_FRAMES / fs]
    ex = simulate.antenna(noise_px=0.1, duration=duration, fs=fs, seed=seed, **kw)
    tr = ex.truth
    start = vgjax.Modes(frequency=tr.frequency * 1.001, damping=tr.damping * 1.5, shapes=tr.shapes * 1.05,
                        emac=np.ones(tr.frequency.size), mpc=np.ones(tr.frequency.size))
    fit = vgjax.refine(ex.cameras, ex.uv, ex.fs, start, time_offsets=offset)
    err = np.stack([np.asarray(fit.modes.frequency) - ex.truth.frequency,
                    np.asarray(fit.modes.damping) - ex.truth.damping], -1)  # (n, 2)
    tau_err = float(fit.time_offsets[1]) * fs - OFFSET_FRAMES if offset else np.nan
    return err, tau_err, bool(fit.converged), float(fit.rms_px)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--duration", type=float, default=60.0)
    args = ap.parse_args()
    cases = {"complete": (False, False), "degraded": (True, False), "degraded + sync": (True, True)}
    out = {}
    for name, (degraded, offset) in cases.items():
        t0 = time.perf_counter()
        res = [fit_case(s, args.duration, degraded, offset) for s in range(args.seeds)]
        out[name] = {"rmse": np.sqrt(np.mean(np.stack([r[0] for r in res]) ** 2, axis=0)),
                     "tau_err": np.array([r[1] for r in res]), "converged": sum(r[2] for r in res),
                     "rms_px": float(np.median([r[3] for r in res]))}
        print(f"{name}: {args.seeds} seeds in {time.perf_counter() - t0:.0f} s", flush=True)
    truth = simulate.antenna(noise_px=0.0, duration=1.0)
    rows, data_rows = [], []
    for k, (f, z) in enumerate(zip(truth.truth.frequency, truth.truth.damping)):
        for q, (par, fmt) in enumerate((("frequency", lambda v: f"{v:.3g} Hz"),
                                        ("damping", lambda v: f"{100 * v:.3g} %"))):
            vals = [out[c]["rmse"][k, q] for c in cases]
            rows.append([str(k + 1), par, fmt((f, z)[q]), *map(fmt, vals),
                         f"{vals[1] / vals[0]:.2f}", f"{vals[2] / vals[0]:.2f}"])
            data_rows.append({"mode": k + 1, "parameter": par, **{c: v for c, v in zip(cases, vals)}})
    tau = out["degraded + sync"]["tau_err"]
    worst = max(float(r[-2]) for r in rows), max(float(r[-1]) for r in rows)
    notes = (f"Time offset (true {OFFSET_FRAMES} frame): error median {np.median(np.abs(tau)):.4f}, "
             f"max {np.max(np.abs(tau)):.4f} frame over {tau.size} seeds.\n\n"
             f"Largest RMSE ratio to complete data: degraded {worst[0]:.2f}, degraded + sync {worst[1]:.2f}. "
             "Converged fits: " + ", ".join(f"{c} {out[c]['converged']}/{args.seeds}" for c in cases)
             + ". Median rms_px: " + ", ".join(f"{c} {out[c]['rms_px']:.4f}" for c in cases) + ".")
    report("joint_missing_sync", "Joint fit: missing data, occlusion and camera time offset",
           f"Data: antenna preset, {args.duration:g} s, 0.1 px, {args.seeds} seeds; degraded = 20 % dropped "
           f"+ targets 0, 6, 12 occluded in camera 1 for 1 s. Command: "
           f"`python benchmarks/joint_missing_sync.py --seeds {args.seeds} --duration {args.duration:g}`.",
           ["mode", "parameter", "true", "RMSE complete", "RMSE degraded", "RMSE degraded + sync",
            "ratio degraded", "ratio degraded + sync"], rows, notes,
           {"rows": data_rows, "tau_error_frames": tau.tolist(),
            "converged": {c: out[c]["converged"] for c in cases}})


if __name__ == "__main__":
    main()
