"""Statistics of a joint fit for any observation model: covariance, standard errors,
the Cramér–Rao bound, and the health checks that warn when a fit should not be trusted.

The covariance is the inverse Gauss–Newton matrix times the residual variance per degree
of freedom; at the truth with the noise-level weights it is the Cramér–Rao bound (the
Fisher matrix ``J^T J``). Standard errors of the poles are computed in the decay rate
itself, not its logarithm: the Fisher information about ``sigma`` stays finite as
``sigma -> 0``, whereas that about ``log sigma`` vanishes there, and a delta-method error
from it shrank with the estimate (a 2 s record gave ``zeta = 8e-14 ± 8e-8`` against a
bound of 0.09). A record too short to resolve a light damping gives an estimate near 0
with the bound's error bar.
"""

from __future__ import annotations

import warnings

import jax
import jax.numpy as jnp
import numpy as np

from vgjax import validation, linalg
from vgjax.errors import ConvergenceWarning, IllConditionedWarning, ModelWarning, ResolutionWarning
from vgjax.joint.diagnostics import residual_spectrum
from vgjax.joint.motion import Params
from vgjax.joint.schur import prior_information, schur_solve

__all__ = ["statistics", "covariance", "covariance_jit", "time_scores", "long_run_covariance", "andrews_bandwidth",
           "robust_covariance", "modal_std", "poles_to_modal", "unexplained_peaks", "warn_health",
           "ILL_CONDITIONED", "MISFIT_RATIO", "UNEXPLAINED_PEAK_RATIO"]

#: Jacobi-scaled condition number above which a fit's global parameters count as not determined.
ILL_CONDITIONED = 1e10
#: rms above this multiple of the noise level (given, or robust from the residuals) warns.
MISFIT_RATIO = 1.5
#: A residual-spectrum peak this many times the spectrum's local median level, away from
#: every fitted mode, warns as a missed mode.
UNEXPLAINED_PEAK_RATIO = 30.0


def _decay_rate_scale(params: Params, dg: int):
    """``(dg,)`` factors that turn derivatives in ``log sigma`` into derivatives in ``sigma``
    (the poles' first column; the poles lead the global vector)."""
    n = params.poles.shape[0]
    return jnp.ones(dg).at[: 2 * n: 2].set(jnp.exp(-params.poles[:, 0]))


def _scaled_schur(model, params: Params, blocks=None):
    """The normal equations' blocks at ``params`` (``model.normal_blocks``, or ``blocks``
    when already formed there) with the poles in decay rate, Schur-reduced once for
    :func:`covariance` and :func:`time_scores`: ``(U, W, d, cho, UiW, S)``."""
    U, W, V, _, _ = model.normal_blocks(params) if blocks is None else blocks
    d = _decay_rate_scale(params, V.shape[0])  # J_sigma = J_log / sigma
    W, V = W * d, V * d[:, None] * d[None, :]
    zeros_p, zeros_g = jnp.zeros(U.shape[:2]), jnp.zeros(V.shape[0])
    _, _, cho, UiW, S, _, _ = schur_solve(U, W, V, zeros_p, zeros_g, jnp.zeros((), V.dtype))
    return U, W, d, cho, UiW, S


def covariance(model, params: Params, schur=None, blocks=None):
    """Inverse Gauss–Newton matrix of ``model`` at ``params`` with the poles in decay rate:
    ``(cov_global (dg, dg), var_local (P, q k), reduced_scaled (dg, dg))``; at the truth
    and with the noise-level weights this is the Cramér–Rao bound.

    The global block is ``S^-1`` and the local variances are the diagonals of
    ``U^-1 + U^-1 W S^-1 W^T U^-1`` (Triggs et al. 2000, Sec. 6.1); ``reduced_scaled`` is
    the reduced (Schur) matrix ``S`` after Jacobi scaling (``D^-1/2 S D^-1/2``,
    ``D = diag S``), whose condition number does not depend on the parameters' units.
    ``schur``: :func:`_scaled_schur`'s blocks when already formed; else ``blocks``: the normal
    equations' ``(U (P, k, k), W (P, k, dg), V (dg, dg), bp, bg)`` (as ``model.normal_blocks``
    returns them) when formed elsewhere, e.g. summed over chunks of a record
    (:func:`vgjax.design.choose_rate_and_duration`); neither: ``model.normal_blocks(params)``.
    """
    U, _, _, cho, UiW, S = _scaled_schur(model, params, blocks) if schur is None else schur
    Sinv = linalg.spd_inverse(S)
    Uinv = linalg.cho_solve(cho, jnp.broadcast_to(jnp.eye(U.shape[1]), U.shape))
    var_p = jnp.diagonal(Uinv, axis1=1, axis2=2) + jnp.einsum("pij,jk,pik->pi", UiW, Sinv, UiW)
    dS = 1.0 / jnp.sqrt(jnp.maximum(jnp.diagonal(S), jnp.finfo(S.dtype).tiny))
    return Sinv, var_p, S * dS[:, None] * dS[None, :]


