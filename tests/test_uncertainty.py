"""Standard errors outside the model: robust (sandwich, HAC) covariance, residual
diagnostics, and what the results files say (issue: standard errors you can believe)."""

import functools
import json
import warnings

import numpy as np
import pytest

import vgjax
from vgjax.joint import stats
from vgjax.joint.diagnostics import chi2_survival, ljung_box, residual_diagnostics
from vgjax.joint.motion import modal_response

FS, T = 50.0, 1500
F, Z = np.array([1.3, 2.9]), np.array([0.01, 0.01])
PSI = np.array([[0.8, -0.5, 0.3], [0.3, 0.6, -0.7]]) + 0.02j


def truth():
    return vgjax.Modes(frequency=F, damping=Z, shapes=PSI, emac=np.ones(2), mpc=np.ones(2))


@functools.lru_cache(maxsize=None)
def record(seed: int, rho: float):
    """A free decay of two modes on three channels in AR(1) noise of coefficient ``rho``
    (innovation std 0.02)."""
    rng = np.random.default_rng(seed)
    w = 0.02 * rng.standard_normal((T, 3))
    e = np.zeros_like(w)
    for k in range(1, T):
        e[k] = rho * e[k - 1] + w[k]
    return np.asarray(modal_response(F, Z, PSI, np.arange(T) / FS)) + e


def fits(rho: float, n: int):
    out = []
    for seed in range(n):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            out.append(vgjax.refine_signals(record(seed, rho), FS, truth(), excitation="free"))
    return out


def test_robust_standard_errors_hold_in_coloured_noise_where_the_model_based_do_not():
    """AR(1) noise of coefficient 0.85: over 12 records the spread of the damping and
    frequency estimates matches the reported (robust) standard errors; the model-based
    ones (white noise assumed) are too small by the noise spectrum's excess at each mode,
    sqrt((1 - rho^2) / |1 - rho e^(-i omega)|^2) (2.6x at 1.3 Hz, 1.4x at 2.9 Hz), and
    every fit says so."""
    rho = 0.85
    results = fits(rho, 12)
    omega = 2 * np.pi * F / FS
    excess = np.sqrt((1 - rho**2) / (1 - 2 * rho * np.cos(omega) + rho**2))
    for key, true in (("damping", Z), ("frequency", F)):
        est = np.array([np.asarray(getattr(f.modes, key)) for f in results])
        rmse = np.sqrt(np.mean((est - true) ** 2, axis=0))
        robust = np.mean([np.asarray(f.robust_std[key]) for f in results], axis=0)
        model = np.mean([np.asarray(f.model_std[key]) for f in results], axis=0)
        reported = np.mean([np.asarray(getattr(f.modes, f"{key}_std")) for f in results], axis=0)
        np.testing.assert_allclose(reported, robust)  # what the fit reports
        assert np.all((rmse / robust > 0.6) & (rmse / robust < 1.6)), (key, rmse / robust)
        assert np.all((rmse / model / excess > 0.6) & (rmse / model / excess < 1.6)), (key, rmse / model, excess)
    assert all(f.layout.standard_errors == "robust" for f in results)
    assert all(f.diagnostics.n_not_white == 3 for f in results)  # every channel's residuals are coloured
    with pytest.warns(vgjax.ModelWarning, match="not white"):
        vgjax.refine_signals(record(0, 0.85), FS, truth(), excitation="free")


def test_in_white_noise_robust_and_model_based_standard_errors_agree():
    fit = fits(0.0, 1)[0]
    for key in ("frequency", "damping"):
        ratio = np.asarray(fit.robust_std[key]) / np.asarray(fit.model_std[key])
        assert np.all((ratio > 0.75) & (ratio < 1.33)), (key, ratio)
    assert fit.diagnostics.n_not_white == 0
    assert fit.diagnostics.lags == 20 and fit.diagnostics.ljung_box.shape == (3,)


def test_ljung_box_and_normality_tell_white_gaussian_noise_from_coloured_or_heavy_tailed():
    rng = np.random.default_rng(7)
    white = rng.standard_normal((2000, 4))
    Q, p, rho1, h = ljung_box(white)
    assert h == 20 and np.all(p > 1e-3) and np.all(np.abs(rho1) < 0.1)
    coloured = np.zeros_like(white)
    for k in range(1, len(white)):
        coloured[k] = 0.5 * coloured[k - 1] + white[k]
    Q, p, rho1, _ = ljung_box(coloured)
    assert np.all(p < 1e-10) and np.allclose(rho1, 0.5, atol=0.06)
    d = residual_diagnostics(rng.laplace(size=(2000, 2)), 100.0)
    assert np.all(d.jarque_bera_p < 1e-6) and np.all(d.excess_kurtosis > 1.5)
    assert np.all(np.asarray(residual_diagnostics(white, 100.0).white))
    import scipy.stats  # the moments with missing samples, against scipy's (biased, NaNs omitted)
    gappy = rng.laplace(size=(500, 3))
    gappy[rng.random(gappy.shape) < 0.1] = np.nan
    d = residual_diagnostics(gappy, 100.0)
    np.testing.assert_allclose(d.skewness, scipy.stats.skew(gappy, nan_policy="omit"), rtol=1e-10)
    np.testing.assert_allclose(d.excess_kurtosis, scipy.stats.kurtosis(gappy, nan_policy="omit"), rtol=1e-10)


