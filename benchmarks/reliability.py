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
the same method, for frequency and damping (``results/reliability.md``).

A second part (``results/reliability_signals.md``) measures the faults of the third
reliability review on data made another way: signals of two decaying modes (1.3 and
2.9 Hz, damping 1 % and 2 %) on 3 channels at 50 Hz, 60 s, 1 % noise, independent noise per
seed, identified by ``identify`` and refined by ``refine_signals`` with their defaults:

* complex shapes (phase steps of 0.3 and 0.6 rad between channels: non-proportional
  damping, or channels sampled at offsets; MPC down to ~0.4);
* sensor flaws, none of them in the fitted model: a constant offset per channel, a
  duplicated channel, a dead (all-zero) channel, a linear drift (2, -1, 0.5 over the record,
  200x the noise).

Reported per case: records with both modes found, modes found that are not in the data
(and any above Nyquist), the RMSE ratio to the clean case, the coverage of the reported
95 % intervals, and the records with a warning. And (``results/reliability_matching.md``)
stereo matching of rendered plates
(``match_subsets``, a horizontal and a vertical 300 mm / 60 mm baseline at 1 m): points
accepted and accepted points off the true correspondence by more than 0.5 px, for stripes
(every depth alike along the epipolar curve, or the pattern repeating along it) and speckle.

    python benchmarks/reliability.py [--seeds 8] [--duration 60] [--signal-seeds 20] [--part all|antenna|signals|matching]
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


SIGNAL_FS, SIGNAL_F, SIGNAL_ZETA = 50.0, np.array([1.3, 2.9]), np.array([0.01, 0.02])
SIGNAL_SHAPES = np.array([[1.0, 0.7, -0.5], [0.6, -0.8, 0.9]])


def two_mode_signals(seed, phase_step=0.0, duration=60.0, noise=0.01):
    """(T, 3) free decay of the two modes; ``phase_step`` rad between neighbouring channels."""
    from vgjax.joint.motion import modal_response

    psi = SIGNAL_SHAPES * np.exp(1j * phase_step * np.arange(3))[None]
    t = np.arange(int(duration * SIGNAL_FS)) / SIGNAL_FS
    y = np.asarray(modal_response(SIGNAL_F, SIGNAL_ZETA, psi, t))
    return y + noise * np.random.default_rng(50_000 + seed).standard_normal(y.shape)


SIGNAL_CASES = {
    # name: (how vgjax handles it, the clean record y (T, 3) and times t -> the faulty one, refine_signals options)
    "clean, real shapes": ("", None, {}),
    "complex shapes, 0.3 rad between channels": ("MPC is reported, not a filter", None, {}),
    "complex shapes, 0.6 rad between channels (MPC ~0.4)": ("MPC is reported, not a filter", None, {}),
    "constant offset per channel (5, -3, 10)": ("an offset per channel is part of the free-decay model",
                                               lambda y, t: y + [5.0, -3.0, 10.0], {}),
    "duplicated channel": ("—", lambda y, t: np.c_[y, y[:, 0]], {}),
    "dead (all-zero) channel": ("—", lambda y, t: np.c_[y, np.zeros(len(y))], {}),
    "linear drift (2, -1, 0.5 over the record)": ("ModelWarning: the residuals drift",
                                                  lambda y, t: y + np.outer(t / t[-1], [2.0, -1.0, 0.5]), {}),
    "the same drift, refine_signals(drift=1)": ("a polynomial drift per channel is fitted",
                                                lambda y, t: y + np.outer(t / t[-1], [2.0, -1.0, 0.5]),
                                                {"drift": 1}),
}


