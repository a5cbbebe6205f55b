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
   with a 90 % bootstrap interval, against the predicted bound ratio;
3. on the same recordings, the linearised ML estimate (one Gauss-Newton step from the
   truth with the true cameras, the prior's centre drawn from the prior): its errors have
   exactly the bound as covariance, so (a) its RMSE ratio on the same seeds shows how far
   50 noise draws alone move a ratio, and (b) as a control variate,
   ``mean(err^2 - lin^2) + CRLB^2`` estimates the realised mean square error without bias
   and with a far smaller spread (``err`` and ``lin`` share the noise).

The recordings follow the fitted motion model (modal superposition, Gaussian pixel noise);
what is not the fitted model is the cameras (calibrated, not true) and the start (ERA).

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

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from _common import report

import vgjax
from vgjax import design, simulate
from vgjax.joint import api, schur, stats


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


@eqx.filter_jit
def _linearised_poles(model, params, z_prior):
    """One Gauss-Newton step from the true parameters with the prior's centre drawn from the
    prior itself (``z_prior``: standard normal, one per prior entry): the linearised ML
    estimate, whose covariance is exactly the inverse Fisher matrix the bound is made of."""
    U, W, V, bp, bg = model.normal_blocks(params)
    sl, k = schur.global_slices(params), 0
    for key, centre, sqrt_info in model.prior_terms():
        s = jnp.broadcast_to(sqrt_info, centre.shape).reshape(-1)
        # residual (y - centre) s at y = truth, centre = truth + z / s: b = s r = -s z
        bg = bg.at[sl[key]].add(-s * z_prior[k:k + s.size])
        k += s.size
    _, xg, *_ = schur.schur_solve(U, W, V, bp, bg, 0.0)
    n = params.poles.shape[0]
    return params.poles - xg[: 2 * n].reshape(n, 2)


def linearised_damping_error(cameras, uv, fs, X0, modes, noise_px, rng):
    """Damping error of the linearised ML estimate on the recording ``uv`` (true cameras):
    its expectation of squares is the bound squared, so it serves as the control variate."""
    f, z, s = (jnp.asarray(modes[k]) for k in ("frequency", "damping", "shapes"))
    params, _, model = api.model_at_truth(cameras, uv, fs, jnp.asarray(X0), f, z, s, noise_px)
    n_prior = sum(int(np.size(c)) for _, c, _ in model.prior_terms())
    poles = _linearised_poles(model, params, jnp.asarray(rng.standard_normal(n_prior)))
    return np.asarray(stats.poles_to_modal(stats.linear_poles(poles))[1]) - np.asarray(z)


def monte_carlo(cameras, X0, modes, fs, duration, seeds, offset):
    """Damping errors ``(n_ok, n)`` of two_stage + refine with calibrated cameras, the
    linearised errors on the same recordings, and the number of failed recordings."""
    est, lin, fails = [], [], 0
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
        lin.append(linearised_damping_error(cameras, ex.uv, fs, X0, modes, 0.1, np.random.default_rng(seed)))
    return np.asarray(est) - truth_z, np.asarray(lin), fails


def _mse(err, lin, bound):
    """Plain mean square error per mode, and the control-variate one:
    ``mean(err^2 - lin^2) + bound^2`` (unbiased because ``E[lin^2] = bound^2``)."""
    return np.mean(err**2, 0), np.mean(err**2 - lin**2, 0) + bound**2


def ratio_ci(a, b, rng, n_boot=2000):
    """RMSE(start) / RMSE(plan) per mode, plain and with the control variate, each with its
    90 % bootstrap interval (the recordings of each layout resampled, pairs kept).

    ``a``, ``b``: ``(err, lin, bound)`` of the start and the plan. Returns two
    ``(ratio, lo, hi)`` triples: plain, control variate."""
    def ratios(ia, ib):
        ma, ca = _mse(a[0][ia], a[1][ia], a[2])
        mb, cb = _mse(b[0][ib], b[1][ib], b[2])
        return np.sqrt(ma / mb), np.sqrt(np.maximum(ca, 0) / np.maximum(cb, 1e-300))

    r = ratios(np.arange(len(a[0])), np.arange(len(b[0])))
    boots = [ratios(rng.integers(0, len(a[0]), len(a[0])), rng.integers(0, len(b[0]), len(b[0])))
             for _ in range(n_boot)]
    out = []
    for j in range(2):
        lo, hi = np.percentile([bt[j] for bt in boots], [5, 95], axis=0)
        out.append((r[j], lo, hi))
    return out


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
        plan = design.optimize_cameras(cams0, X0, modes, fs, min(duration, PLAN_S), 0.1, steps=30, starts=3)
        t_plan = time.perf_counter() - t0
        b0 = np.asarray(design.bound(cams0, X0, modes, fs, duration, 0.1)["damping"])
        b1 = np.asarray(design.bound(plan.cameras, X0, modes, fs, duration, 0.1)["damping"])
        plan.bound_before["damping"], plan.bound_after["damping"] = b0, b1
        print(f"{name}: planned in {t_plan:.0f} s, predicted gains {np.round(plan.gain, 2)}", flush=True)
        err0, lin0, fail0 = monte_carlo(cams0, X0, modes, fs, duration, args.seeds, 70_000 + 1000 * c)
        err1, lin1, fail1 = monte_carlo(plan.cameras, X0, modes, fs, duration, args.seeds, 80_000 + 1000 * c)
        (r, lo, hi), (rc, loc, hic) = ratio_ci((err0, lin0, b0), (err1, lin1, b1), rng)
        mse0, cv0 = _mse(err0, lin0, b0)
        mse1, cv1 = _mse(err1, lin1, b1)
        lin_ratio = np.sqrt(np.mean(lin0**2, 0) / np.mean(lin1**2, 0))
        case = {"name": name, "fs": fs, "duration_s": duration, "plan_s": t_plan, "frequency": modes["frequency"],
                "damping": modes["damping"], "bound_start": b0, "bound_plan": b1, "predicted_gain": plan.gain,
                "realised_gain": r, "realised_lo": lo, "realised_hi": hi, "realised_gain_cv": rc,
                "realised_lo_cv": loc, "realised_hi_cv": hic, "linearised_gain_same_seeds": lin_ratio,
                "rmse_start": np.sqrt(mse0), "rmse_plan": np.sqrt(mse1), "rmse_start_cv": np.sqrt(np.maximum(cv0, 0)),
                "rmse_plan_cv": np.sqrt(np.maximum(cv1, 0)),
                "rms_realised_minus_linearised_over_bound_start": np.sqrt(np.mean((err0 - lin0)**2, 0)) / b0,
                "rms_realised_minus_linearised_over_bound_plan": np.sqrt(np.mean((err1 - lin1)**2, 0)) / b1,
                "failures_start": fail0, "failures_plan": fail1, "n_start": len(err0), "n_plan": len(err1),
                "constraint_penalties": plan.active,
                "centres_start": [np.asarray(k.center).tolist() for k in cams0],
                "centres_plan": [np.asarray(k.center).tolist() for k in plan.cameras]}
        data["cases"].append({k: (np.asarray(v).tolist() if isinstance(v, np.ndarray) else v) for k, v in case.items()})
        for k in range(len(modes["frequency"])):
            inside = lo[k] <= plan.gain[k] <= hi[k]
            inside_cv = loc[k] <= plan.gain[k] <= hic[k]
            rows.append([name, str(k + 1), f"{modes['frequency'][k]:.3g}", f"{100 * modes['damping'][k]:.3g}",
                         f"{100 * b0[k]:.3g} / {100 * b1[k]:.3g}", f"{plan.gain[k]:.2f}",
                         f"{100 * case['rmse_start'][k]:.3g} / {100 * case['rmse_plan'][k]:.3g}",
                         f"{r[k]:.2f} [{lo[k]:.2f}, {hi[k]:.2f}]", f"{lin_ratio[k]:.2f}",
                         f"{rc[k]:.2f} [{loc[k]:.2f}, {hic[k]:.2f}]",
                         f"{'yes' if inside else 'no'} / {'yes' if inside_cv else 'no'}"])
    wall = (time.perf_counter() - t_start) / 60
    notes = (f"{args.seeds} recordings per layout and structure, {wall:.0f} min in all. Damping in % points. "
             "Predicted gain = CRLB(start) / CRLB(plan) at the true cameras; realised = RMSE(start) / RMSE(plan) "
             "of the joint fit with calibrated cameras, 90 % bootstrap interval. 'Linearised, same seeds' = the "
             "same ratio for the linearised ML estimate (one Gauss-Newton step from the truth, true cameras, the "
             "prior's centre drawn from the prior) on the same recordings: what an estimator exactly at the bound "
             "would have shown on these noise draws. 'Control variate' = RMSE from mean(err^2 - lin^2) + CRLB^2 "
             "(unbiased, since E[lin^2] = CRLB^2 exactly; its interval is narrow because err and lin share the "
             "noise). 'inside' = the prediction lies in the plain / control-variate interval. RMS(err - lin) / "
             "CRLB per mode, start and plan: " + "; ".join(
                 f"{c['name']}: {np.round(c['rms_realised_minus_linearised_over_bound_start'], 3).tolist()}, "
                 f"{np.round(c['rms_realised_minus_linearised_over_bound_plan'], 3).tolist()}"
                 for c in data["cases"]) + ". Failures (a mode not identified, left out): " + "; ".join(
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
            "realised gain [90 %]", "linearised, same seeds", "realised, control variate [90 %]",
            "inside (plain / CV)"], rows, notes, data)


if __name__ == "__main__":
    main()
