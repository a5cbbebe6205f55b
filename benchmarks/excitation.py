"""Free decay or ambient? How often `vgjax.identify`'s default (``excitation="auto"``) decides right.

Each record is identified with the defaults; the decision is ``diagram.excitation``
(:func:`vgjax.excitation.classify_excitation` on the modes of a first ERA pass, then of
SSI-cov). Records are made by other means than the estimator's model where they can be
(RK4 for amplitude-dependent damping, AR(2) recursions, the shear frame's exact
discretisation, real accelerations):

- free decays: 3 modes on 6 channels in white noise; 2 modes on 3 channels in AR(1) noise
  with a quadratic drift (``benchmarks/uncertainty.py``'s ``free_ar1``); amplitude-dependent
  damping (RK4); "video-like" records, 2 modes (3 Hz / 2 %, 7 Hz / 3 %) on 200 channels at
  100 Hz (a field's pixels), with white, AR(1), or common-mode noise (the same noise in
  every channel: camera shake) on top of independent noise; the shear frame's free decay.
- ambient responses: the same video-like modes driven by white noise (AR(2) recursions with
  the true poles) on 200 and on 3 channels, 10 s (3.8 and 13 correlation times
  ``1 / (zeta omega)``) and 3 s (1.1 and 4: too short to tell, counted apart); one channel,
  60 s; KOMA's shear frame under white-noise forces (120 s and 300 s: 6 and 15 correlation
  times of its slowest mode); the Heritage Court Tower's two real setups.

    python benchmarks/excitation.py [--records 10]
"""

import argparse
import time
import warnings
from pathlib import Path

import numpy as np
from _common import ar1_noise, ar2_coordinates, nonlinear_decay, report

import vgjax
from vgjax import simulate
from vgjax.joint.motion import modal_response

DATA = Path(__file__).parent.parent / "tests" / "data"
VIDEO_F, VIDEO_Z = np.array([3.0, 7.0]), np.array([0.02, 0.03])


def video_like(kind, n, m, rng, noise=0.05, ar1=0.0, common=0.0, fs=100.0):
    shapes = rng.standard_normal((2, m))
    if kind == "ambient":
        q = ar2_coordinates(VIDEO_F, VIDEO_Z, fs, n, rng) * [0.15, 0.10]
    else:
        t = np.arange(n) / fs
        q = np.asarray(modal_response(VIDEO_F, VIDEO_Z, np.diag([0.4, 0.25]) + 0j, t))
    y = q @ shapes + noise * rng.standard_normal((n, m)) + common * rng.standard_normal((n, 1))
    if ar1:
        y = y + ar1_noise(rng, (n, m), ar1, 0.05)
    return y, fs


