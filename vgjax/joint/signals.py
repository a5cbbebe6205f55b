"""The joint fit on signals: any channels ``(T, ...)`` (accelerometers, strain gauges, one
camera's image-plane tracks), :func:`refine_signals` and its bound :func:`crlb_signals`
(GUIDE §3). Free decays are fitted in the time domain (the shared solve of
:mod:`vgjax.joint.solve`), ambient records by the spectral likelihood of
:mod:`vgjax.joint.ambient`.
"""

from __future__ import annotations


import jax.numpy as jnp
import numpy as np

from vgjax import validation
from vgjax.eigensystem import Modes
from vgjax.errors import InputError
from vgjax.excitation import check_excitation, classify_excitation
from vgjax.joint import ambient
from vgjax.joint.fit import Fit, Layout
from vgjax.joint.motion import Params, log_poles, time_basis
from vgjax.joint.observe import Signals, channel_blocks
from vgjax.joint.stats import covariance_jit, linear_poles, modal_std, unexplained_peaks, warn_health
from vgjax.joint.solve import (HALF_NORMAL_MEDIAN, RAYLEIGH_MEDIAN, check_robust, fit_residuals, init_modes, irls,
                               make_fit, pack_params, params_from_fit, residuals_jit, run_core, start_poles)
from vgjax.linalg import few_blas_threads

__all__ = ["refine_signals", "crlb_signals"]


def signals_model(y, fs, drift_degree, noise, shared_noise, missing=None):
    """``(layout-free model, seen mask)`` of data ``y (T, ...)``; ``noise`` broadcastable to the channels."""
    T, cs = y.shape[0], y.shape[1:]
    P, k = channel_blocks(cs)
    yb = y.reshape(T, P, k)
    seen = np.isfinite(yb) if missing is None else ~np.asarray(missing, bool).reshape(T, P, k)
    noise = np.broadcast_to(np.asarray(noise, float), cs).reshape(P, k)
    with np.errstate(invalid="ignore"):
        spread = np.nanstd(np.where(seen, yb, np.nan), axis=0) if seen.any() else np.ones((P, k))
    floor = 1e-9 * np.where(np.isfinite(spread) & (spread > 0), spread, 1.0)
    model = Signals(t=jnp.arange(T) / fs, drift_degree=drift_degree, duration=T / fs,
                    y=jnp.asarray(np.where(seen, yb, 0.0)), weight=jnp.asarray(seen / noise[None] ** 2),
                    noise=jnp.asarray(noise), floor=jnp.asarray(floor), shared_noise=bool(shared_noise))
    return model, seen


def _linear_start(model: Signals, f, z) -> Params:
    """Parameters at the poles of ``(f, z)`` with every block's coefficients the weighted
    linear least-squares fit given those poles (the model is linear in them)."""
    poles = log_poles(f, z)
    B = np.asarray(time_basis(poles, model.t, model.drift_degree, model.duration))  # (T, q)
    w, yb = np.asarray(model.weight), np.asarray(model.y)  # (T, P, k)
    N = np.einsum("tl,tpk,tm->pklm", B, w, B)
    rhs = np.einsum("tl,tpk->pkl", B, w * yb)
    ridge = 1e-12 * np.trace(N, axis1=-2, axis2=-1)[..., None, None] / N.shape[-1] + 1e-300
    coeff = np.linalg.solve(N + ridge * np.eye(N.shape[-1]), rhs[..., None])[..., 0]  # (P, k, q)
    return Params(poles=poles, local=jnp.asarray(np.moveaxis(coeff, 1, 2)), extra={})


def excitation_kind(excitation: str, y, fs: float, init: Modes) -> str:
    """``"free"`` or ``"ambient"``: as given, or for ``"auto"`` decided from the data at the
    start's modes (:func:`vgjax.excitation.classify_excitation`). Spectral peaks of the
    data that the start lacks (:func:`vgjax.joint.stats.unexplained_peaks`) bound the
    tested bands as the start's modes do: a missed mode next to a found one would beat
    in its band, and a free decay would read as ambient."""
    check_excitation(excitation)
    if excitation != "auto":
        return excitation
    frequency, damping = np.asarray(init.frequency), np.asarray(init.damping)
    missed = unexplained_peaks(y, fs, frequency, damping)
    return classify_excitation(y, fs, frequency, damping, neighbours=missed).kind


