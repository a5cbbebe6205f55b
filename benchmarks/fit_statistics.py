"""The joint fit's NumPy statistics after the solve against their direct forms.

Every fit (`refine`, `refine_signals`) runs these on its scores and residuals. Each is
timed warm beside its direct, textbook form, on arrays the size of the 60 s antenna case,
with the largest difference between the two:

- the HAC middle term's Bartlett sum (`vgjax.joint.stats.long_run_covariance`; Newey &
  West 1987): one FFT convolution per score column against one product per lag, on a
  random walk of 9000 × 22 scores (the antenna fit's global parameters) at 812.3 lags;
- the residual spectrum's running median (`unexplained_peaks`' local level): vectorised
  over the whole windows against one `np.median` per centre, 36 001 bins (9000 samples
  zero-padded 8×) at ± 80 bins;
- the residuals' skewness, excess kurtosis and Jarque–Bera test (`residual_diagnostics`):
  one finite-sample mask against `np.nanmean` per moment, 9000 × 72 residuals with 2 %
  missing.

The data are synthetic (random), which is all a timing and an equality check need.

    python benchmarks/fit_statistics.py [--rounds 3] [--repeats 9]
"""

import argparse
import warnings

import numpy as np
from _common import median_time, report, span

T, SCORES, LAGS, BINS, HALF_WIDTH, CHANNELS = 9000, 22, 812.3, 36001, 80, 72


def bartlett_by_lags(u, S):
    """Newey–West's sum over lags, one product per lag."""
    Om = u.T @ u
    for lag in range(1, int(np.ceil(S))):
        G = u[lag:].T @ u[:-lag]
        Om += (1.0 - lag / S) * (G + G.T)
    return Om


def local_level_by_centres(power, half_width):
    """The running median, one ``np.median`` per centre (every quarter window), interpolated."""
    step = max(1, half_width // 4)
    centres = np.arange(0, power.size, step)
    level = np.array([np.median(power[max(0, c - half_width):c + half_width + 1]) for c in centres])
    return np.interp(np.arange(power.size), centres, level)


def normality_by_nanmean(x):
    """Skewness and excess kurtosis per channel with ``np.nanmean`` per moment."""
    with warnings.catch_warnings(), np.errstate(invalid="ignore", divide="ignore"):
        warnings.simplefilter("ignore", RuntimeWarning)
        d = x - np.nanmean(x, axis=0)
        m2 = np.nanmean(d**2, axis=0)
        return np.nanmean(d**3, axis=0) / m2**1.5, np.nanmean(d**4, axis=0) / m2**2 - 3.0


def cases():
    """``{name: (vgjax's, the direct form's, a function of both outputs giving their largest
    relative difference)}``."""
    from vgjax.joint import diagnostics, stats

    rng = np.random.default_rng(0)
    u = np.cumsum(rng.standard_normal((T, SCORES)), axis=0) * np.logspace(-6, 3, SCORES)
    power = rng.exponential(size=BINS) * np.linspace(1.0, 5.0, BINS)
    res = rng.standard_normal((T, CHANNELS)) ** 3
    res[rng.random(res.shape) < 0.02] = np.nan

    def bartlett_difference(a, b):
        return np.max(np.abs(a - b) / np.sqrt(np.outer(np.diag(b), np.diag(b))))

    def relative(a, b):
        return max(np.max(np.abs(x - y) / np.abs(y)) for x, y in zip(np.atleast_2d(a), np.atleast_2d(b)))

    return {
        f"Bartlett sum, {T} × {SCORES} scores, {LAGS} lags": (
            lambda: stats._bartlett_sum(u, LAGS), lambda: bartlett_by_lags(u, LAGS), bartlett_difference),
        f"running median, {BINS} bins, ± {HALF_WIDTH}": (
            lambda: stats._local_level(power, HALF_WIDTH), lambda: local_level_by_centres(power, HALF_WIDTH),
            relative),
        f"skewness and kurtosis, {T} × {CHANNELS} with gaps": (
            lambda: diagnostics._normality(res)[:2], lambda: normality_by_nanmean(res), relative),
    }


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--repeats", type=int, default=9)
    args = parser.parse_args()
    runs = {}
    for name, (ours, direct, difference) in cases().items():
        times = {"vgjax": [], "direct": []}
        for r in range(args.rounds):  # in turn, the order alternating
            for side in (("vgjax", "direct") if r % 2 == 0 else ("direct", "vgjax")):
                times[side].append(median_time(ours if side == "vgjax" else direct, args.repeats))
        runs[name] = times | {"difference": float(difference(ours(), direct()))}
    rows = [[name, span(t["vgjax"], lambda v: f"{1e3 * v:.1f}"), span(t["direct"], lambda v: f"{1e3 * v:.1f}"),
             span([d / v for v, d in zip(t["vgjax"], t["direct"])], lambda v: f"{v:.1f}×"), f"{t['difference']:.1e}"]
            for name, t in runs.items()]
    report("fit_statistics", "The joint fit's NumPy statistics against their direct forms",
           f"`python benchmarks/fit_statistics.py --rounds {args.rounds} --repeats {args.repeats}`; warm medians of "
           f"{args.repeats} calls per side and round, ranges over {args.rounds} rounds, both sides in one process.",
           ["statistic", "vgjax ms", "direct form ms", "direct / vgjax", "largest difference"], rows,
           "Synthetic data of the antenna case's sizes (module docstring). Largest difference: relative to the "
           "direct form's values; the Bartlett sum's relative to sqrt(Om_ii Om_jj).",
           {"rounds": args.rounds, "repeats": args.repeats, "runs": runs})


if __name__ == "__main__":
    main()
