"""Residual diagnostics of a fit: is what the model leaves over white, Gaussian noise?

The standard errors of a least-squares fit are its claim about its own accuracy; the
model-based ones (the inverse Fisher matrix) hold only when the residuals are white noise.
Every fit therefore checks, per channel (a camera's pixel axis of one target, or one signal):

- **whiteness**: the Ljung–Box statistic ``Q = N (N + 2) sum_(k=1..h) rho_k^2 / (N - k)``
  over ``h = min(20, N // 10)`` lags, ``chi^2_h`` under white residuals (Ljung & Box 1978,
  Biometrika 65(2)); a channel is *not white* when its p-value is below
  ``WHITENESS_LEVEL / channels`` (Bonferroni over the channels);
- **normality**: skewness, excess kurtosis and the Jarque–Bera p-value
  (``JB = N/6 (S^2 + K^2/4)``, ``chi^2_2``; Jarque & Bera 1980);
- **structure in the residual spectrum**: the largest peak of the channels' mean
  periodogram away from every fitted mode, and its height over the spectrum's median.

For an ambient fit (:mod:`vgjax.joint.ambient`) the "residuals" are the FFT ordinates in
the fitted bands standardised by the fitted spectrum, ``|Y_ck|^2 / E_cc(f_k)``, which are
independent unit exponentials when the spectral model holds: the whiteness test runs along
frequency (a misfit of the band's spectral shape correlates neighbouring ordinates),
normality is that of the record itself, and the spectral peak is the largest one of the
record's spectrum away from every fitted mode (a mode not fitted).

Which standard errors a fit reports, and why, is said in :class:`vgjax.Fit`.
"""

from __future__ import annotations

import math

import equinox as eqx
import numpy as np
from jaxtyping import Array

__all__ = ["Diagnostics", "residual_diagnostics", "spectral_diagnostics", "ljung_box", "WHITENESS_LEVEL", "MAX_LAGS"]

#: Family-wise level of the whiteness test over all channels of a fit.
WHITENESS_LEVEL = 0.01
#: The Ljung–Box test uses lags 1 .. min(MAX_LAGS, N // 10).
MAX_LAGS = 20


class Diagnostics(eqx.Module):
    """Residual checks of one fit (a pytree: batched fits stack them).

    Attributes:
        ljung_box: Ljung–Box ``Q`` per channel (the data's channel shape; for several
            cameras ``(C, P, 2)``: camera, target, pixel axis).
        ljung_box_p: its p-value (``chi^2_lags``).
        lags: the lags the test summed, ``1 .. lags`` (static).
        white: per channel, whiteness not rejected at ``WHITENESS_LEVEL / channels``.
        autocorrelation: lag-1 autocorrelation per channel.
        skewness, excess_kurtosis: per channel; jarque_bera_p: the normality test's p-value.
        peak_hz: the largest peak of the residual spectrum away from the fitted modes, Hz
            (NaN: none above the drift band). peak_ratio: its height over the median level.
        bandwidth: lags of the long-run (HAC) covariance behind the robust standard errors.
    """

    ljung_box: Array
    ljung_box_p: Array
    white: Array
    autocorrelation: Array
    skewness: Array
    excess_kurtosis: Array
    jarque_bera_p: Array
    peak_hz: Array
    peak_ratio: Array
    bandwidth: Array
    lags: int = eqx.field(static=True)

    @property
    def n_not_white(self) -> int:
        return int(np.sum(~np.asarray(self.white)))

    def summary(self) -> dict:
        """Plain numbers for a results file."""
        white = np.asarray(self.white)
        p = np.asarray(self.ljung_box_p, float)
        return {"ljung_box_lags": int(self.lags), "channels": int(white.size),
                "channels_not_white": int(np.sum(~white)),
                "not_white": [list(map(int, i)) for i in np.argwhere(~white)][:50],
                "ljung_box_p_min": float(np.nanmin(p)) if p.size else None,
                "autocorrelation_lag1_median": float(np.nanmedian(np.asarray(self.autocorrelation))),
                "excess_kurtosis_median": float(np.nanmedian(np.asarray(self.excess_kurtosis))),
                "jarque_bera_p_min": float(np.nanmin(np.asarray(self.jarque_bera_p))),
                "residual_peak_hz": float(self.peak_hz), "residual_peak_ratio": float(self.peak_ratio),
                "hac_bandwidth_lags": float(self.bandwidth)}


