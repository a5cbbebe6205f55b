"""refine_signals against its Cramér–Rao bound (crlb_signals) and against ERA alone.

Arms (100 seeds each by default; every seed a new noise realisation, defaults throughout:
``vgjax.identify(y, fs)`` gives the start, ``vgjax.refine_signals(y, fs, start)`` refines
it, both modes sets paired with the truth by ``vgjax.pair_modes``):

- ``three modes``: 1.3 / 2.9 / 4.4 Hz, damping 0.4 / 1.2 / 2 %, 6 channels with noise
  levels spread 10x (SNR per channel differs), 30 s at 50 Hz. Model-matched: damped
  sinusoids in white noise, the model refine_signals fits.
- ``slow, light``: 0.21 / 1.07 / 1.26 Hz, damping 0.03 / 0.14 / 0.06 % (the antenna's three
  lowest modes), 4 channels, 60 s at 30 Hz. Model-matched.
- ``single mode``: one channel, 2 Hz, 1 %, 20 s at 100 Hz; the bound is also the closed
  form of GUIDE §3. Model-matched.
- ``3-DOF chain, AR(1) noise``: not model-matched. A 3-mass spring chain with
  non-proportional dampers released from an initial displacement, its accelerations
  sampled by the state-space's exact discretisation, 16-bit quantised over ±2x the peak,
  plus coloured noise (AR(1), coefficient 0.6) that the white-noise bound does not
  assume; the bound there is the white-noise bound at the noise's variance.

Data made by others: KOMA's simulated shear frame (``tests/data/koma_shearframe_sim``:
ambient response, Newmark integration at 12 Hz, measurement noise), NExT correlations
(400 lags) → ``identify`` → ``refine_signals``, against the exact modal values. Neither
white noise nor a free decay: the standard errors do not apply there, the table says how
far off they are.

Efficiency = CRLB² / MSE per mode and parameter, with a 90 % bootstrap interval over
seeds (2000 resamples); ERA's RMSE over refine_signals' RMSE likewise. Failures: seeds where
a true mode is not paired (ERA missed it, or the fit ran away); the statistics use the seeds
where both methods found every mode.

    python benchmarks/signals_efficiency.py [--seeds 100]
"""

import argparse
import time
import warnings

import numpy as np
import scipy.linalg
from _common import report

import vgjax
from vgjax.joint.motion import modal_response


def chain_modes(fs: float):
    """A 3-mass chain (kg, N/m, N s/m) with non-proportional damping: its modes (f, zeta) and
    the free decay of its accelerations (3 channels, m/s^2) from an initial displacement."""
    m = np.array([1.0, 1.5, 0.8])
    k = np.array([4000.0, 3000.0, 2500.0])
    c = np.array([1.2, 0.4, 2.0])
    K = np.array([[k[0] + k[1], -k[1], 0], [-k[1], k[1] + k[2], -k[2]], [0, -k[2], k[2]]])
    Cd = np.array([[c[0] + c[1], -c[1], 0], [-c[1], c[1] + c[2], -c[2]], [0, -c[2], c[2]]])
    Mi = np.diag(1 / m)
    A = np.block([[np.zeros((3, 3)), np.eye(3)], [-Mi @ K, -Mi @ Cd]])
    lam = np.linalg.eigvals(A)
    lam = lam[lam.imag > 0]
    lam = lam[np.argsort(lam.imag)]
    wn = np.abs(lam)
    return A, wn / (2 * np.pi), -lam.real / wn


def chain_record(fs: float, T: int, rng):
    A, f, z = chain_modes(fs)
    Ad = scipy.linalg.expm(A / fs)
    x = np.r_[0.004, -0.002, 0.006, 0.0, 0.0, 0.0]
    acc = np.empty((T, 3))
    for i in range(T):
        acc[i] = (A @ x)[3:]
        x = Ad @ x
    return acc, f, z


def ar1(rng, shape, rho):
    e = rng.standard_normal(shape)
    out = np.empty(shape)
    out[0] = e[0]
    for i in range(1, shape[0]):
        out[i] = rho * out[i - 1] + np.sqrt(1 - rho**2) * e[i]
    return out