def run_signal_seed(seed):
    """Per case: identify + refine_signals with defaults on one record."""
    out = {}
    for name, (_, fault, options) in SIGNAL_CASES.items():
        step = 0.3 if "0.3 rad" in name else 0.6 if "0.6 rad" in name else 0.0
        y = two_mode_signals(seed, phase_step=step)
        y = fault(y, np.arange(len(y)) / SIGNAL_FS) if fault else y
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            found = vgjax.identify(y, SIGNAL_FS)
            fit = vgjax.refine_signals(y, SIGNAL_FS, found, **options) if found.n_modes else None
        f = np.asarray(found.frequency)
        pair = [int(np.argmin(np.abs(f - ft))) if f.size and np.min(np.abs(f / ft - 1)) < 0.02 else -1
                for ft in SIGNAL_F]
        err = np.full((2, 2), np.nan)
        std = np.full((2, 2), np.nan)
        if fit is not None:
            m = fit.modes
            for i, j in enumerate(pair):
                if j >= 0:
                    err[i] = float(m.frequency[j]) - SIGNAL_F[i], float(m.damping[j]) - SIGNAL_ZETA[i]
                    std[i] = float(m.frequency_std[j]), float(m.damping_std[j])
        out[name] = {"found_both": all(j >= 0 for j in pair), "spurious": int(f.size - sum(j >= 0 for j in pair)),
                     "above_nyquist": int(np.sum(f > SIGNAL_FS / 2)), "err": err, "std": std,
                     "warned": any(issubclass(w.category, vgjax.VgjaxWarning) for w in caught),
                     "warnings": sorted({str(w.message)[:100] for w in caught
                                         if issubclass(w.category, vgjax.VgjaxWarning)})}
    return out


def matching_cases(n_seeds):
    """Stereo matching of a still rendered plate: (accepted, wrong > 0.5 px, points) per case and seed."""
    from vgjax import simulate, tracking

    K = np.array([[1000.0, 0.0, 80.0], [0.0, 1000.0, 32.0], [0.0, 0.0, 1.0]])

    def camera(dx=0.0, dy=0.0):
        return simulate.look_at(K, center=(100.0 + dx, 25.0 + dy, 1000.0), target=(100.0, 25.0, 0.0),
                                up=(0.0, -1.0, 0.0), image_size=(160, 64))

    def true_match(cameras, pts):
        origin = np.asarray(-cameras[0].R.T @ cameras[0].tvec)
        x, y = (np.asarray(a) for a in cameras[0].pixels_to_normalized(pts[:, 0], pts[:, 1]))
        rays = np.stack([x, y, np.ones_like(x)], axis=1) @ np.asarray(cameras[0].R)
        return np.asarray(cameras[1].project(origin + (-origin[2] / rays[:, 2:3]) * rays))

    cases = {"stripes, baseline along the stripes": ("stripes", (camera(-150.0), camera(150.0)), None),
             "stripes, baseline across the stripes": ("stripes", (camera(dy=-30.0), camera(dy=30.0)), None),
             "stripes, across, depth range 995-1005 mm": ("stripes", (camera(dy=-30.0), camera(dy=30.0)),
                                                          (995.0, 1005.0)),
             "speckle, baseline along x": ("speckle", (camera(-150.0), camera(150.0)), None)}
    out = {name: [] for name in cases}
    for seed in range(n_seeds):
        for name, (pattern, cameras, depth) in cases.items():
            frames = [simulate.render_surface(c, lambda s, t: np.zeros((len(s), 3)), 1, 100.0, pattern=pattern,
                                              size_mm=(200, 50), feature_mm=2.5, seed=seed, supersample=2)[0]
                      for c in cameras]
            pts = tracking.select_points(frames[0], subset=(15, 15), grid=12, direction="gradient",
                                         roi=(30, 12, 100, 40))
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                uv0 = tracking.match_subsets(list(cameras), frames, pts, subset=(21, 21), depth_range_mm=depth)
            err = np.linalg.norm(uv0[1] - true_match(cameras, pts), axis=1)
            ok = np.isfinite(err)
            out[name].append((int(ok.sum()), int((err[ok] > 0.5).sum()), len(pts),
                              float(err[ok].max()) if ok.any() else float("nan")))
    return out


