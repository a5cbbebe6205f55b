"""Experiment design: does the layout that lowers the bound lower the realised errors?

For two structures, starting from a given layout:

1. ``vgjax.design.optimize_cameras`` (criterion ``"damping"``, default constraints, planned
   on a 10 s record: the layout acts per frame, so the optimum hardly moves with the
   record length) and the damping bound of every mode on the start layout and the plan
   at the full record length;
2. a Monte Carlo (``--seeds`` recordings per layout) on both layouts through what a
   user runs: ``vgjax.two_stage`` then ``vgjax.refine`` with default settings, both given
   calibrated cameras (``simulate.calibrated_cameras`` at 0.1 px board RMS, redrawn per
   recording), not the true ones; the realised joint RMSE ratio start / plan per mode,
   with a 90 % bootstrap interval, against the predicted bound ratio.

Structures:

- the antenna preset (the team tuned the tools on it), paper layout: 2 cameras 1.5 m in
  front, 0.8 m apart; 60 s at 150 fps, 0.1 px;
- a cantilever steel beam the team did not tune on: a 1.2 m Euler-Bernoulli beam of
  40 x 8 mm section (10 Hermite elements, its two weak-axis and first strong-axis bending
  modes, Rayleigh-like damping guesses 0.5 / 0.3 / 0.4 %), 12 targets along it, tip
  amplitudes of a few mm, 30 s at 100 fps; start layout: 2 cameras 2 m in front of the
  beam, 1 m apart, looking along the weak-axis bending direction (which then moves the
  targets mostly in depth).

    python benchmarks/design.py [--seeds 50]
"""

import argparse
import time
import warnings

import numpy as np
from _common import report

import vgjax
from vgjax import design, simulate


#: Record length the layouts are planned on, s (the Monte Carlo uses each case's full length).
PLAN_S = 10.0


def beam_modes():
    """Cantilever beam (x along the beam, y the weak bending axis, z the strong one): the
    two lowest weak-axis modes and the lowest strong-axis mode, from a 10-element FE model."""
    E, rho, L, b, h, n_el = 210e3, 7.85e-9, 1200.0, 40.0, 8.0, 10  # N/mm^2, t/mm^3, mm
    A, Iw, Is = b * h, b * h**3 / 12, h * b**3 / 12
    le = L / n_el

    def matrices(I):
        k = E * I / le**3 * np.array([[12, 6 * le, -12, 6 * le], [6 * le, 4 * le**2, -6 * le, 2 * le**2],
                                      [-12, -6 * le, 12, -6 * le], [6 * le, 2 * le**2, -6 * le, 4 * le**2]])
        m = rho * A * le / 420 * np.array([[156, 22 * le, 54, -13 * le], [22 * le, 4 * le**2, 13 * le, -3 * le**2],
                                           [54, 13 * le, 156, -22 * le], [-13 * le, -3 * le**2, -22 * le, 4 * le**2]])
        N = 2 * (n_el + 1)
        K, M = np.zeros((N, N)), np.zeros((N, N))
        for e in range(n_el):
            i = slice(2 * e, 2 * e + 4)
            K[i, i] += k
            M[i, i] += m
        K, M = K[2:, 2:], M[2:, 2:]  # clamped at x = 0
        w2, V = np.linalg.eig(np.linalg.solve(M, K))
        order = np.argsort(w2.real)
        return np.sqrt(w2.real[order]) / (2 * np.pi), V[:, order].real

    f_w, V_w = matrices(Iw)
    f_s, V_s = matrices(Is)
    nodes = np.linspace(0, L, n_el + 1)[1:]  # the free nodes
    targets = np.linspace(1, n_el, 12).round().astype(int) - 1
    X0 = np.stack([nodes[targets] - L / 2, np.zeros(12), np.zeros(12)], axis=1)
    X0[:, 1] = 30.0 * (np.arange(12) % 2 - 0.5)  # targets on both edges of the beam's face
    shapes, freqs = [], []
    for f, V, axis, amp in ((f_w[0], V_w[:, 0], 1, 5.0), (f_w[1], V_w[:, 1], 1, 2.0), (f_s[0], V_s[:, 0], 2, 1.5)):
        w = V[0::2][targets]
        s = np.zeros((12, 3), complex)
        s[:, axis] = amp * w / np.abs(w).max()
        shapes.append(s)
        freqs.append(f)
    order = np.argsort(freqs)
    return (X0, np.asarray(freqs)[order], np.array([0.005, 0.003, 0.004])[order],
            np.asarray(shapes)[order])