def arms():
    rng = np.random.default_rng(2026)
    three = dict(name="three modes", fs=50.0, T=1500, f=np.array([1.3, 2.9, 4.4]), z=np.array([0.004, 0.012, 0.02]),
                 shapes=rng.standard_normal((3, 6)) * np.exp(1j * rng.uniform(0, 2 * np.pi, 3))[:, None],
                 noise=np.array([0.01, 0.02, 0.05, 0.01, 0.03, 0.1]), matched=True)
    slow = dict(name="slow, light", fs=30.0, T=1800, f=np.array([0.21, 1.07, 1.26]),
                z=np.array([0.0003, 0.0014, 0.0006]),
                shapes=rng.standard_normal((3, 4)) * np.exp(1j * rng.uniform(0, 2 * np.pi, 3))[:, None],
                noise=np.array([0.05, 0.1, 0.05, 0.2]), matched=True)
    single = dict(name="single mode", fs=100.0, T=2000, f=np.array([2.0]), z=np.array([0.01]),
                  shapes=np.array([[np.exp(0.3j)]]), noise=np.array([0.1]), matched=True)
    acc, f, z = chain_record(200.0, 4000, rng)
    chain = dict(name="3-DOF chain, AR(1) noise", fs=200.0, T=4000, f=f, z=z, clean=acc,
                 noise=0.02 * np.abs(acc).max(axis=0), matched=False)
    return [three, slow, single, chain]


def record(arm, rng):
    t = np.arange(arm["T"]) / arm["fs"]
    if arm["matched"]:
        clean = np.asarray(modal_response(arm["f"], arm["z"], arm["shapes"], t))
        return clean + rng.standard_normal(clean.shape) * arm["noise"]
    clean = arm["clean"]
    y = clean + ar1(rng, clean.shape, 0.6) * arm["noise"]
    span = 2 * np.abs(clean).max(axis=0)
    step = 2 * span / 2**16
    return np.round(y / step) * step  # 16-bit quantisation over +-2x the peak


def bound(arm):
    if arm["matched"]:
        shapes = arm["shapes"]
    else:  # the truth's amplitudes: ERA on the noise-free record, then the exact linear fit
        clean = arm["clean"]
        m = vgjax.identify(clean, arm["fs"])
        fit = vgjax.refine_signals(clean, arm["fs"], m, noise=1e-9 * np.abs(clean).max())
        idx = vgjax.pair_modes(fit.modes, arm["f"])
        shapes = np.asarray(fit.modes.take(idx).shapes)
    modes = vgjax.Modes(frequency=arm["f"], damping=arm["z"], shapes=shapes, emac=np.ones(len(arm["f"])),
                        mpc=np.ones(len(arm["f"])))
    b = vgjax.crlb_signals(modes, arm["fs"], arm["T"] / arm["fs"], arm["noise"])
    out = {"frequency": b["frequency"], "damping": b["damping"]}
    if arm["name"] == "single mode":  # GUIDE 3 closed form
        fs, n = arm["fs"], np.arange(arm["T"])
        wn = 2 * np.pi * arm["f"][0]
        alpha = arm["z"][0] * wn / fs
        S = [np.sum(n**k * np.exp(-2 * alpha * n)) for k in range(3)]
        crb = 2 * arm["noise"][0] ** 2 / 1.0 * S[0] / (S[0] * S[2] - S[1] ** 2)
        out["closed_form"] = {"frequency": float(np.sqrt(crb) * fs / (2 * np.pi)),
                              "damping": float(np.sqrt(crb) * fs / wn)}
    return out