def cases(n_records):
    """``(name, truth, generator(seed) -> (y, fs), records)``."""
    frame = simulate.shear_frame()
    nonlinear = nonlinear_decay([1.3, 2.9], np.array([0.01, 0.02]), [1.0, 0.8], 0.3, 50.0, 1500) @ np.array(
        [[1.0, 0.6, -0.4], [0.5, -1.0, 0.8]])
    t50 = np.arange(1500) / 50.0

    def three_modes(s):
        rng = np.random.default_rng(s)
        psi = rng.standard_normal((3, 6)) + 0.05j * rng.standard_normal((3, 6))
        y = np.asarray(modal_response([1.3, 2.9, 4.4], [0.004, 0.012, 0.02], psi, t50))
        return y + 0.3 * rng.standard_normal(y.shape), 50.0

    def ar1_drift(s):
        rng0, rng = np.random.default_rng(0), np.random.default_rng(1000 + s)
        psi = rng0.standard_normal((2, 3)) + 0.05j * rng0.standard_normal((2, 3))
        y = np.asarray(modal_response([1.3, 2.9], [0.01, 0.01], psi, t50))
        e = ar1_noise(rng, y.shape, 0.85, 0.03)
        drift = 0.05 * rng.standard_normal((2, 3))
        u = (t50 / t50[-1])[:, None]
        return y + e + u * drift[0] + u**2 * drift[1], 50.0

    def htc(s):
        return np.loadtxt(DATA / "htc_heritage_court" / f"dherita{s + 1}.asc"), 40.0

    def rng(s):
        return np.random.default_rng(5000 + s)

    return [
        ("free: 3 modes, 6 channels, white noise 0.3", "free", three_modes, n_records),
        ("free: 2 modes, 3 channels, AR(1) noise + quadratic drift", "free", ar1_drift, 2 * n_records),
        ("free: amplitude-dependent damping (RK4), white noise 0.05", "free",
         lambda s: (nonlinear + 0.05 * rng(s).standard_normal(nonlinear.shape), 50.0), n_records),
        ("free: video-like, 200 channels, 10 s, white noise 0.05", "free",
         lambda s: video_like("free", 1000, 200, rng(s)), n_records),
        ("free: video-like, 200 channels, 10 s, white noise 0.3", "free",
         lambda s: video_like("free", 1000, 200, rng(s), noise=0.3), n_records),
        ("free: video-like, 200 channels, 10 s, AR(1) noise (0.9)", "free",
         lambda s: video_like("free", 1000, 200, rng(s), noise=0.0, ar1=0.9), n_records),
        ("free: video-like, 200 channels, 10 s, common-mode noise 0.3", "free",
         lambda s: video_like("free", 1000, 200, rng(s), common=0.3), n_records),
        ("free: video-like, 3 channels, 30 s, common-mode noise 0.3", "free",
         lambda s: video_like("free", 3000, 3, rng(s), common=0.3), n_records),
        ("free: shear frame, 120 s, noise 1e-3", "free",
         lambda s: (simulate.free_response(frame, 12.0, 120.0, np.arange(1.0, 6.0) * 0.01, noise_std=1e-3,
                                           seed=s).y, 12.0), 3),
        ("ambient: video-like, 200 channels, 10 s", "ambient",
         lambda s: video_like("ambient", 1000, 200, rng(s)), n_records),
        ("ambient: video-like, 3 channels, 10 s", "ambient", lambda s: video_like("ambient", 1000, 3, rng(s)),
         n_records),
        ("ambient: video-like, 200 channels, 3 s (1.1 and 4 correlation times)", "ambient",
         lambda s: video_like("ambient", 300, 200, rng(s)), n_records),
        ("ambient: one channel, 60 s", "ambient", lambda s: video_like("ambient", 6000, 1, rng(s), noise=0.02),
         n_records),
        ("ambient: shear frame, 120 s", "ambient", lambda s: (simulate.ambient_response(frame, 12.0, 120.0,
                                                                                          seed=s).y, 12.0), n_records),
        ("ambient: shear frame, 300 s", "ambient", lambda s: (simulate.ambient_response(frame, 12.0, 300.0,
                                                                                          seed=s).y, 12.0), n_records),
        ("ambient: Heritage Court Tower, real setups 1 and 2", "ambient", htc, 2),
    ]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--records", type=int, default=10)
    args = ap.parse_args()
    t0 = time.perf_counter()
    rows, data = [], {}
    for name, truth, make, n in cases(args.records):
        decisions, statistics = [], []
        for s in range(n):
            y, fs = make(s)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                _, diagram = vgjax.identify(y, fs, return_diagram=True)
            decisions.append(diagram.excitation)
            stat = diagram.excitation_check.statistic if diagram.excitation_check is not None else np.nan
            statistics.append(None if not np.isfinite(stat) else float(stat))
        right = sum(d == truth for d in decisions)
        finite = [v for v in statistics if v is not None]
        rows.append([name, f"{right}/{n}",
                     f"{min(finite):.2f}-{max(finite):.2f}" if finite else "—",
                     str(sum(v is None for v in statistics))])
        data[name] = {"truth": truth, "decisions": decisions, "statistics": statistics}
        print(f"{name}: {right}/{n} ({time.perf_counter() - t0:.0f} s)", flush=True)
    report("excitation", "Free decay or ambient: the default decision of identify",
           f"`vgjax.identify(y, fs)` with its defaults (`excitation=\"auto\"`); threshold "
           f"{vgjax.excitation.AMBIENT_SCATTER} on the largest log-envelope scatter. Command: "
           f"`python benchmarks/excitation.py --records {args.records}`; {time.perf_counter() - t0:.0f} s.",
           ["records", "decided right", "statistic (range)", "no band testable"], rows,
           "The statistic is the largest mode's log-envelope scatter beyond the noise's share (ambient above the "
           "threshold). A record shorter than a few correlation times of its modes cannot show random fading: such a "
           "record read as free is the test's limit, not a wrong default (its damping is not identifiable as "
           "ambient either).", data)


if __name__ == "__main__":
    main()