def test_chi2_survival_matches_tabulated_quantiles():
    """The 5 % and 0.1 % points of chi^2 tables (Abramowitz & Stegun, Table 26.8), odd and even dof."""
    for dof, q05, q001 in [(1, 3.84146, 10.8276), (2, 5.99146, 13.8155), (5, 11.0705, 20.5150),
                           (10, 18.3070, 29.5883), (21, 32.6706, 46.7970)]:
        np.testing.assert_allclose(chi2_survival(np.array([q05, q001]), dof), [0.05, 0.001], rtol=2e-5)
    assert chi2_survival(np.array([0.0]), 3)[0] == 1.0 and chi2_survival(np.array([1e6]), 4)[0] == 0.0


def test_long_run_covariance_of_an_ar1_sum():
    """For AR(1) of coefficient rho and innovation variance s^2 the variance of the sum is
    about T s^2 / (1 - rho)^2 (Newey-West with Andrews' bandwidth and prewhitening)."""
    rng = np.random.default_rng(3)
    rho, n = 0.8, 20000
    w = rng.standard_normal((n, 2))
    e = np.zeros_like(w)
    for k in range(1, n):
        e[k] = rho * e[k - 1] + w[k]
    for prewhiten in (True, False):
        Om, bandwidth = stats.long_run_covariance(e, prewhiten=prewhiten)
        np.testing.assert_allclose(np.diag(Om) / n, 1 / (1 - rho) ** 2, rtol=0.25 if prewhiten else 0.35)
        assert bandwidth >= 1
    assert stats.andrews_bandwidth(w) < 5 < stats.andrews_bandwidth(e)


def test_bartlett_sum_by_fft_equals_the_sum_over_lags():
    """The HAC middle term by one FFT convolution per column equals Newey-West's sum of
    weighted lag products, for fractional and whole bandwidths, columns of very different
    scales, and a bandwidth near the length of a short record."""
    rng = np.random.default_rng(4)
    for T, d, S in [(500, 4, 1.0), (500, 4, 3.7), (2000, 6, 412.3), (20, 3, 18.75)]:
        u = np.cumsum(rng.standard_normal((T, d)), axis=0) * np.logspace(-6, 3, d)
        direct = u.T @ u
        for lag in range(1, int(np.ceil(S))):
            G = u[lag:].T @ u[:-lag]
            direct += (1.0 - lag / S) * (G + G.T)
        scale = np.sqrt(np.outer(np.diag(direct), np.diag(direct)))
        assert np.max(np.abs(stats._bartlett_sum(u, S) - direct) / scale) < 1e-12


def test_results_files_say_which_standard_errors_they_hold(tmp_path):
    y = record(0, 0.85)
    fit = fits(0.85, 1)[0]
    res = vgjax.Results.from_fit(fit, y, FS)
    json_path, _ = res.save(tmp_path / "fit.json")
    doc = json.loads(json_path.read_text())
    assert doc["standard_errors"]["kind"] == "robust" and doc["excitation"] == "free"
    checks = doc["diagnostics"]["residual_checks"]
    assert checks["channels_not_white"] == 3 and checks["ljung_box_lags"] == 20
    np.testing.assert_allclose(doc["diagnostics"]["model_std"]["damping"], np.asarray(fit.model_std["damping"]))
    back = vgjax.Results.load(json_path)
    assert back.std_kind == "robust" and "standard errors: robust" in str(back)
    header = res.save_csv(tmp_path / "fit.csv").read_text().splitlines()[0]
    assert header.startswith("method,excitation,standard_errors,")


def test_the_block_bootstrap_agrees_with_the_robust_standard_errors():
    """The check on the sandwich: resampling the residuals in blocks (their correlation
    kept) and refitting spreads the estimates as the robust standard errors say, not as
    the model-based ones."""
    y = record(0, 0.85)
    fit = fits(0.85, 1)[0]
    boot = vgjax.block_bootstrap(fit, y, FS, n_resamples=40, seed=1)
    assert boot["converged"] >= 38 and boot["block_length"] >= 12
    for key in ("frequency", "damping"):
        ratio = boot[key] / np.asarray(fit.robust_std[key])
        assert np.all((ratio > 0.6) & (ratio < 1.7)), (key, ratio)
    assert boot["damping"][0] > 1.5 * float(fit.model_std["damping"][0])
    with pytest.raises(vgjax.InputError, match="free-decay Fit of vgjax.refine_signals"):
        vgjax.block_bootstrap(fit.modes, y, FS)