def signals_part(n_seeds):
    t0 = time.perf_counter()
    runs = [run_signal_seed(s) for s in range(n_seeds)]
    print(f"signals: {time.perf_counter() - t0:.0f} s", flush=True)
    clean = "clean, real shapes"

    def rmse(name):
        e = np.stack([r[name]["err"] for r in runs])  # (seeds, mode, f/zeta)
        return np.sqrt(np.nanmean(e**2, axis=0))

    rows, data = [], []
    for name, (handled, _, _) in SIGNAL_CASES.items():
        e = np.stack([r[name]["err"] for r in runs])
        sd = np.stack([r[name]["std"] for r in runs])
        inside = np.abs(e) <= 1.96 * sd
        covered = [f"{100 * np.mean(inside[..., k][np.isfinite(e[..., k])]):.0f} %" for k in (0, 1)]
        ratio = rmse(name) / rmse(clean)
        warned = sum(r[name]["warned"] for r in runs)
        rows.append([name, handled or "—", f"{sum(r[name]['found_both'] for r in runs)}/{n_seeds}",
                     str(sum(r[name]["spurious"] for r in runs)), str(sum(r[name]["above_nyquist"] for r in runs)),
                     f"{np.nanmax(ratio[:, 0]):.2f}", f"{np.nanmax(ratio[:, 1]):.2f}", covered[0], covered[1],
                     f"{warned}/{n_seeds}"])
        data.append({"case": name, "rmse_frequency_hz": rmse(name)[:, 0].tolist(),
                     "rmse_damping": rmse(name)[:, 1].tolist(),
                     "found_both": sum(r[name]["found_both"] for r in runs),
                     "spurious": sum(r[name]["spurious"] for r in runs),
                     "warnings": sorted({w for r in runs for w in r[name]["warnings"]})})
    c = rmse(clean)
    notes = ("Ratios: the larger over the 2 modes of RMSE(case) / RMSE(clean), after refine_signals (frequency, "
             f"damping). Clean RMSE: frequency {c[0, 0]:.2g}, {c[1, 0]:.2g} Hz; damping {c[0, 1]:.2g}, "
             f"{c[1, 1]:.2g}. Coverage: the share of (record, mode) whose error is within 1.96 reported standard "
             "errors. 'Warned': records with any vgjax warning (the messages are in the .json).")
    report("reliability_signals", "Faults of signals and sensors",
           f"Data: two modes (1.3, 2.9 Hz; damping 0.01, 0.02) on 3 channels, 50 Hz, 60 s, 1 % noise, "
           f"{n_seeds} seeds; defaults of identify and refine_signals unless the row says otherwise. The complex "
           "shapes are inside refine_signals' model, the sensor flaws are not. Command: "
           f"`python benchmarks/reliability.py --part signals --signal-seeds {n_seeds}`; "
           f"{time.perf_counter() - t0:.0f} s.",
           ["case", "how it is handled", "both modes found", "modes not in the data", "above Nyquist",
            "f ratio", "ζ ratio", "f coverage", "ζ coverage", "warned"], rows, notes,
           {"cases": data, "seeds": n_seeds})


def matching_part(n_patterns):
    t1 = time.perf_counter()
    rows, data = [], []
    for name, per_seed in matching_cases(n_patterns).items():
        acc, wrong, total = (sum(v[k] for v in per_seed) for k in range(3))
        worst = np.nanmax([v[3] for v in per_seed]) if acc else float("nan")
        rows.append([name, f"{acc}/{total}", str(wrong), f"{worst:.2f}" if acc else "—"])
        data.append({"case": name, "accepted": acc, "wrong": wrong, "points": total, "worst_px": float(worst)})
    report("reliability_matching", "Stereo matching where the texture repeats",
           "match_subsets (defaults: 21 px subsets, ZNCC >= 0.8, a match that is not unique is NaN with the reason "
           "'ambiguous') on still rendered plates (render_surface: perspective, PSF, photon and read noise), two "
           "cameras at 1 m, 160 x 64 px, 15 px subsets selected on a 12 px grid (select_points, direction="
           f"'gradient'), {n_patterns} pattern seeds. Command: `python benchmarks/reliability.py --part matching "
           f"--signal-seeds {5 * n_patterns}`; {time.perf_counter() - t1:.0f} s.",
           ["case", "points accepted", "accepted but > 0.5 px off", "worst accepted error, px"], rows,
           "Stripes along the baseline: every depth looks alike along the epipolar curve. Across it: the stripes "
           "repeat along the curve, unique only once a depth range leaves one period.", {"cases": data, "pattern_seeds": n_patterns})


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=8)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--signal-seeds", type=int, default=20)
    ap.add_argument("--part", choices=("all", "antenna", "signals", "matching"), default="all")
    args = ap.parse_args()
    if args.part in ("all", "signals"):
        signals_part(args.signal_seeds)
    if args.part in ("all", "signals", "matching"):
        matching_part(max(1, args.signal_seeds // 5))
    if args.part in ("signals", "matching"):
        return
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