def beam_cameras():
    K = np.array([[1400.0, 0.0, 640.0], [0.0, 1400.0, 400.0], [0.0, 0.0, 1.0]])
    # looking along +y... the cameras stand on the y axis, 2 m away, 1 m apart along the beam
    return [simulate.look_at(K, (x, -2000.0, 300.0), up=(0.0, 0.0, 1.0), image_size=(1280, 800))
            for x in (-500.0, 500.0)]


def monte_carlo(cameras, X0, modes, fs, duration, seeds, offset):
    est, fails = [], 0
    truth_f, truth_z = np.asarray(modes["frequency"]), np.asarray(modes["damping"])
    for k in range(seeds):
        seed = offset + k
        ex = simulate.experiment(cameras, X0, modes, fs, duration, 0.1, seed=seed)
        cams, _ = simulate.calibrated_cameras(cameras, 0.1, seed=seed)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            two, _ = vgjax.two_stage(cams, ex.uv, fs)
            if two.n_modes == 0:
                fails += 1
                continue
            fit = vgjax.refine(cams, ex.uv, fs, two)
        idx = vgjax.pair_modes(fit.modes, truth_f)
        if np.any(idx < 0):
            fails += 1
            continue
        est.append(np.asarray(fit.modes.take(idx).damping))
    return np.asarray(est) - truth_z, fails