def fit_channels(y, fs, init, *, drift, noise, robust, robust_scale, max_steps, rtol, atol, shared_noise,
                     observation, cameras, units, what, excitation="free", response="displacement") -> Fit:
    """The signals model's fit (also one camera's image-plane fit); ambient records go to
    :func:`vgjax.joint.ambient.refine_channels`."""
    fs = validation.positive("fs", fs)
    init = init_modes(init)
    drift = int(validation.nonnegative("drift", drift))
    T, cs = y.shape[0], y.shape[1:]
    seen = np.isfinite(y)
    empty = ~seen.any(axis=0)
    if empty.any():
        raise InputError(f"{'uv' if observation == 'image' else 'y'}: channels {np.argwhere(empty).tolist()} have "
                         "no sample; drop them first")
    if excitation_kind(excitation, y, fs, init) == "ambient":
        if noise is not None or robust is not None:
            raise InputError(f"{what}: noise= and robust= belong to the free-decay fit; the ambient fit estimates the "
                             "noise in each band and its standard errors are robust already (excitation='ambient')")
        fit = ambient.refine_channels(y, fs, init, shared_noise=shared_noise, observation=observation,
                                      cameras=cameras, units=units, response=response)
        with np.errstate(invalid="ignore"):
            data = (y - np.nanmean(y, axis=0)) / np.asarray(fit.noise)
        warn_health(fit, data, fs, rms=0.0, max_steps=max_steps, what=what, unit="noise std",
                    stacklevel=5 if observation == "image" else 4)
        return fit
    fixed_noise = noise is not None
    if fixed_noise:
        noise = validation.array("noise", noise)
        try:
            np.broadcast_to(noise, cs)
        except ValueError:
            raise InputError(f"noise must be a scalar or broadcast to the channels {cs}, got shape "
                             f"{np.shape(noise)}") from None
        if not np.all(noise > 0):
            raise InputError("noise must be > 0 for every channel")
        start_noise = noise
    else:  # a first weighting that evens out the channels' scales; re-estimated below
        with np.errstate(invalid="ignore"):
            spread = np.nanstd(y, axis=0)
        spread = np.where(spread > 0, spread, 1.0)
        start_noise = np.full(cs, np.sqrt(np.mean(spread**2))) if shared_noise else spread
    model, seen_b = signals_model(y, fs, drift, start_noise, shared_noise)
    layout = Layout(n_modes=init.n_modes, n_cameras=len(cameras), drift_degree=drift, time_offsets=False,
                    free_cameras=False, duration=T / fs, observation=observation, channel_shape=tuple(cs),
                    units=units)
    if isinstance(init, Fit):
        params = params_from_fit(init, layout, model)
    else:
        params = _linear_start(model, *start_poles(init))
    run = lambda p, m: run_core(p, m, max_steps, rtol, atol)  # noqa: E731
    sol = run(params, model)
    steps = sol.n_steps
    rounds = 0 if fixed_noise else 2  # per-channel noise: alternate with the fit (the ML weights)
    for _ in range(rounds):
        model = model.reweighted(sol.rms)
        sol = run(sol.params, model)
        steps = steps + sol.n_steps
    if robust is not None:  # lengths in noise units: per sample (shared noise) or per channel
        noise_b = np.asarray(model.noise)[None]
        unit = lambda p: model.unweighted(residuals_jit(model, p)) / noise_b  # noqa: E731
        length = (lambda p: np.linalg.norm(unit(p), axis=-1)) if shared_noise else (lambda p: np.abs(unit(p)))
        med = RAYLEIGH_MEDIAN if shared_noise and noise_b.shape[-1] == 2 else HALF_NORMAL_MEDIAN
        scale = robust_scale / float(np.mean(noise_b)) if robust_scale else None
        sol, model, more = irls(run, sol, model, length, seen_b / noise_b**2, robust, scale, med)
        steps = steps + more
    res = fit_residuals(model, sol.params, layout)  # (T, *cs) data units: the fit's diagnostics use them too
    fit = make_fit(sol, steps, model, layout, cameras, fs, res=res)
    sigma = np.asarray(model.noise).reshape(cs)
    res_n = res / sigma
    rms_n = float(np.sqrt(np.nanmean(res_n**2)))
    noise_free = bool(np.all(np.asarray(model.noise) <= np.asarray(model.floor) * 1.0001))
    warn_health(fit, res_n, fs, rms=rms_n, noise=1.0 if fixed_noise else None, noise_free=noise_free,
                max_steps=max_steps, robust=robust is not None, what=what, unit="noise std",
                stacklevel=5 if observation == "image" else 4)
    return fit