#: :func:`covariance` as one compiled program, for the calls outside the compiled solve
#: (bounds, experiment design): called eagerly, each of its operations compiles alone.
covariance_jit = jax.jit(covariance)


def time_scores(model, params: Params, schur=None, S_inv=None):
    """Each sample time's contribution to the globals' estimating equations.

    The fit solves ``J^T r = 0``; to first order the globals' error is ``-S^-1 sum_t e_t``
    with the efficient scores ``e_t = sum_p (J_gpt^T r_pt - W_p^T U_p^-1 J_lpt^T r_pt)``
    (the local blocks eliminated as in the solve; Triggs et al. 2000, Sec. 6.1), so
    ``cov = S^-1 Omega S^-1`` with ``Omega`` the long-run covariance of ``e_t`` plus the
    priors' information. Poles in decay rate, as :func:`covariance` (``schur`` as there;
    ``S_inv``: :func:`covariance`'s ``S^-1`` when already computed). The scores are
    ``model.time_scores`` (the cameras model's products over its targets, or per-block
    autodiff: :func:`~vgjax.joint.schur.time_scores_autodiff`).

    Returns:
        ``(e (T, dg), S_inv (dg, dg), prior (dg, dg))``.
    """
    _, _, d, _, UiW, S = _scaled_schur(model, params) if schur is None else schur
    e = model.time_scores(params, UiW, d)
    S_inv = linalg.spd_inverse(S) if S_inv is None else S_inv
    return e, S_inv, prior_information(model, params) * d[:, None] * d[None, :]


#: Bandwidths (lags) above this count as 'the scores are not short-memory': clipped, and said.
MAX_BANDWIDTH_FRACTION = 0.25


def andrews_bandwidth(e, columns=None) -> float:
    """Data-chosen Bartlett bandwidth (lags) for the long-run covariance of ``e (T, d)``.

    Andrews (1991, Econometrica 59(3), Eq. 6.4 with the AR(1) plug-in of Sec. 6): each
    column (standardised) is fitted by an AR(1) with coefficient ``rho_a`` and innovation
    variance ``s_a^2``; ``alpha = sum 4 rho^2 s^4 / ((1 - rho)^6 (1 + rho)^2) /
    sum s^4 / (1 - rho)^4`` and the bandwidth is ``1.1447 (alpha T)^(1/3)``.

    Args:
        e: ``(T, d)`` scores (time first). columns: the columns that choose the bandwidth
            (default all); columns that are identically zero are skipped.

    Returns:
        The bandwidth ``S`` (lags ``l < S`` get the Bartlett weight ``1 - l / S``), at least 1.
    """
    e = np.asarray(e, float)
    x = e if columns is None else e[:, columns]
    scale = np.sqrt(np.mean(x**2, axis=0))
    x = x[:, scale > 0] / scale[scale > 0]
    if x.shape[1] == 0 or x.shape[0] < 4:
        return 1.0
    rho = np.clip(np.sum(x[1:] * x[:-1], axis=0) / np.sum(x[:-1] ** 2, axis=0), -0.97, 0.97)
    s2 = np.var(x[1:] - rho * x[:-1], axis=0)
    alpha = np.sum(4 * rho**2 * s2**2 / ((1 - rho) ** 6 * (1 + rho) ** 2)) / np.sum(s2**2 / (1 - rho) ** 4)
    return float(max(1.0, 1.1447 * (alpha * x.shape[0]) ** (1 / 3)))