def ratio_ci(err_a, err_b, rng, n_boot=2000):
    """RMSE(a) / RMSE(b) per mode and its 90 % bootstrap interval (independent resampling)."""
    r = np.sqrt(np.mean(err_a**2, 0) / np.mean(err_b**2, 0))
    boots = []
    for _ in range(n_boot):
        a = err_a[rng.integers(0, len(err_a), len(err_a))]
        b = err_b[rng.integers(0, len(err_b), len(err_b))]
        boots.append(np.sqrt(np.mean(a**2, 0) / np.mean(b**2, 0)))
    lo, hi = np.percentile(boots, [5, 95], axis=0)
    return r, lo, hi


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=50)
    args = ap.parse_args()
    t_start = time.perf_counter()
    ant = simulate.antenna(noise_px=0.0, duration=1.0)
    X0b, fb, zb, sb = beam_modes()
    cases = [("antenna (tuned on)", ant.cameras, ant.truth.X0,
              {"frequency": ant.truth.frequency, "damping": ant.truth.damping, "shapes": ant.truth.shapes}, 150.0,
              60.0),
             ("cantilever beam (not tuned on)", beam_cameras(), X0b, {"frequency": fb, "damping": zb, "shapes": sb},
              100.0, 30.0)]
    rng = np.random.default_rng(0)
    rows, data = [], {"seeds": args.seeds, "cases": []}
    for c, (name, cams0, X0, modes, fs, duration) in enumerate(cases):
        t0 = time.perf_counter()
        # planned on a 10 s record: the layout's effect on the information is per frame, so the
        # optimum hardly moves with the record length, and one evaluation costs a sixth
        plan = design.optimize_cameras(X0, modes, cams0, fs, min(duration, PLAN_S), 0.1, steps=30, starts=3)
        t_plan = time.perf_counter() - t0
        before = design.bound(cams0, X0, modes, fs, duration, 0.1)["damping"]
        after = design.bound(plan.cameras, X0, modes, fs, duration, 0.1)["damping"]
        plan.bound_before["damping"], plan.bound_after["damping"] = np.asarray(before), np.asarray(after)
        print(f"{name}: planned in {t_plan:.0f} s, predicted gains {np.round(plan.gain, 2)}", flush=True)
        err0, fail0 = monte_carlo(cams0, X0, modes, fs, duration, args.seeds, 70_000 + 1000 * c)
        err1, fail1 = monte_carlo(plan.cameras, X0, modes, fs, duration, args.seeds, 80_000 + 1000 * c)
        r, lo, hi = ratio_ci(err0, err1, rng)
        case = {"name": name, "fs": fs, "duration_s": duration, "plan_s": t_plan, "frequency": modes["frequency"],
                "damping": modes["damping"], "bound_start": plan.bound_before["damping"],
                "bound_plan": plan.bound_after["damping"], "predicted_gain": plan.gain, "realised_gain": r,
                "realised_lo": lo, "realised_hi": hi, "rmse_start": np.sqrt(np.mean(err0**2, 0)),
                "rmse_plan": np.sqrt(np.mean(err1**2, 0)), "failures_start": fail0, "failures_plan": fail1,
                "n_start": len(err0), "n_plan": len(err1), "constraint_penalties": plan.active,
                "centres_start": [np.asarray(k.center).tolist() for k in cams0],
                "centres_plan": [np.asarray(k.center).tolist() for k in plan.cameras]}
        data["cases"].append({k: (np.asarray(v).tolist() if isinstance(v, np.ndarray) else v) for k, v in case.items()})
        for k in range(len(modes["frequency"])):
            inside = lo[k] <= plan.gain[k] <= hi[k]
            rows.append([name, str(k + 1), f"{modes['frequency'][k]:.3g}", f"{100 * modes['damping'][k]:.3g}",
                         f"{100 * plan.bound_before['damping'][k]:.3g} / {100 * plan.bound_after['damping'][k]:.3g}",
                         f"{plan.gain[k]:.2f}", f"{100 * case['rmse_start'][k]:.3g} / {100 * case['rmse_plan'][k]:.3g}",
                         f"{r[k]:.2f} [{lo[k]:.2f}, {hi[k]:.2f}]", "yes" if inside else "no"])
    wall = (time.perf_counter() - t_start) / 60
    notes = (f"{args.seeds} recordings per layout and structure, {wall:.0f} min in all. Damping in % points. "
             "Predicted gain = CRLB(start) / CRLB(plan) at the true cameras; realised = RMSE(start) / RMSE(plan) "
             "of the joint fit with calibrated cameras, 90 % bootstrap interval; 'inside' = the prediction lies in "
             "it. Failures (a mode not identified, left out): " + "; ".join(
                 f"{c['name']}: start {c['failures_start']}, plan {c['failures_plan']}" for c in data["cases"])
             + ". Camera centres (mm), start -> plan: " + "; ".join(
                 f"{c['name']}: {np.round(c['centres_start'], 0).tolist()} -> {np.round(c['centres_plan'], 0).tolist()}"
                 for c in data["cases"]) + ".")
    report("design", "Experiment design: predicted against realised gain of the planned camera layout",
           "optimize_cameras(criterion='damping', default constraints, 3 starts x 30 BFGS steps, planned on a "
           f"{PLAN_S:g} s record; the bounds below are at the full record length), then a Monte "
           "Carlo on both layouts through two_stage + refine with calibrated cameras (0.1 px board RMS), 0.1 px "
           f"tracking noise. Command: `python benchmarks/design.py --seeds {args.seeds}`.",
           ["structure", "mode", "f [Hz]", "ζ [%]", "CRLB start / plan", "predicted gain", "RMSE start / plan",
            "realised gain [90 %]", "inside"], rows, notes, data)


if __name__ == "__main__":
    main()