def ljung_box(res, lags: int | None = None):
    """Ljung–Box whiteness statistic per channel.

    Args:
        res: ``(N, ...)`` residuals, time first; NaN where missing (left out of the sums).
        lags: ``h`` (default ``min(MAX_LAGS, N // 10)``, at least 1).

    Returns:
        ``(Q, p, rho_1, h)``: ``Q`` and its ``chi^2_h`` p-value per channel, the lag-1
        autocorrelation per channel, and ``h``.

    Reference: Ljung & Box 1978, "On a measure of lack of fit in time series models".
    """
    r = np.asarray(res, float)
    N = r.shape[0]
    h = int(lags) if lags is not None else max(1, min(MAX_LAGS, N // 10))
    flat = r.reshape(N, -1)
    seen = np.isfinite(flat)
    with np.errstate(invalid="ignore"):
        x = np.where(seen, flat - np.nanmean(np.where(seen, flat, np.nan), axis=0), 0.0)
    n = seen.sum(axis=0).astype(float)
    c0 = np.sum(x**2, axis=0)
    Q = np.zeros(flat.shape[1])
    rho1 = np.full(flat.shape[1], np.nan)
    with np.errstate(invalid="ignore", divide="ignore"):
        for k in range(1, h + 1):
            rho = np.sum(x[k:] * x[:-k], axis=0) / c0
            if k == 1:
                rho1 = rho
            Q += rho**2 / np.maximum(n - k, 1.0)
        Q = n * (n + 2) * Q
    p = chi2_survival(np.nan_to_num(Q), h)
    shape = r.shape[1:]
    return Q.reshape(shape), np.where(c0 > 0, p, np.nan).reshape(shape), rho1.reshape(shape), h


def chi2_survival(q, dof: int):
    """``P(chi^2_dof > q)`` for an integer ``dof >= 1``, elementwise over ``q >= 0``: the
    closed forms of Abramowitz & Stegun (1964) 26.4.4 (even ``dof``) and 26.4.5 (odd), the
    series summed in logarithms (no overflow at large ``q``). In NumPy: a JAX special
    function here would compile a program of its own for every new channel count."""
    x = np.asarray(q, float) / 2.0
    dof = int(dof)
    with np.errstate(divide="ignore"):
        log_x = np.log(x)  # -inf at q = 0: the k = 0 term is taken as 1 there
    if dof % 2 == 0:  # e^-x sum_(k < dof/2) x^k / k!
        k = np.arange(dof // 2)
        head = np.zeros_like(x)
    else:  # erfc(sqrt x) + e^-x sum_(k = 1..(dof-1)/2) x^(k - 1/2) / Gamma(k + 1/2)
        k = np.arange(1, (dof + 1) // 2) - 0.5
        head = np.vectorize(math.erfc, otypes=[float])(np.sqrt(x))
    if k.size == 0:
        return head
    lgam = np.array([math.lgamma(kk + 1.0) for kk in k])
    with np.errstate(invalid="ignore"):
        terms = -x[..., None] + np.where(k > 0, k * log_x[..., None], 0.0) - lgam  # log of each term
    top = terms.max(axis=-1, keepdims=True)
    top = np.where(np.isfinite(top), top, 0.0)  # every term zero (odd dof at q = 0)
    tail = np.exp(top[..., 0]) * np.exp(terms - top).sum(axis=-1)
    return np.clip(head + tail, 0.0, 1.0)


def residual_spectrum(res, fs: float, segments: int = 1):
    """The mean periodogram of the channels of ``res`` (NaN as 0): Hann-windowed and
    zero-padded 8× (a peak located to a fraction of ``1/T``), or with ``segments > 1`` a
    Welch sum over that many half-overlapping segments (for a stationary record whose raw
    periodogram scatters; its scale is no matter to the peak tests that use it).

    Args:
        res: ``(T, ...)`` time histories; the trailing axes are the channels. fs: Hz.

    Returns:
        ``(freq (F,) Hz, power (F,))``; ``None`` for fewer than 16 samples.

    Reference: Welch 1967; Harris 1978 (the Hann window).
    """
    r = np.nan_to_num(np.asarray(res, float)).reshape(np.shape(res)[0], -1)
    n_t = r.shape[0]
    if n_t < 16:
        return None
    L = max(16, 2 * n_t // (segments + 1)) if segments > 1 else n_t
    window = np.hanning(L)[:, None]
    starts = range(0, n_t - L + 1, max(1, L // 2)) if segments > 1 else (0,)
    power = sum(np.abs(np.fft.rfft((r[a:a + L] - r[a:a + L].mean(axis=0)) * window, n=8 * L, axis=0)) ** 2
                for a in starts)
    return np.fft.rfftfreq(8 * L, 1.0 / fs), np.mean(power, axis=1)


def _spectrum_peak(res, fs: float, frequency, damping, spectrum=None):
    """``(peak_hz, ratio)``: the largest local maximum of the mean residual periodogram
    (``spectrum``, :func:`residual_spectrum` of ``res`` if not given) above the drift band
    and away from every fitted mode (as :func:`vgjax.joint.stats.unexplained_peaks`), and
    its height over the median."""
    spectrum = residual_spectrum(res, fs) if spectrum is None else spectrum
    if spectrum is None:
        return np.nan, np.nan
    freq, power = spectrum
    duration = np.shape(res)[0] / fs
    floor = np.median(power)
    if not floor > 0:
        return np.nan, np.nan
    keep = np.r_[False, (power[1:-1] > power[:-2]) & (power[1:-1] >= power[2:]), False] & (freq > 2.0 / duration)
    for f, z in zip(np.atleast_1d(frequency), np.abs(np.nan_to_num(np.atleast_1d(damping)))):
        keep &= np.abs(freq - f) > max(1.0 / duration, 3 * z * f)
    if not keep.any():
        return np.nan, np.nan
    k = np.nonzero(keep)[0][np.argmax(power[keep])]
    return float(freq[k]), float(power[k] / floor)


def _normality(x):
    """Skewness, excess kurtosis and Jarque–Bera p-value per channel of ``x (N, ...)``."""
    flat = np.asarray(x, float).reshape(np.shape(x)[0], -1)
    finite = np.isfinite(flat)
    n = np.sum(finite, axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):  # (a channel with no finite sample: NaN)
        d = np.where(finite, flat - np.sum(np.where(finite, flat, 0.0), axis=0) / n, 0.0)  # one mask, not nanmean's
        d2 = d * d
        m2 = np.sum(d2, axis=0) / n
        skew = np.sum(d2 * d, axis=0) / n / m2**1.5
        kurt = np.sum(d2 * d2, axis=0) / n / m2**2 - 3.0
        jb = n / 6.0 * (skew**2 + kurt**2 / 4.0)
    shape = np.shape(x)[1:]
    return skew.reshape(shape), kurt.reshape(shape), np.exp(-np.nan_to_num(jb) / 2.0).reshape(shape)


def spectral_diagnostics(standardized, data, fs: float, frequency=(), damping=()) -> Diagnostics:
    """Checks of an ambient (spectral) fit.

    Args:
        standardized: ``(K, ...)`` the fitted bands' FFT ordinates standardised channel by
            channel by the fitted spectrum (unit exponentials when the model holds), in
            order of frequency. data: ``(T, ...)`` the record. fs: Hz.
        frequency, damping: ``(n,)`` the fitted modes.

    Returns:
        :class:`Diagnostics` (``bandwidth`` NaN: the ordinates are independent).
    """
    Q, p, rho1, h = ljung_box(np.asarray(standardized, float) - 1.0)
    skew, kurt, jb = _normality(data)
    level = WHITENESS_LEVEL / max(int(np.size(p)), 1)
    peak_hz, peak_ratio = _spectrum_peak(data, fs, frequency, damping)
    return Diagnostics(ljung_box=Q, ljung_box_p=p, white=~(p < level), autocorrelation=rho1, skewness=skew,
                       excess_kurtosis=kurt, jarque_bera_p=jb, peak_hz=np.asarray(peak_hz),
                       peak_ratio=np.asarray(peak_ratio), bandwidth=np.asarray(np.nan), lags=h)


def residual_diagnostics(res, fs: float, frequency=(), damping=(), *, bandwidth: float = np.nan,
                         lags: int | None = None, spectrum=None) -> Diagnostics:
    """Whiteness, normality and spectral checks of a fit's residuals.

    Args:
        res: ``(N, ...)`` residuals (observed - model), time first, in any unit; NaN
            where unobserved. The trailing axes are the channels.
        fs: sampling rate, Hz. frequency, damping: ``(n,)`` the fitted modes (Hz, ratio),
            kept out of the spectral check. bandwidth: the HAC bandwidth to record.
        lags: Ljung–Box lags (default ``min(20, N // 10)``).
        spectrum: :func:`residual_spectrum` of ``res``, where the caller has it already.

    Returns:
        :class:`Diagnostics`.
    """
    r = np.asarray(res, float)
    Q, p, rho1, h = ljung_box(r, lags)
    skew, kurt, jb = _normality(r)
    level = WHITENESS_LEVEL / max(int(np.size(p)), 1)
    peak_hz, peak_ratio = _spectrum_peak(r, fs, frequency, damping, spectrum)
    return Diagnostics(ljung_box=Q, ljung_box_p=p, white=~(p < level), autocorrelation=rho1, skewness=skew,
                       excess_kurtosis=kurt, jarque_bera_p=jb, peak_hz=np.asarray(peak_hz),
                       peak_ratio=np.asarray(peak_ratio), bandwidth=np.asarray(float(bandwidth)), lags=h)