def bootstrap(err_a, err_b=None, bound_=None, n_boot=2000, seed=0):
    """Median-free statistics over seeds: efficiency CRLB^2/MSE (or RMSE ratio a/b) with a 90 % interval."""
    rng = np.random.default_rng(seed)
    n = len(err_a)
    stat = (lambda ia: bound_**2 / np.mean(err_a[ia] ** 2)) if err_b is None else (
        lambda ia: np.sqrt(np.mean(err_a[ia] ** 2) / np.mean(err_b[ia] ** 2)))
    boots = [stat(rng.integers(0, n, n)) for _ in range(n_boot)]
    return float(stat(np.arange(n))), float(np.percentile(boots, 5)), float(np.percentile(boots, 95))


def koma():
    """ERA and ERA + refine_signals on KOMA's shear frame (NExT correlations) against the exact modes."""
    from pathlib import Path

    folder = Path(__file__).parent.parent / "tests" / "data" / "koma_shearframe_sim"
    y = np.load(folder / "data_shearframe.npy")
    fs = 12.0
    wn = np.load(folder / "omega_n.npy")
    f_ref, z_ref = wn / (2 * np.pi), np.load(folder / "xi_ref.npy")
    # Newmark's average-acceleration rule lengthens the period by about (omega dt)^2 / 12
    f_newmark = f_ref / (1 + (wn / fs) ** 2 / 12)
    R = vgjax.next_correlations(y, 400)[1:]  # lag 0 carries the measurement noise
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        era = vgjax.identify(R, fs)
        fit = vgjax.refine_signals(R, fs, era)
    a, b = era.take(vgjax.pair_modes(era, f_ref)), fit.modes.take(vgjax.pair_modes(fit.modes, f_ref))
    rows = []
    for i in range(len(f_ref)):
        rows.append({"f_exact": float(f_ref[i]), "f_exact_newmark": float(f_newmark[i]),
                     "f_era": float(a.frequency[i]), "f_ml": float(b.frequency[i]),
                     "f_ml_std": float(b.frequency_std[i]), "zeta_exact": float(z_ref[i]),
                     "zeta_era": float(a.damping[i]), "zeta_ml": float(b.damping[i]),
                     "zeta_ml_std": float(b.damping_std[i])})
    return rows


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=100)
    args = parser.parse_args()
    rows, data = [], {"seeds": args.seeds, "arms": []}
    t_start = time.perf_counter()
    for a, arm in enumerate(arms()):
        b = bound(arm)
        n = len(arm["f"])
        est = {"era": np.full((args.seeds, 2, n), np.nan), "ml": np.full((args.seeds, 2, n), np.nan)}
        failures = {"era": 0, "ml": 0}
        t_ml = []
        for seed in range(args.seeds):
            rng = np.random.default_rng(1000 * (a + 1) + seed)
            y = record(arm, rng)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                era = vgjax.identify(y, arm["fs"])
                t0 = time.perf_counter()
                ml = vgjax.refine_signals(y, arm["fs"], era)
                t_ml.append(time.perf_counter() - t0)
            for key, modes in (("era", era), ("ml", ml.modes)):
                idx = vgjax.pair_modes(modes, arm["f"])
                failures[key] += int(np.any(idx < 0))
                m = modes.take(idx)
                est[key][seed] = [np.asarray(m.frequency), np.asarray(m.damping)]
        arm_data = {"name": arm["name"], "model_matched": arm["matched"], "frequency": arm["f"].tolist(),
                    "damping": arm["z"].tolist(), "bound": {k: np.asarray(v).tolist() if k != "closed_form" else v
                                                            for k, v in b.items()},
                    "failures": failures, "refine_signals_median_s": float(np.median(t_ml[1:])), "modes": []}
        for r in range(n):
            mode = {}
            for p, key in enumerate(("frequency", "damping")):
                truth = arm["f"][r] if key == "frequency" else arm["z"][r]
                # seeds where both methods found every true mode (a missed mode biases the others)
                ok = np.all(np.isfinite(est["ml"]), axis=(1, 2)) & np.all(np.isfinite(est["era"]), axis=(1, 2))
                e_ml = est["ml"][ok, p, r] - truth
                e_era = est["era"][ok, p, r] - truth
                eff = bootstrap(e_ml, bound_=b[key][r])
                eff_era = bootstrap(e_era, bound_=b[key][r])
                gain = bootstrap(e_era, e_ml)
                mode[key] = {"truth": float(truth), "bound": float(b[key][r]), "n": int(ok.sum()),
                             "ml_bias": float(np.mean(e_ml)), "ml_rmse": float(np.sqrt(np.mean(e_ml**2))),
                             "era_rmse": float(np.sqrt(np.mean(e_era**2))), "efficiency_ml": eff,
                             "efficiency_era": eff_era, "era_over_ml_rmse": gain}
                scale, unit = (1.0, "Hz") if key == "frequency" else (100.0, "%")
                rows.append([arm["name"] + ("" if arm["matched"] else " (not model-matched)"), str(r + 1), key,
                             f"{scale * truth:.4g}", f"{scale * b[key][r]:.3g} {unit}",
                             f"{eff[0]:.2f} ({eff[1]:.2f}–{eff[2]:.2f})", f"{eff_era[0]:.3f}",
                             f"{gain[0]:.2f} ({gain[1]:.2f}–{gain[2]:.2f})",
                             f"{failures['era']}/{failures['ml']}"])
            arm_data["modes"].append(mode)
        data["arms"].append(arm_data)
    data["koma"] = koma()
    data["wall_s"] = time.perf_counter() - t_start
    lines = ["", "KOMA shear frame (NExT correlations, 400 lags; exact values from the state matrix, and the "
             "frequency the Newmark integration at 12 Hz gives them, f / (1 + (ω Δt)²/12)):", "",
             "| mode | f exact [Hz] | f Newmark [Hz] | f ERA | f ERA + ML (± std) | ζ exact [%] | ζ ERA | "
             "ζ ERA + ML (± std) |", "|---|---|---|---|---|---|---|---|"]
    for i, r in enumerate(data["koma"]):
        lines.append(f"| {i + 1} | {r['f_exact']:.4f} | {r['f_exact_newmark']:.4f} | {r['f_era']:.4f} | "
                     f"{r['f_ml']:.4f} ± {r['f_ml_std']:.1e} | {100 * r['zeta_exact']:.3f} | "
                     f"{100 * r['zeta_era']:.3f} | {100 * r['zeta_ml']:.3f} ± {100 * r['zeta_ml_std']:.3f} |")
    koma_table = "\n".join(lines)
    closed = next(x for x in data["arms"] if x["name"] == "single mode")["bound"]
    notes = (f"{args.seeds} seeds per arm, {data['wall_s'] / 60:.1f} min in all. Efficiency = CRLB²/MSE (1: the "
             "estimator reaches the bound), 90 % bootstrap interval over seeds; ERA over ML = RMSE of "
             "`identify` alone over RMSE of `identify` + `refine_signals` on the same records. Failures: seeds "
             "with a true mode unpaired (ERA / ML), left out of both methods' statistics (refine_signals refines "
             "the modes it is given: a mode ERA missed stays missed, and its energy biases the others; the fit "
             "warns of it as an unexplained spectral peak). Single mode: crlb_signals gives "
             f"{closed['damping'][0]:.4g} in damping and {closed['frequency'][0]:.4g} Hz, the closed form of GUIDE §3 "
             f"{closed['closed_form']['damping']:.4g} and {closed['closed_form']['frequency']:.4g} Hz (the fit also "
             "estimates an offset). The chain arm's noise is coloured (AR(1), 0.6) and quantised: its bound "
             "assumes white noise of the same variance, so its efficiencies say how far the white-noise bound "
             "and standard errors hold off the model.") + "\n" + koma_table
    report("signals_efficiency", "refine_signals against crlb_signals and ERA alone",
           "Every fit with default settings: identify(y, fs), then refine_signals(y, fs, start).",
           ["arm", "mode", "parameter", "truth", "CRLB", "efficiency ML (90 % CI)", "efficiency ERA",
            "ERA / ML RMSE (90 % CI)", "failures ERA/ML"], rows, notes, data)


if __name__ == "__main__":
    main()