@few_blas_threads
def refine_signals(y, fs: float, init: Modes | Fit, *, drift: int = 0, noise=None, robust: str | None = None,
                   robust_scale: float | None = None, excitation: str = "auto", response: str = "displacement",
                   max_steps: int = 100, rtol: float = 1e-10, atol: float = 1e-10) -> Fit:
    """Maximum-likelihood refinement of ERA (or SSI-cov) estimates on any channels.

    **Free decays** (``excitation="free"``, or ``"auto"`` deciding so): each channel is
    modelled as ``y_c(t) = y0_c + sum_r Re(psi_cr exp(lambda_r t)) [+ drift] + noise``
    (:class:`vgjax.joint.observe.Signals`), with white Gaussian noise of its own level per
    channel. The poles are shared by every channel; offsets, complex amplitudes and drift
    are per channel. Minimising the weighted squared residuals is the maximum-likelihood
    estimator; with the noise levels estimated (the default) the fit alternates with the
    per-channel RMS (two re-weighting rounds). The model is linear in the per-channel
    coefficients, so the start takes only ``init``'s frequencies and damping ratios and
    solves the rest by linear least squares.

    **Ambient (output-only) records** (``excitation="ambient"``, or ``"auto"`` deciding
    so): the stochastic modal model, maximum likelihood in the frequency domain band by
    band around the modes (:mod:`vgjax.joint.ambient`: Whittle likelihood, Au's fast
    Bayesian FFT model with real shapes, a Hermitian modal-force density and a noise
    density per channel and band). A free-decay fit of an ambient record gives standard
    errors that mean nothing; ``"auto"`` keeps that from happening silently
    (:func:`vgjax.excitation.classify_excitation`, recorded in ``layout.excitation``).

    The reported standard errors are the robust (sandwich, HAC) ones for free decays and the
    likelihood's own for ambient records, as their coverage over independent records decided;
    both kinds are in ``Fit.model_std`` / ``Fit.robust_std``, the residual checks in
    ``Fit.diagnostics`` (see :class:`Fit`).

    Args:
        y: ``(T, ...)`` samples at ``fs``; trailing axes are channels: one channel
            ``(T,)``, accelerometers or strain gauges ``(T, M)``, one camera's pixel
            displacements ``(T, P, 2)``, triangulated displacements ``(T, P, 3)``. NaN
            marks a missing sample. Channels in the last axis (when there are two or more
            channel axes) form one block.
        fs: sampling rate, Hz.
        init: :class:`vgjax.Modes` (from :func:`vgjax.identify` on ``y``; its shapes are
            not needed), or a :class:`Fit` of ``refine_signals`` on the same channels.
        drift: degree of a polynomial drift per channel (0: none).
        noise: noise standard deviation(s) in the data's units: a scalar, or an array
            broadcasting to the channel shape. Default None: estimated per channel.
        robust: ``None``, ``"huber"`` or ``"cauchy"``: three IRLS rounds on each sample's
            residual in units of its channel's noise level.
        robust_scale: the loss's scale in the data's units (default 3 × the robust noise level).
        excitation: ``"auto"`` (default), ``"free"`` or ``"ambient"``.
        response: what an ambient record measures, ``"displacement"`` (default),
            ``"velocity"`` or ``"acceleration"`` (the modal transfer function's power of
            ``i omega``; free decays do not need it).
        max_steps: solver step limit per solve.

    Returns:
        :class:`Fit` with ``modes`` (frequency Hz, damping, standard errors; shapes
        ``(n, ...)`` complex amplitudes at t = 0 in the data's units for a free decay, real
        and scaled to unit peak for an ambient record), ``X0`` the per-channel offsets
        (means), ``noise`` and ``rms_px`` per channel (the data's units),
        ``layout.observation == "signals"``; no cameras.

    Warns: as :func:`refine` (convergence, conditioning, residuals beyond the noise level
    or with an unexplained spectral peak, unresolved damping).

    Reference: ML estimation of damped sinusoids in white noise (Cramér–Rao bound: GUIDE
    §3, :func:`crlb_signals`); Schur elimination: Triggs et al. 2000, Sec. 6.1; robust
    covariance: Newey & West 1987, Andrews 1991, Andrews & Monahan 1992; ambient: Whittle
    1953, Au 2011 (MSSP 25(7)), Au 2012 (MSSP 26).
    """
    y = validation.array("y", y, min_ndim=1, allow_nan=True)
    if validation.is_traced(y):
        raise InputError("refine_signals is not differentiable with respect to y")
    y = np.asarray(y, float)
    if y.ndim == 1:  # one channel
        y = y[:, None]
    if y.shape[0] < 8:
        raise InputError(f"y must have at least 8 samples along its first (time) axis, got {y.shape[0]}")
    if isinstance(init, Fit) and init.layout.observation != "signals":
        raise InputError("init: a Fit of another observation model; give its .modes")
    return fit_channels(y, fs, init, drift=drift, noise=noise, robust=robust,
                        robust_scale=check_robust(robust, robust_scale, "robust_scale", False),
                        max_steps=max_steps, rtol=rtol, atol=atol, shared_noise=False, observation="signals",
                        cameras=[], units="data", what="refine_signals", excitation=excitation,
                        response=response)