def long_run_covariance(e, *, bandwidth=None, columns=None, prewhiten: bool = True):
    """Heteroskedasticity- and autocorrelation-consistent long-run covariance of the sum of ``e``.

    ``Omega = Gamma_0 + sum_(l < S) (1 - l / S) (Gamma_l + Gamma_l^T)``, ``Gamma_l = sum_t
    e_t e_(t-l)^T`` (Newey & West 1987, Bartlett kernel), with ``S`` from
    :func:`andrews_bandwidth` unless given. With ``prewhiten`` the scores are first
    filtered by a VAR(1), ``u_t = e_t - A e_(t-1)``, the kernel estimate is made on ``u``
    and recoloured, ``(I - A)^-1 Omega_u (I - A)^-T`` (Andrews & Monahan 1992,
    Econometrica 60(4)): far less bias for persistent (coloured) residuals.

    Args:
        e: ``(T, d)`` per-sample scores. bandwidth: lags, or None (data-chosen).
        columns: the columns that choose the bandwidth (default all).

    Returns:
        ``(Omega (d, d), bandwidth)``.
    """
    e = np.asarray(e, float)
    T, d = e.shape
    A = np.zeros((d, d))
    if prewhiten and T > 4 * d:
        active = np.sqrt(np.mean(e**2, axis=0)) > 0
        a = e[:, active]
        lagged = a[:-1].T @ a[:-1]
        A_a = np.linalg.lstsq(lagged, a[:-1].T @ a[1:], rcond=1e-12)[0].T  # e_t ≈ A e_(t-1)
        sv = np.linalg.svd(A_a, compute_uv=False)
        if sv.size and sv[0] > 0.97:  # Andrews & Monahan's adjustment: keep I - A invertible
            U_, s_, Vt_ = np.linalg.svd(A_a)
            A_a = U_ @ np.diag(np.minimum(s_, 0.97)) @ Vt_
        A[np.ix_(active, active)] = A_a
        u = e[1:] - e[:-1] @ A.T
    else:
        u = e
    S = andrews_bandwidth(u, columns) if bandwidth is None else float(bandwidth)
    S = min(S, max(1.0, MAX_BANDWIDTH_FRACTION * len(u)))
    Om = _bartlett_sum(u, S)
    if prewhiten and T > 4 * d:
        B = np.linalg.inv(np.eye(d) - A)
        Om = B @ Om @ B.T
    return Om, S


def _bartlett_sum(u, S: float):
    """``sum_(|l| < S) (1 - |l| / S) sum_t u_t u_(t-l)^T`` ``(d, d)`` for ``u (T, d)``: each
    column convolved with the Bartlett kernel by one FFT (O(T log T) per column, not one
    product per lag), then one product with ``u``."""
    T, lags = len(u), max(1, int(np.ceil(S)))  # S <= 1: u^T u alone
    kernel = 1.0 - np.abs(np.arange(1 - lags, lags)) / max(S, 1.0)
    n = 1 << (T + lags - 2).bit_length()  # a power of two > T + lags - 2: no wrap-around into the lags kept
    smoothed = np.fft.irfft(np.fft.rfft(u, n, axis=0) * np.fft.rfft(kernel, n)[:, None], n, axis=0)
    Om = u.T @ smoothed[lags - 1:lags - 1 + T]  # sum_l k_l u_(t-l) at each t
    return 0.5 * (Om + Om.T)


def robust_covariance(e, S_inv, prior, *, columns=None, prewhiten: bool = True):
    """Sandwich (Huber–White) covariance ``S^-1 (Omega + P) S^-1`` of the globals from the
    scores of :func:`time_scores`, the middle term HAC (:func:`long_run_covariance`) plus the
    priors' information ``P``. Returns ``(cov (dg, dg), bandwidth)``."""
    Om, S = long_run_covariance(e, columns=columns, prewhiten=prewhiten)
    S_inv = np.asarray(S_inv)
    return S_inv @ (Om + np.asarray(prior)) @ S_inv, S


