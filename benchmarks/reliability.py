"""Faults real footage has, and what each does to the identified frequencies and damping.

Antenna preset (60 s, 150 fps, 0.1 px), the same seeds for every case. Model-matched:
the pixels come from the modal model and true cameras the joint fit uses, so the ratios
measure what each fault does, not accuracy outside the model. The joint fit
starts from a perturbed truth (frequency +0.1 %, damping x1.5, shapes x1.05) so that
this measures the estimator, not the start; two-stage runs on the data alone (a mode it
misses counts as a failure, not in its RMSE).

* clean: every observation present;
* dropouts + occlusion: 20 % of the observations dropped at random, targets 0, 6, 12
  hidden in camera 1 for 1 s;
* dropped frames: 1 % of the frames missing in every camera, put back as NaN rows at their
  true times (what ``Tracks.regularized`` does with a reader's time stamps) — and, for
  comparison, the same frames simply left out (time axis compressed);
* outliers: 1 % of the observations displaced by 5-50 px in a random direction
  (mis-tracks): with the default settings (both methods drop spikes first, a Hampel
  filter on every pixel track), with no defence (``despike_tracks=False``), and with the
  robust loss alone (``refine(robust="huber", despike_tracks=False)``).

Reported: per case the largest (over the 5 modes) ratio of the RMSE to the clean RMSE of
the same method, for frequency and damping.

    python benchmarks/reliability.py [--seeds 8] [--duration 60]
"""

import argparse
import time
import warnings

import numpy as np
from _common import report

import vgjax
from vgjax import simulate

FS = 150.0
OCCLUSION = (1, [0, 6, 12], 20.0, 21.0)


def start_from_truth(tr):
    return vgjax.Modes(frequency=tr.frequency * 1.001, damping=tr.damping * 1.5, shapes=tr.shapes * 1.05,
                       emac=np.ones(tr.frequency.size), mpc=np.ones(tr.frequency.size))


def errors(modes, truth, fs_scale=1.0):
    """(n, 2) frequency/damping errors against the truth, modes matched by frequency (NaN: missed)."""
    f = np.asarray(modes.frequency) * fs_scale
    z = np.asarray(modes.damping)
    out = np.full((truth.frequency.size, 2), np.nan)
    for i, (ft, zt) in enumerate(zip(truth.frequency, truth.damping)):
        if f.size:
            j = int(np.argmin(np.abs(f - ft)))
            if abs(f[j] / ft - 1) < 0.02:
                out[i] = f[j] - ft, z[j] - zt
    return out


def run_seed(seed, duration):
    rng = np.random.default_rng(1000 + seed)
    clean = simulate.antenna(noise_px=0.1, duration=duration, seed=seed)
    holes = simulate.antenna(noise_px=0.1, duration=duration, seed=seed, missing=0.2, occlusions=[OCCLUSION])
    tr = clean.truth
    init = start_from_truth(tr)
    T = clean.uv.shape[1]
    dropped = np.sort(rng.choice(np.arange(1, T - 1), size=T // 100, replace=False))
    uv_drop = clean.uv.copy()
    uv_drop[:, dropped] = np.nan
    uv_short = np.delete(clean.uv, dropped, axis=1)  # frames left out: the time axis is wrong after each
    uv_out, _ = simulate.mistracks(clean.uv, rng, fraction=0.01)
    cases = {"clean": (clean.uv, {}), "dropouts + occlusion": (holes.uv, {}),
             "dropped frames (NaN rows at true times)": (uv_drop, {}),
             "dropped frames left out (time axis wrong)": (uv_short, {}),
             "outliers 1 %, 5-50 px, defaults": (uv_out, {}),
             "outliers, no defence (despike_tracks=False)": (uv_out, {"despike_tracks": False}),
             "outliers, robust='huber' alone (two-stage: no defence)": (uv_out, {"despike_tracks": False,
                                                                                 "robust": "huber"})}
    out = {}
    for name, (uv, options) in cases.items():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            fit = vgjax.refine(clean.cameras, uv, FS, init, **options)
            joint = errors(fit.modes, tr)
            try:
                two = errors(vgjax.two_stage(clean.cameras, uv, FS,
                                             despike_tracks=options.get("despike_tracks", True))[0], tr)
            except vgjax.InputError:
                two = np.full_like(joint, np.nan)
        out[name] = {"joint": joint, "two_stage": two, "converged": bool(fit.converged)}
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=8)
    ap.add_argument("--duration", type=float, default=60.0)
    args = ap.parse_args()
    t0 = time.perf_counter()
    runs = []
    for s in range(args.seeds):
        runs.append(run_seed(s, args.duration))
        print(f"seed {s}: {time.perf_counter() - t0:.0f} s", flush=True)
    names = list(runs[0])
    rmse = {}
    for name in names:
        for method in ("joint", "two_stage"):
            e = np.stack([r[name][method] for r in runs])  # (seeds, n, 2)
            rmse[name, method] = np.sqrt(np.nanmean(e**2, axis=0)), int(np.isnan(e[..., 0]).sum())
    rows, data = [], []
    for name in names:
        cells = [name]
        entry = {"case": name, "converged": sum(r[name]["converged"] for r in runs)}
        for method in ("joint", "two_stage"):
            ratio = rmse[name, method][0] / rmse["clean", method][0]
            worst_f, worst_z = np.nanmax(ratio[:, 0]), np.nanmax(ratio[:, 1])
            missed = rmse[name, method][1]
            cells += [f"{worst_f:.2f}", f"{worst_z:.2f}"]
            if method == "two_stage":
                cells.append(str(missed))
            entry[method] = {"rmse_frequency_hz": rmse[name, method][0][:, 0].tolist(),
                             "rmse_damping": rmse[name, method][0][:, 1].tolist(),
                             "worst_ratio_frequency": float(worst_f), "worst_ratio_damping": float(worst_z),
                             "missed_modes": missed}
        cells.append(f"{entry['converged']}/{args.seeds}")
        rows.append(cells)
        data.append(entry)
    clean_j, clean_2 = rmse["clean", "joint"][0], rmse["clean", "two_stage"][0]
    notes = ("Ratios are the largest over the 5 modes of RMSE(case) / RMSE(clean) for the same method. Clean "
             "RMSE, joint: frequency " + ", ".join(f"{v:.2g}" for v in clean_j[:, 0]) + " Hz; damping "
             + ", ".join(f"{v:.2g}" for v in clean_j[:, 1]) + ". Two-stage: frequency "
             + ", ".join(f"{v:.2g}" for v in clean_2[:, 0]) + " Hz; damping "
             + ", ".join(f"{v:.2g}" for v in clean_2[:, 1]) + ".")
    report("reliability", "Faults and their effect on the identified modes",
           f"Data: antenna preset, {args.duration:g} s, 0.1 px, {args.seeds} seeds (same seeds in every case). "
           f"Command: `python benchmarks/reliability.py --seeds {args.seeds}`; {time.perf_counter() - t0:.0f} s.",
           ["case", "joint f ratio", "joint ζ ratio", "two-stage f ratio", "two-stage ζ ratio",
            "two-stage missed modes", "joint converged"], rows, notes, {"cases": data, "seeds": args.seeds})


if __name__ == "__main__":
    main()