@few_blas_threads
def crlb_signals(modes, fs: float, duration: float, noise, *, drift: int = 0, missing=None) -> dict:
    """Cramér–Rao bound of :func:`refine_signals`'s parameters for one record.

    The Fisher matrix is ``J^T J`` of the noise-weighted residuals at the true
    parameters; its inverse (by the same Schur structure as the fit) is the bound. For one
    mode in one channel it is the closed form of GUIDE §3 (``CRB(omega) = CRB(alpha) =
    (2 sigma^2 / A^2) S0 / (S0 S2 - S1^2)`` per sample), up to the offset also fitted.

    Args:
        modes: :class:`vgjax.Modes` with shapes ``(n, ...)`` complex amplitudes in the data's
            units (the channels' shape), or ``(frequency, damping, shapes)``.
        fs: sampling rate, Hz. duration: record length, s.
        noise: noise standard deviation, a scalar or broadcasting to the channel shape.
        drift: degree of the polynomial drift the fit would also estimate.
        missing: optional ``(T, ...)`` boolean mask of missing samples.

    Returns:
        dict of standard-deviation bounds: ``frequency`` (Hz), ``damping`` (ratio) and
        ``offset`` (the channels' shape, the data's units).
    """
    if isinstance(modes, Modes):
        f, z, s = modes.frequency, modes.damping, modes.shapes
    else:
        try:
            f, z, s = modes
        except (TypeError, ValueError):
            raise InputError("modes must be a vgjax.Modes or (frequency, damping, shapes)") from None
    f = validation.array("modes.frequency", f, ndim=1)
    z = validation.array("modes.damping", z, ndim=1)
    s = np.asarray(s)
    if s.ndim < 2 or s.shape[0] != f.shape[0]:
        raise InputError(f"modes.shapes must have shape (n, ...) with n = {f.shape[0]} modes, got {s.shape}")
    fs = validation.positive("fs", fs)
    T = int(round(validation.positive("duration", duration) * fs))
    cs = s.shape[1:]
    noise = validation.array("noise", noise)
    if not np.all(noise > 0):
        raise InputError("noise must be > 0 for every channel")
    drift = int(validation.nonnegative("drift", drift))
    y = np.ones((T, *cs))  # values unused: the Jacobian at the truth does not depend on them
    model, _ = signals_model(y, fs, drift, noise, False, missing=missing)
    P, k = channel_blocks(cs)
    params = pack_params(f, z, jnp.asarray(s).reshape(f.shape[0], P, k), jnp.zeros((P, k)), drift, {})
    cov_g, var_p, _ = covariance_jit(model, params)
    f_std, z_std = modal_std(linear_poles(params.poles), cov_g[: 2 * f.shape[0], : 2 * f.shape[0]])
    offset = np.sqrt(np.asarray(var_p).reshape(params.local.shape)[:, 0, :]).reshape(cs)
    return {"frequency": np.asarray(f_std), "damping": np.asarray(z_std), "offset": offset}