def statistics(model, params: Params, scores: bool = False, blocks=None):
    """``(cost, rms, cov_global, var_local, reduced_scaled)`` at the optimum ``params``:
    the cost in the model's unit (:meth:`~vgjax.joint.observe.Observation.cost_unit`),
    the residual RMS (:meth:`~vgjax.joint.observe.Observation.rms`) and the covariance
    (:func:`covariance` × the residual variance per degree of freedom); with ``scores``
    also :func:`time_scores`' ``(e, S_inv, prior)`` from the same Schur reduction.
    ``blocks``: ``model.normal_blocks(params)`` when the solve formed them (no tangents:
    not under ``jax.grad``)."""
    r = model.residuals(params)
    obs = r["obs"]
    cost = 0.5 * sum(jnp.sum(v**2) for v in jax.tree_util.tree_leaves(r)) * model.cost_unit()
    schur = _scaled_schur(model, params, blocks)
    cov_g, var_p, scaled = covariance(model, params, schur)
    n_par = params.local.size + cov_g.shape[0]
    s2 = jnp.sum(obs**2) / jnp.maximum(model.n_observations() - n_par, 1.0)
    out = (cost, model.rms(obs), s2 * cov_g, s2 * var_p, scaled)
    return out + time_scores(model, params, schur, S_inv=cov_g) if scores else out


def linear_poles(poles):
    """``(log sigma, omega_d)`` → ``(sigma, omega_d)``, ``(n, 2)``."""
    return jnp.stack([jnp.exp(poles[:, 0]), poles[:, 1]], axis=1)


def condition_number(scaled):
    """Condition number of the Jacobi-scaled reduced matrix (one eigenvalue decomposition,
    outside the compiled solve)."""
    xp = jnp if validation.is_traced(scaled) else np
    eig = xp.linalg.eigvalsh(xp.asarray(scaled))
    return eig[-1] / xp.maximum(eig[0], eig[-1] * np.finfo(float).eps)


def poles_to_modal(poles):
    """Poles ``(n, 2)`` = (decay rate 1/s, damped frequency rad/s) → frequency (Hz), damping ratio."""
    sigma = poles[:, 0]
    wd = poles[:, 1]
    wn = jnp.sqrt(sigma**2 + wd**2)
    return wn / (2 * jnp.pi), sigma / wn


def modal_std(poles, cov_poles):
    """Delta-method standard errors of frequency (Hz) and damping from the covariance
    ``(2n, 2n)`` of the poles ``(n, 2)`` in (decay rate, damped frequency)."""
    J = jax.vmap(jax.jacfwd(lambda p: jnp.stack(poles_to_modal(p[None])).reshape(2)))(poles)  # (n, 2, 2)
    n = poles.shape[0]
    cov = cov_poles.reshape(n, 2, n, 2)[jnp.arange(n), :, jnp.arange(n), :]  # (n, 2, 2) diagonal blocks
    var = jnp.einsum("nij,njk,nik->ni", J, cov, J)
    return jnp.sqrt(var[:, 0]), jnp.sqrt(var[:, 1])


def _local_level(power, half_width: int):
    """The spectrum's running median over ``± half_width`` bins (evaluated every quarter
    window and interpolated): its level around each frequency, coloured or not."""
    n = power.size
    step = max(1, half_width // 4)
    centres = np.arange(0, n, step)
    inner = (centres >= half_width) & (centres < n - half_width)  # whole windows: one vectorised median
    level = np.empty(centres.size)
    if inner.any():
        windows = np.lib.stride_tricks.sliding_window_view(power, 2 * half_width + 1)
        level[inner] = np.median(windows[centres[inner] - half_width], axis=1)
    level[~inner] = [np.median(power[max(0, c - half_width):c + half_width + 1]) for c in centres[~inner]]
    return np.interp(np.arange(n), centres, level)


def unexplained_peaks(res, fs: float, frequency, damping=None, *, ratio: float = UNEXPLAINED_PEAK_RATIO,
                      bands=(), segments: int = 1, spectrum=None):
    """Frequencies (Hz) where a residual spectrum holds a peak no fitted mode explains.

    The Hann-windowed periodograms of every channel of ``res`` are averaged (zero-padded
    8×, so that a peak is located to a fraction of ``1/T``; with ``segments > 1`` a Welch
    average over that many half-overlapping segments instead, for a stationary record whose
    raw periodogram scatters). A peak is a local maximum above ``ratio`` × the spectrum's
    running median over ``± 10/T`` (its local level, so that coloured residuals are not
    taken for peaks), above the drift band (``2/T``), farther than ``max(1/T, 3 ζ f)`` from every
    fitted frequency ``f`` (``T``: record length, s) and outside every ``(lo, hi)`` of ``bands``.

    Args:
        res: ``(T, ...)`` residual time histories (NaN or 0 where unobserved).
        fs: sampling rate, Hz. frequency, damping: ``(n,)`` fitted modes (Hz, ratio).
        bands: ``((lo, hi), ...)`` Hz already explained (an ambient fit's bands).
        segments: as in :func:`vgjax.joint.diagnostics.residual_spectrum`.
        spectrum: that function's ``(freq, power)`` of ``res`` with these ``segments``,
            where the caller has it already.

    Returns:
        ``(k,)`` peak frequencies, Hz, strongest first.
    """
    spectrum = residual_spectrum(res, fs, segments) if spectrum is None else spectrum
    if spectrum is None:
        return np.zeros(0)
    freq, power = spectrum
    duration = np.shape(res)[0] / fs
    floor = _local_level(power, max(4, int(round(10.0 / duration / (freq[1] - freq[0])))))
    if not np.all(floor > 0):
        return np.zeros(0)
    local_max = np.r_[False, (power[1:-1] > power[:-2]) & (power[1:-1] >= power[2:]), False]
    candidate = local_max & (power > ratio * floor) & (freq > 2.0 / duration)
    damping = np.zeros(np.size(frequency)) if damping is None else np.abs(np.asarray(damping, float))
    for f, z in zip(np.atleast_1d(frequency), np.atleast_1d(damping)):
        candidate &= np.abs(freq - f) > max(1.0 / duration, 3 * z * f)
    for lo, hi in bands:
        candidate &= (freq < lo) | (freq > hi)
    order = np.nonzero(candidate)[0][np.argsort(power[candidate])[::-1]]
    peaks = []
    for k in order:
        if all(abs(freq[k] - p) > 1.0 / duration for p in peaks):
            peaks.append(float(freq[k]))
    return np.asarray(peaks)


def warn_health(fit, res, fs: float, *, rms: float, noise=None, noise_free: bool = False, max_steps: int,
                robust: bool = False, what: str = "refine", unit: str = "px", stacklevel: int = 4,
                spectrum=None) -> None:
    """Say so when a fit did not converge, the data do not determine its parameters, its
    residuals show something the model misses, or a damping is not resolved.

    Args:
        fit: the :class:`vgjax.Fit`. res: ``(T, ...)`` residuals, time first (NaN where
            unobserved), in the unit that ``rms`` and ``noise`` share. rms: their RMS.
        noise: the noise level the user gave (same unit), or None (then the robust
            level of ``res``). noise_free: the data have no noise to read residuals in.
        stacklevel: of the warnings, so that they name the user's call.
        spectrum: :func:`vgjax.joint.diagnostics.residual_spectrum` of ``res`` (one
            segment), where the caller has it already.
    """
    if not fit.converged:
        warnings.warn(f"{what} did not converge (optimistix result {int(np.asarray(fit.result))}; "
                      f"{int(fit.n_steps)} steps over all solves, max_steps={max_steps} per solve); check "
                      "Fit.converged before using the estimates", ConvergenceWarning, stacklevel=stacklevel)
    cond = float(fit.condition_number)
    if not cond < ILL_CONDITIONED:
        warnings.warn(f"{what}: the reduced normal matrix has condition number {cond:.1e}: some combination of "
                      "the global parameters (poles, camera poses, offsets or intrinsics) is not determined by the "
                      "data (its standard errors are not meaningful); fix cameras (prior='fixed'), drop intrinsics, "
                      "or add data", IllConditionedWarning, stacklevel=stacklevel)
    level = float(noise) if noise is not None else float(1.4826 * np.nanmedian(np.abs(res)))
    level = max(level, np.finfo(float).tiny)
    if not noise_free and not robust and rms > MISFIT_RATIO * level:
        source = "the given noise" if noise is not None else "the robust noise level of the residuals"
        warnings.warn(f"{what}: rms residual {rms:.3g} {unit} is {rms / level:.1f} x {source} ({level:.3g} {unit}): "
                      "outliers or mis-tracks (see vgjax.outlier_report; despike the tracks or use robust='huber') "
                      "or motion the model misses", ModelWarning, stacklevel=stacklevel)
    m = fit.modes
    ambient = fit.layout.excitation == "ambient"
    peaks = () if noise_free else unexplained_peaks(res, fs, np.asarray(m.frequency), np.asarray(m.damping),
                                                    bands=fit.layout.bands_hz, segments=16 if ambient else 1,
                                                    spectrum=None if ambient else spectrum)
    duration = np.shape(res)[0] / fs
    slow = np.asarray(peaks)[np.asarray(peaks) < 5.0 / duration] if len(peaks) else np.zeros(0)
    peaks = np.asarray(peaks)[np.asarray(peaks) >= 5.0 / duration] if len(peaks) else peaks
    if slow.size and not ambient:
        warnings.warn(f"{what}: the residuals drift (their spectrum peaks at {', '.join(f'{p:.3g}' for p in slow[:3])} "
                      f"Hz, below 5 / T = {5 / duration:.3g} Hz): a slow drift the fit does not model; refine with "
                      "drift=1 or 2 (a polynomial per channel)", ModelWarning, stacklevel=stacklevel)
    if len(peaks):
        listed = ", ".join(f"{p:.3f}" for p in peaks[:5])
        warnings.warn(f"{what}: the {'record' if ambient else 'residual'} spectrum has a peak at {listed} Hz that "
                      "no fitted mode explains: a "
                      "mode missing from the start (identify with a wider frequency_range or higher orders, then "
                      "refine from modes that include it)", ModelWarning, stacklevel=stacklevel)
    diag = fit.diagnostics
    if diag is not None and not noise_free and diag.n_not_white:
        bad = np.argwhere(~np.asarray(diag.white))
        axes = "(camera, target, axis)" if fit.layout.observation == "cameras" else "(0-based channel index)"
        listed = ", ".join(str(tuple(int(i) for i in b)) if b.size > 1 else str(int(b[0])) for b in bad[:6])
        listed += ", ..." if len(bad) > 6 else ""
        with np.errstate(invalid="ignore", divide="ignore"):
            inflation = np.nanmax(np.asarray(fit.robust_std["damping"]) / np.asarray(fit.model_std["damping"]))
        if ambient:
            warnings.warn(f"{what}: in {len(bad)} of {np.size(diag.white)} channels the fitted spectrum misses "
                          f"structure in the bands (Ljung-Box of the standardised FFT ordinates along frequency, "
                          f"{diag.lags} lags, family-wise level 1 %): {axes} {listed}; a mode or a coloured "
                          "excitation the model misses; the standard errors reported are the likelihood's own, the "
                          f"sandwich ones (Fit.robust_std) are up to {inflation:.2g} x them", ModelWarning,
                          stacklevel=stacklevel)
        else:
            warnings.warn(f"{what}: the residuals of {len(bad)} of {np.size(diag.white)} channels are not white "
                          f"(Ljung-Box over {diag.lags} lags, family-wise level 1 %): {axes} {listed}; coloured "
                          "noise, drift or motion the model misses. The standard errors reported are the robust "
                          f"(HAC sandwich) ones, up to {inflation:.2g} x the model-based ones (Fit.model_std), "
                          "which do not hold here", ModelWarning, stacklevel=stacklevel)
    z, z_std = np.asarray(m.damping), np.asarray(m.damping_std)
    for i in np.nonzero(~(z > 1.96 * z_std))[0]:
        warnings.warn(f"{what}: mode {i + 1} ({float(m.frequency[i]):.4g} Hz): the record does not resolve its damping "
                      f"(zeta = {100 * z[i]:.3g} % ± {100 * z_std[i]:.2g} %; a resolved damping is positive with "
                      "its 95 % interval above 0); a longer record or lower noise is needed", ResolutionWarning,
                      stacklevel=stacklevel)
