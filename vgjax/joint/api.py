"""Entry points of the joint fit on calibrated cameras: :func:`refine`, :func:`refine_batch`,
:func:`crlb`, :func:`residuals`, :func:`outlier_report` (:func:`refine_signals` and
:func:`crlb_signals` are in :mod:`vgjax.joint.signals`; one camera's image plane is fitted
there as signals).

Each validates its input, builds an observation model (:mod:`vgjax.joint.observe`) and
the starting :class:`~vgjax.joint.motion.Params`, runs the Schur-eliminated
Levenberg–Marquardt solve (:mod:`vgjax.joint.schur`) and its statistics
(:mod:`vgjax.joint.stats`) in one compiled call, and returns a :class:`Fit`.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from vgjax import validation
from vgjax.camera import Camera
from vgjax.eigensystem import Modes
from vgjax.errors import IllConditionedWarning, InputError
from vgjax.host_transfer import to_device
from vgjax.joint.motion import Params, time_basis
from vgjax.joint.observe import NOISE_FREE_PX, Cameras, Prior, camera_params
from vgjax.joint.schur import global_slices
from vgjax.excitation import check_excitation
from vgjax.joint import ambient
from vgjax.joint.fit import Fit, Layout
from vgjax.joint.stats import covariance_jit, linear_poles, modal_std, warn_health
from vgjax.linalg import few_blas_threads
from vgjax.pipeline import despike_with_warning
from vgjax.triangulation import pixel_sqrt_information, triangulate, undetermined_coordinates, undetermined_message

from vgjax.joint.signals import fit_channels, signals_model, excitation_kind
from vgjax.joint.diagnostics import residual_spectrum
from vgjax.joint.solve import (RAYLEIGH_MEDIAN, check_robust, core_batch, fit_residuals, init_modes, irls, make_fit,
                               pack_params, params_from_fit, residuals_jit, run_core, solver_settings,
                               start_poles)

__all__ = ["refine", "refine_batch", "crlb", "residuals", "outlier_report", "joint_problem"]


# -- several cameras ----------------------------------------------------------------------
def _prepare(cameras, uv, fs, init, prior, time_offsets, drift_degree, noise_px=1.0, intrinsics=False, uv_std=None,
             directions=None):
    """Validate the inputs of the several-camera model; return ``(cameras, uv, fs, layout, model)``.
    ``uv`` and the cameras may be JAX tracers (under ``jax.grad``): value checks are then skipped.
    With ``uv_std`` (and ``directions``) the model whitens each observation
    (:func:`_whitening`) and ``noise_px`` is their typical level."""
    cameras = validation.cameras("cameras", cameras, min_count=1)
    uv = validation.array("uv", uv, ndim=4, last=2, allow_nan=True)
    C, T, P, _ = uv.shape
    if C != len(cameras):
        raise InputError(f"uv must have shape (C, T, P, 2) with C = {len(cameras)} cameras, got {tuple(uv.shape)}")
    fs = validation.positive("fs", fs)
    init = init_modes(init)
    if C >= 2 and tuple(np.shape(init.shapes)) != (init.n_modes, P, 3):
        raise InputError(f"init.shapes must have shape (n, P, 3) = ({init.n_modes}, {P}, 3), "
                         f"got {tuple(np.shape(init.shapes))}")
    if not validation.is_traced(uv):
        uv = np.asarray(uv, float)  # a concrete jax.Array too: no weakly typed weights, no recompile
    xp = jnp if validation.is_traced(uv) else np
    seen = xp.isfinite(uv).all(axis=-1)
    if not validation.is_traced(uv):
        empty = np.nonzero(~np.asarray(seen).any(axis=(0, 1)))[0]
        if empty.size:
            raise InputError(f"uv: targets {empty.tolist()} have no observation in any camera; drop them first")
    if time_offsets and C < 2:
        raise InputError("time_offsets=True needs at least 2 cameras")
    if intrinsics and C < 2:
        raise InputError("intrinsics=True needs at least 2 cameras (one view does not determine them)")
    free_cameras = not (isinstance(prior, str) and prior == "fixed")
    prior = Prior() if prior is None or not free_cameras else prior
    if not isinstance(prior, Prior):
        raise InputError(f"prior must be a vgjax.Prior or 'fixed', got {prior!r}")
    sqrt_info, intr_sqrt_info = prior.sqrt_info()
    if not free_cameras:
        sqrt_info = np.zeros(6)
    drift_degree = int(validation.nonnegative("drift", drift_degree))
    whiten = None
    if uv_std is not None:
        whiten, noise_px = _whitening(uv_std, directions, uv.shape, np.asarray(seen))
    elif directions is not None:
        raise InputError("directions needs uv_std (the uncertainty along and across each direction)")
    noise_px = validation.positive("noise_px", noise_px)
    layout = Layout(n_modes=init.n_modes, n_cameras=C, drift_degree=drift_degree, time_offsets=bool(time_offsets),
                    free_cameras=free_cameras, duration=T / fs, free_intrinsics=bool(intrinsics))
    pose0, intr0 = camera_params(cameras)
    model = Cameras(t=jnp.arange(T) / fs, drift_degree=drift_degree, duration=T / fs,  # to_device: no slow host copy
                    uv=to_device(xp.where(seen[..., None], uv, 0.0)),
                    weight=to_device(seen / xp.asarray(noise_px**2, float)),
                    K=jnp.stack([c.K for c in cameras]), dist=jnp.stack([c.dist for c in cameras]), pose0=pose0,
                    prior_sqrt_info=jnp.asarray(sqrt_info), intr0=intr0, intr_sqrt_info=jnp.asarray(intr_sqrt_info),
                    noise_px=jnp.asarray(noise_px, float), time_offsets=bool(time_offsets),
                    free_cameras=free_cameras, free_intrinsics=bool(intrinsics), whiten=whiten, dt=1.0 / fs)
    return cameras, uv, fs, layout, model


def _whitening(uv_std, directions, shape, seen):
    """``(whiten (C, T, P, 2, 2), noise_px)`` of :class:`~vgjax.joint.observe.Cameras` from
    per-observation uncertainties: ``noise_px`` is their typical level (the root of the
    mean information per measured component, over the observations ``seen``), ``whiten``
    the square-root information relative to it."""
    L = np.asarray(pixel_sqrt_information(uv_std, directions, shape=shape))
    L = np.where(seen[..., None, None], L, 0.0)
    info = np.sum(L**2, axis=-1)  # (C, T, P, 2) per row
    if not np.any(info > 0):
        raise InputError("uv_std: no observed component has a finite uncertainty")
    noise_px = float(np.sqrt(np.sum(info > 0) / np.sum(info)))
    return to_device(L * noise_px), noise_px


def _initial_params(cameras, uv, fs, init: Modes, layout: Layout, model: Cameras) -> Params:
    """Start from ``init``'s modes; ``X0`` from the triangulated tracks minus their modal motion."""
    f, z = start_poles(init)
    shapes = np.nan_to_num(np.asarray(init.shapes))
    params = pack_params(f, z, shapes, jnp.zeros((uv.shape[2], 3)), layout.drift_degree, model.extra0())
    modal = np.asarray(time_basis(params.poles, model.t, 0, layout.duration))[:, 1:]  # (T, 2n)
    coeff = np.concatenate([shapes.real, shapes.imag], axis=0)  # (2n, P, 3)
    X = np.asarray(triangulate(cameras, uv, refine_steps=1))
    X0 = np.nanmedian(X - np.einsum("tk,kpa->tpa", modal, coeff), axis=0)
    if np.isnan(X0).any():
        raise InputError("uv: cannot place every target in 3D (each needs frames seen by two cameras)")
    return eqx.tree_at(lambda p: p.local, params, params.local.at[:, 0, :].set(X0))


@few_blas_threads
def refine(cameras: Sequence[Camera], uv, fs: float, init: Modes | Fit, *, prior: Prior | str | None = None,
           robust: str | None = None, robust_scale_px: float | None = None, time_offsets: bool = False,
           drift: int = 0, intrinsics: bool = False, noise_px: float | None = None, despike_tracks: bool = True,
           excitation: str = "auto", response: str = "displacement", max_steps: int = 100, rtol: float = 1e-10,
           atol: float = 1e-10, uv_std=None, directions=None) -> Fit:
    """Refine cameras and modes jointly against the 2D observations (maximum likelihood).

    Every target moves as ``X_p(t) = X0_p + sum_r Re(psi_pr exp(lambda_r t)) [+ drift]``
    (:mod:`vgjax.joint.motion`) and camera ``c`` sees ``uv_cp(t) = project_c(X_p(t + tau_c))``
    (:class:`vgjax.joint.observe.Cameras`). Minimising the squared reprojection residuals
    over camera poses, time offsets, poles, ``X0`` and ``psi`` is the maximum-likelihood
    estimator under Gaussian pixel noise. The poses and ``X0`` are defined only up to a
    similarity, so the extrinsics carry a Gaussian prior centred on the calibration (the gauge).

    **One camera** (``cameras`` of length 1): a single view cannot resolve depth, so the
    fit is made in the image plane: each target's pixel position (undistorted with the
    camera's calibration) moves as ``x0_p + sum_r Re(psi_pr exp(lambda_r t))`` with
    ``psi`` in px (:func:`refine_signals` with one noise level for both axes). Identifiable:
    frequencies, damping ratios, and each mode's image-plane shape, the projection of its 3D
    shape scaled by focal length over depth. Not identifiable, and never reported: the
    depth component, shapes in mm (without a known depth), the camera pose. The
    :class:`Fit` then has ``X0 (P, 2)`` and shapes ``(n, P, 2)`` in px, ``layout.observation
    == "image"``; ``init``'s shapes may be anything (e.g. :func:`vgjax.identify` on the
    pixel tracks): the fit starts from its frequencies and damping ratios.

    Args:
        cameras: ``C`` calibrated :class:`vgjax.Camera` (poses are the prior's centre).
        uv: ``(C, T, P, 2)`` observed pixels; NaN marks a missing observation.
        fs: frame rate, Hz.
        init: starting :class:`vgjax.Modes` with ``shapes (n, P, 3)`` in mm (from
            :func:`vgjax.two_stage`; NaN shapes start at 0, ``X0`` from the triangulated
            tracks), or an earlier :class:`Fit` of the same recording layout (start from
            all its parameters: warm restarts, and the differentiable path below).
        prior: :class:`Prior` on the extrinsics (default ``Prior()``: 1e-3 rad, 1 mm), or
            ``"fixed"`` to hold the cameras fixed. Either fixes the similarity gauge.
        robust: ``None``, ``"huber"`` or ``"cauchy"``: iteratively reweighted least
            squares (three reweighting rounds) on the residual length of each observation.
        robust_scale_px: the loss's scale, px (> 0). Default: 3 × the noise standard
            deviation estimated from the first fit's residual lengths (their median over
            ``sqrt(2 ln 2)``, the median of a 2-D Gaussian residual's length).
        time_offsets: also estimate each camera's sampling delay (camera 0 is the reference).
        drift: degree of a polynomial drift per target and axis (0: none).
        intrinsics: also refine each camera's fx, fy, cx, cy and distortion (k1, k2, p1,
            p2, k3) under the prior's intrinsic standard deviations (default: fixed).
        noise_px: standard deviation of the pixel noise, px, which weighs the observations
            against the prior. Default: estimated, by a second solve from the first one's
            optimum with ``noise_px`` = its ``rms_px`` (the maximum-likelihood weighting;
            skipped for noise-free data, rms below 1e-6 px).
        despike_tracks: first drop mis-tracked observations (default), as
            :func:`vgjax.two_stage` does (:func:`vgjax.pipeline.despike`, a Hampel filter
            on each pixel track), with a warning saying how many; skipped under
            ``jax.grad`` (``uv`` traced).
        excitation: ``"auto"`` (default: decided from the triangulated motion,
            :func:`vgjax.excitation.classify_excitation`), ``"free"`` (the free-decay model
            above) or ``"ambient"``: the stochastic modal model of a stationary response
            fitted in the frequency domain with the camera projection as the measurement
            model (:func:`vgjax.joint.ambient.refine_cameras`: rest positions and poses from
            the tracks' means under the prior, the modes from the pixel fluctuations; shapes
            real, unit peak). Under ``jax.grad`` the free-decay model is used.
        response: what the ambient record's channels measure (``"displacement"`` for
            tracked pixels).
        max_steps: solver step limit.
        uv_std: optional ``(C, T, P, 2)`` standard uncertainty of each observation, px
            (:attr:`vgjax.tracking.Tracks.std`; two or more cameras): each pixel component is
            weighted by its own ``1/std²`` (:func:`vgjax.triangulation.pixel_sqrt_information`),
            ``inf`` for a component not measured (weight 0). Their common scale is still
            estimated from the residuals (as with ``noise_px=None``, which it replaces).
        directions: optional ``(C, P, 2)`` unit vectors of points tracked in the 1-D mode
            (:attr:`vgjax.tracking.Tracks.directions`; zeros for 2-D points): ``uv_std`` is then
            along and across each direction, and such a point gives one equation per camera.
            Where the cameras' equations leave a target's motion along some coordinate
            undetermined (two cameras in the 1-D mode: motion along the stripes), its mode
            shapes are NaN there and its ``X0_std`` is inf, with a warning.

    Returns:
        :class:`Fit`.

    Warns:
        ConvergenceWarning: the solver stopped at ``max_steps``.
        IllConditionedWarning: the data do not determine the global parameters, or (with
            ``uv_std``) the motion of some targets along some coordinates.
        ModelWarning: the residuals say the model misses something: an rms far above
            the noise level (outliers, mis-tracks), or a peak in the residual spectrum
            at a frequency no fitted mode explains (a missed mode; the warning names the
            frequency).
        ResolutionWarning: a mode's damping is not resolved by the record (negative,
            or its 95 % interval includes 0).

    Differentiable: with ``init`` a :class:`Fit`, ``jax.grad`` of any scalar function of
    the result flows to ``uv`` and to the cameras (intrinsics, distortion, the prior's
    poses) through the solve, by the implicit function theorem at the optimum
    (``optimistix.ImplicitAdjoint``; it forms the dense Hessian, so keep such problems
    small). The robust option and the one-camera path are not differentiable.

    Reference: maximum-likelihood motion-model fit (GUIDE §3); Schur elimination: Triggs
    et al. 2000, "Bundle adjustment — a modern synthesis", Sec. 6.1; LM: Marquardt 1963;
    spatiotemporal offsets: Vo, Narasimhan & Sheikh, CVPR 2016.
    """
    robust_scale_px = check_robust(robust, robust_scale_px, "robust_scale_px", validation.is_traced(uv))
    cameras = validation.cameras("cameras", cameras, min_count=1)
    check_excitation(excitation)
    if uv_std is not None and noise_px is not None:
        raise InputError("give uv_std (each observation's uncertainty) or noise_px (one level for all), not both")
    if uv_std is not None and len(cameras) == 1:
        raise InputError("uv_std is for two or more cameras; one camera's 1-D tracks are signals: "
                         "Tracks.channels() and refine_signals")
    if len(cameras) == 1:
        return _refine_one_view(cameras[0], uv, fs, init, robust=robust, robust_scale_px=robust_scale_px,
                                time_offsets=time_offsets, drift=drift, intrinsics=intrinsics, noise_px=noise_px,
                                despike_tracks=despike_tracks, max_steps=max_steps, rtol=rtol, atol=atol,
                                excitation=excitation, response=response)
    if despike_tracks and not validation.is_traced(uv):
        uv = despike_with_warning(validation.array("uv", uv, ndim=4, last=2, allow_nan=True), "refine")
    if excitation != "free" and not validation.is_traced(uv):
        fit = _refine_cameras_ambient(cameras, uv, fs, init, prior=prior, robust=robust, time_offsets=time_offsets,
                                      intrinsics=intrinsics, noise_px=noise_px, excitation=excitation,
                                      response=response, max_steps=max_steps, weighted=uv_std is not None)
        if fit is not None:
            return fit
    cameras, uv, fs, layout, model = _prepare(cameras, uv, fs, init, prior, time_offsets, drift,
                                              noise_px=1.0 if noise_px is None else noise_px, intrinsics=intrinsics,
                                              uv_std=uv_std, directions=directions)
    if isinstance(init, Fit):
        params = params_from_fit(init, layout, model)
    else:
        params = _initial_params(cameras, uv, fs, init, layout, model)
    undetermined = None
    if model.whiten is not None and not validation.is_traced(uv):
        model, undetermined = _hold_undetermined(model, params)
    run = lambda p, m: run_core(p, m, max_steps, rtol, atol)  # noqa: E731
    sol = run(params, model)
    steps = sol.n_steps  # Fit.n_steps counts the steps of every solve below
    if robust is not None:  # a component not measured (NaN) adds nothing to the length
        length = lambda p: np.sqrt(np.nansum(model.unweighted(residuals_jit(model, p)) ** 2, axis=-1))  # noqa: E731
        sol, model, more = irls(run, sol, model, length, np.isfinite(uv).all(-1) / float(model.noise_px) ** 2,
                                robust, robust_scale_px, RAYLEIGH_MEDIAN)
        steps = steps + more
    if noise_px is None and (validation.is_traced(sol.rms) or float(sol.rms) > NOISE_FREE_PX):
        model = model.reweighted(sol.rms)
        sol = run(sol.params, model)
        steps = steps + sol.n_steps
    return _fit_with_health(sol, steps, model, layout, cameras, fs, noise_px=noise_px, max_steps=max_steps,
                            undetermined=undetermined, robust=robust is not None)


def _refine_cameras_ambient(cameras, uv, fs, init, *, prior, robust, time_offsets, intrinsics, noise_px, excitation,
                            response, max_steps, weighted):
    """The ambient branch of :func:`refine` (None: the record is a free decay, fit it as one)."""
    uv = validation.array("uv", uv, ndim=4, last=2, allow_nan=True)
    if uv.shape[0] != len(cameras):
        raise InputError(f"uv must have shape (C, T, P, 2) with C = {len(cameras)} cameras, got {tuple(uv.shape)}")
    fs = validation.positive("fs", fs)
    init = init_modes(init)
    uv = np.asarray(uv, float)
    if excitation == "auto":
        X = np.asarray(triangulate(cameras, uv, refine_steps=1))
        with np.errstate(invalid="ignore"):
            excitation = excitation_kind("auto", X - np.nanmean(X, axis=0), fs, init)
    if excitation == "free":
        return None
    if robust is not None or time_offsets or intrinsics or noise_px is not None or weighted:
        raise InputError("refine: robust=, time_offsets=, intrinsics=, noise_px= and uv_std= belong to the free-decay "
                         "fit; the "
                         "ambient fit (excitation='ambient') estimates the noise per camera and band and its standard "
                         "errors are robust already")
    free_cameras = not (isinstance(prior, str) and prior == "fixed")
    if free_cameras and not (prior is None or isinstance(prior, Prior)):
        raise InputError(f"prior must be a vgjax.Prior or 'fixed', got {prior!r}")
    fit = ambient.refine_cameras(cameras, uv, fs, init, prior=(prior or Prior()) if free_cameras else None,
                                 response=response)
    with np.errstate(invalid="ignore"):
        data = np.moveaxis(uv - np.nanmean(uv, axis=1, keepdims=True), 1, 0) / float(fit.noise)
    warn_health(fit, data, fs, rms=0.0, max_steps=max_steps, what="refine", stacklevel=5)
    return fit


_position_information = jax.jit(lambda model, params: model.position_information(params))


def _hold_undetermined(model: Cameras, params: Params):
    """The model with each target's coordinates that its observations do not determine
    (:func:`vgjax.triangulation.undetermined_coordinates` of
    :meth:`~vgjax.joint.observe.Cameras.position_information` at the start) held at their
    start: no unknown of the fit moves along a direction nothing constrains (it would trade
    against the camera poses). Returns ``(model, undetermined (P, 3))``."""
    und = undetermined_coordinates(_position_information(model, params))
    hold = np.where(und, np.asarray(params.local[:, 0, :]), np.nan)
    return eqx.tree_at(lambda m: m.hold, model, jnp.asarray(hold), is_leaf=lambda x: x is None), und


def _mark_undetermined(fit: Fit, und) -> Fit:
    """``fit`` with NaN mode shapes and drift, and inf ``X0_std``, in the coordinates
    ``und (P, 3)`` that the observations do not determine, with a warning."""
    shapes = np.where(und[None], np.nan, np.asarray(fit.modes.shapes))
    drift = np.where(und[:, None, :], np.nan, np.asarray(fit.drift))
    X0_std = np.where(und, np.inf, np.asarray(fit.X0_std))
    warnings.warn(undetermined_message("refine", und) + " and X0_std inf", IllConditionedWarning, stacklevel=3)
    return eqx.tree_at(lambda f: (f.modes.shapes, f.drift, f.X0_std), fit,
                       (jnp.asarray(shapes), jnp.asarray(drift), jnp.asarray(X0_std)))


def _fit_with_health(sol, steps, model, layout, cameras, fs, *, noise_px, max_steps, undetermined=None, **kw):
    """:func:`~vgjax.joint.solve.make_fit` of a cameras solve, its undetermined coordinates
    marked (:func:`_mark_undetermined`), then (outside ``jax.grad``)
    :func:`~vgjax.joint.stats.warn_health` on its pixel residuals: the fit's diagnostics and
    the health check from one evaluation of the residuals and of their spectrum."""
    traced = validation.is_traced(sol.cost)
    res = None if traced else fit_residuals(model, sol.params, layout)  # (T, C, P, 2) px
    spectrum = None if traced else residual_spectrum(res, fs)
    fit = make_fit(sol, steps, model, layout, cameras, fs, res=res, spectrum=spectrum)
    if undetermined is not None and undetermined.any():
        fit = _mark_undetermined(fit, undetermined)
    if not traced:
        rms = float(fit.rms_px)
        warn_health(fit, res, fs, rms=rms, noise=noise_px, noise_free=rms <= NOISE_FREE_PX, max_steps=max_steps,
                    spectrum=spectrum, **kw)
    return fit


def _refine_one_view(camera, uv, fs, init, *, robust, robust_scale_px, time_offsets, drift, intrinsics, noise_px,
                     despike_tracks, max_steps, rtol, atol, excitation, response) -> Fit:
    uv = validation.array("uv", uv, ndim=4, last=2, allow_nan=True)
    if uv.shape[0] != 1:
        raise InputError(f"uv must have shape (1, T, P, 2) for one camera, got {tuple(uv.shape)}")
    if time_offsets:
        raise InputError("time_offsets=True needs at least 2 cameras")
    if intrinsics:
        raise InputError("intrinsics=True needs at least 2 cameras (one view does not determine them)")
    if validation.is_traced(uv):
        raise InputError("the one-camera fit is not differentiable: use two or more cameras under jax.grad")
    if despike_tracks:
        uv = despike_with_warning(np.asarray(uv), "refine")
    y = np.asarray(camera.undistort_pixels(np.asarray(uv[0], float)))
    if isinstance(init, Fit) and init.layout.observation != "image":
        raise InputError("init: a Fit of another observation model; give its .modes")
    return fit_channels(y, fs, init, drift=drift, noise=noise_px, robust=robust, robust_scale=robust_scale_px,
                        max_steps=max_steps, rtol=rtol, atol=atol, shared_noise=True, observation="image",
                        cameras=[camera], units="px", what="refine", excitation=excitation, response=response)




# -- residuals, outliers, batches, bounds ------------------------------------------------
def residuals(fit: Fit, uv, fs: float):
    """Residuals ``observed - model`` of a fit (NaN where unobserved).

    Args:
        fit: a :class:`Fit`. uv: the observations it was fitted to (or new ones of the
            same layout): ``(C, T, P, 2)`` px for :func:`refine`, ``(T, ...)`` for
            :func:`refine_signals`. fs: sampling rate, Hz.

    Returns:
        ``(C, T, P, 2)`` px, or ``(T, ...)`` in the data's units for signals.
    """
    if not isinstance(fit, Fit):
        raise InputError(f"fit must be a vgjax.Fit (from refine), got {type(fit).__name__}")
    lay = fit.layout
    if lay.observation == "cameras":
        prior = None if lay.free_cameras else "fixed"
        cameras, uv, fs, layout, model = _prepare(fit.cameras, uv, fs, fit, prior, lay.time_offsets,
                                                  lay.drift_degree, intrinsics=lay.free_intrinsics)
    else:
        name = "uv" if lay.observation == "image" else "y"
        y = validation.array(name, uv, allow_nan=True)
        if lay.observation == "image":
            if y.ndim != 4 or y.shape[0] != 1:
                raise InputError(f"uv must have shape (1, T, P, 2) for a one-camera fit, got {tuple(y.shape)}")
            y = np.asarray(fit.cameras[0].undistort_pixels(np.asarray(y[0], float)))
        if tuple(y.shape[1:]) != lay.channel_shape:
            raise InputError(f"{name} must have channels {lay.channel_shape} as the fit, got {tuple(y.shape[1:])}")
        fs = validation.positive("fs", fs)
        model, _ = signals_model(np.asarray(y, float), fs, lay.drift_degree, 1.0, False)
        layout = lay
    if abs(model.duration - lay.duration) > 1e-9 * lay.duration:
        raise InputError(f"{np.shape(uv)[-3 if lay.observation == 'cameras' else 0]} samples at {fs:g} Hz span "
                         f"{model.duration:g} s, the fit's record {lay.duration:g} s")
    res = model.unweighted(residuals_jit(model, params_from_fit(fit, layout, model)))
    if lay.observation == "image":
        return res[None]
    return res if lay.observation == "cameras" else res.reshape(res.shape[0], *lay.channel_shape)


def outlier_report(fit: Fit, uv, fs: float, *, top: int = 10) -> dict:
    """Where a fit's residuals are largest: mis-tracked observations show up here.

    Returns:
        dict with ``largest``: the ``top`` observations by residual length, each
        ``{"camera", "frame", "target", "residual_px"}`` (for signals ``{"frame",
        "channel", "residual"}``, the channel as an index tuple); ``max_px`` and
        ``rms_px``: ``(C, P)`` largest and RMS residual length per camera and target
        (lists; per channel for signals: ``max`` and ``rms``); and ``robust_sigma_px``:
        1.4826 × the median absolute residual component (the noise level an outlier-free
        fit would show; per channel for signals, ``robust_sigma``).
    """
    r = residuals(fit, uv, fs)
    if fit.layout.observation == "signals":
        a = np.abs(r)
        flat = np.where(np.isfinite(a), a, -1.0).reshape(len(a), -1)
        order = np.argsort(flat.ravel())[::-1][: int(top)]
        largest = []
        for k in order:
            if flat.ravel()[k] < 0:
                break
            t, c = np.unravel_index(k, flat.shape)
            largest.append({"frame": int(t), "channel": [int(i) for i in np.unravel_index(c, r.shape[1:])],
                            "residual": float(flat.ravel()[k])})
        with np.errstate(invalid="ignore"):
            return {"largest": largest, "max": np.nanmax(a, axis=0).tolist(),
                    "rms": np.sqrt(np.nanmean(r**2, axis=0)).tolist(),
                    "robust_sigma": (1.4826 * np.nanmedian(a, axis=0)).tolist()}
    length = np.linalg.norm(r, axis=-1)  # (C, T, P)
    flat = np.where(np.isfinite(length), length, -1.0).ravel()
    order = np.argsort(flat)[::-1][: int(top)]
    largest = []
    for k in order:
        if flat[k] < 0:
            break
        c, t, p = np.unravel_index(k, length.shape)
        largest.append({"camera": int(c), "frame": int(t), "target": int(p), "residual_px": float(flat[k])})
    with np.errstate(invalid="ignore"):
        return {"largest": largest, "max_px": np.nanmax(length, axis=1).tolist(),
                "rms_px": np.sqrt(np.nanmean(length**2, axis=1)).tolist(),
                "robust_sigma_px": float(1.4826 * np.nanmedian(np.abs(r)))}


@few_blas_threads
def refine_batch(cameras: Sequence[Camera], uv, fs: float, init, *, prior: Prior | str | None = None,
                 time_offsets: bool = False, drift: int = 0, intrinsics: bool = False, noise_px: float | None = None,
                 despike_tracks: bool = True, max_steps: int = 100, rtol: float = 1e-10, atol: float = 1e-10,
                 batch_size: int = 1) -> Fit:
    """:func:`refine` over a batch of recordings of one layout, in one compiled call.

    Args:
        cameras: two or more calibrated cameras (the one-camera fit has no batch form).
        uv: ``(B, C, T, P, 2)``.
        init: a :class:`vgjax.Modes` whose arrays carry the batch axis, or a list of ``B``
            Modes with the same number of modes (e.g. one :func:`vgjax.two_stage` result
            per recording).
        batch_size: recordings vmapped together (default 1: one after another inside the
            one compiled call; ``None``: all at once). Vmapped solver loops run in lockstep
            until the slowest recording of the group converges: this pays on an
            accelerator; on a CPU one at a time has the higher throughput
            (``benchmarks/two_stage_vs_joint.py`` times both).

    The other arguments are those of :func:`refine` (no robust option here).

    Returns:
        :class:`Fit` whose arrays carry a leading batch axis ``B``.

    Warns: as :func:`refine`, per recording (the message names it).
    """
    cameras = validation.cameras("cameras", cameras, min_count=2)
    uv = validation.array("uv", uv, ndim=5, last=2, allow_nan=True)
    B = uv.shape[0]
    if despike_tracks:
        uv = np.stack([despike_with_warning(u, f"refine_batch: recording {b}") for b, u in enumerate(uv)])
    if isinstance(init, (list, tuple)):
        if len(init) != B:
            raise InputError(f"init must hold one Modes per recording ({B}), got {len(init)}")
        if not all(isinstance(m, Modes) for m in init):
            raise InputError("init must be a list of vgjax.Modes (from two_stage or identify)")
        n = {m.n_modes for m in init}
        if len(n) != 1:
            raise InputError(f"init: every Modes must have the same number of modes, got {sorted(n)}")
        init = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *[m.select(slice(None)) for m in init])
    if not isinstance(init, Modes) or np.ndim(init.frequency) != 2 or init.frequency.shape[0] != B:
        raise InputError(f"init must be a list of {B} Modes or a Modes with batch axis {B}")
    batch_size = B if batch_size is None else validation.positive("batch_size", batch_size, integer=True)
    starts, models = [], []
    for b in range(B):
        mb = jax.tree_util.tree_map(lambda a: a[b], init)
        cams, _, fs_, layout, model = _prepare(cameras, uv[b], fs, mb, prior, time_offsets, drift,
                                               noise_px=1.0 if noise_px is None else noise_px, intrinsics=intrinsics)
        starts.append(_initial_params(cams, uv[b], fs_, mb, layout, model))
        models.append(model)
    stack = lambda xs: jax.tree_util.tree_map(lambda *a: jnp.stack(a), *xs)  # noqa: E731
    run = lambda p, m: core_batch(p, m, *solver_settings(max_steps, rtol, atol), min(batch_size, B))  # noqa: E731
    model = stack(models)
    sol = run(stack(starts), model)
    steps = sol.n_steps
    if noise_px is None:  # as in refine: second solve weighted by each recording's rms
        rms = jnp.where(sol.rms > NOISE_FREE_PX, sol.rms, model.noise_px)
        model = jax.vmap(lambda m, r: m.reweighted(r))(model, rms)
        sol = run(sol.params, model)
        steps = steps + sol.n_steps
    fits = []
    for b in range(B):
        at = lambda a: a[b]  # noqa: E731
        sol_b, model_b = jax.tree_util.tree_map(at, sol), jax.tree_util.tree_map(at, model)
        fits.append(_fit_with_health(sol_b, steps[b], model_b, layout, cams, fs_, noise_px=noise_px,
                                     max_steps=max_steps, what=f"refine_batch: recording {b}"))
    return stack(fits)


@few_blas_threads
def crlb(cameras: Sequence[Camera], X0, modes, fs: float, duration: float, noise_px: float, *,
         prior: Prior | str | None = None, time_offsets: bool = False, intrinsics: bool = False, drift: int = 0,
         missing=None) -> dict:
    """Cramér–Rao bound of the joint model's parameters for one experiment design.

    The Fisher matrix is ``J^T J / noise_px^2`` of the residuals at the true parameters
    (plus the prior's information); its inverse, by the same Schur structure as the fit,
    gives the bound. Args as :func:`vgjax.simulate.experiment`; ``drift`` is the degree of
    the polynomial drift per target and axis that the fit would also estimate (its
    coefficients at 0); ``missing`` is an optional ``(C, T, P)`` boolean mask of
    unobserved samples. Differentiable in the cameras and ``X0`` (experiment design).

    Returns:
        dict of standard-deviation bounds: ``frequency`` (Hz), ``damping``, ``X0`` (mm),
        ``time_offsets`` (s) and ``intrinsics`` ``(C, 9)`` when estimated.
    """
    from vgjax.eigensystem import modal_arrays

    cameras = validation.cameras("cameras", cameras, min_count=2)
    X0 = validation.array("X0", X0, ndim=2, last=3)
    f, z, s = modal_arrays(modes, X0.shape[0])
    fs = validation.positive("fs", fs)
    noise_px = validation.positive("noise_px", noise_px)
    T = int(round(validation.positive("duration", duration) * fs))
    params, layout, cov_g, var_p = fisher_inverse(cameras, jnp.asarray(X0), jnp.asarray(f), jnp.asarray(z),
                                                   jnp.asarray(s), fs, T, noise_px, prior=prior,
                                                   time_offsets=time_offsets, intrinsics=intrinsics, drift=drift,
                                                   missing=missing)
    C = len(cameras)
    block = global_slices(params)
    f_std, z_std = modal_std(linear_poles(params.poles), cov_g[block["poles"], block["poles"]])
    xp = jnp if validation.is_traced(cov_g) else np
    var_p = var_p.reshape(params.local.shape)
    out = {"frequency": xp.asarray(f_std), "damping": xp.asarray(z_std), "X0": xp.sqrt(xp.asarray(var_p[:, 0, :]))}
    if layout.time_offsets:
        out["time_offsets"] = xp.concatenate([xp.zeros(1), xp.sqrt(xp.diag(xp.asarray(cov_g))[block["tau"]])])
    if layout.free_intrinsics:
        out["intrinsics"] = xp.sqrt(xp.diag(xp.asarray(cov_g))[block["intr"]]).reshape(C, 9)
    return out


def joint_problem(cameras: Sequence[Camera], uv, fs: float, init: Modes | Fit, *, prior: Prior | str | None = None,
                  time_offsets: bool = False, drift: int = 0, noise_px: float = 1.0):
    """The least-squares problem :func:`refine` solves, for running another solver on it.

    Args:
        cameras: ``C`` :class:`~vgjax.Camera` (the prior's centre).
        uv: ``(C, T, P, 2)`` tracks, px (NaN where unseen).
        fs: frame rate, Hz.
        init: starting :class:`~vgjax.Modes` (shapes ``(n, P, 3)`` mm) or a :class:`Fit` (all
            its parameters, as :func:`refine` starts from it).
        prior: as in :func:`refine`.
        time_offsets: as in :func:`refine`.
        drift: as in :func:`refine`.
        noise_px: as in :func:`refine` (the residuals are divided by it), px.

    Returns:
        ``(model, params0, layout)``: ``model.residuals(params)`` is the pytree of whitened
        residuals (observations ``(P, C, T, 2)``, then the cameras' prior rows), ``params0``
        the :class:`~vgjax.joint.motion.Params` :func:`refine` starts from (a Fit's own
        parameters; from Modes, ``X0`` from the triangulated tracks minus their modal
        motion), ``layout`` the :class:`Layout` that maps them to modes. Without the robust loss and the despiking that :func:`refine` adds.

    Reference: the joint model of GUIDE §2 (modal superposition projected by the cameras).
    """
    if len(validation.cameras("cameras", cameras, min_count=1)) < 2:
        raise InputError("joint_problem needs at least 2 cameras (refine fits one view's pixels as signals: "
                         "vgjax.refine_signals)")
    cameras, uv, fs, layout, model = _prepare(cameras, uv, fs, init, prior, time_offsets, drift, noise_px=noise_px)
    start = params_from_fit(init, layout, model) if isinstance(init, Fit) else \
        _initial_params(cameras, uv, fs, init_modes(init), layout, model)
    return model, start, layout


def fisher_inverse(cameras, X0, f, z, s, fs: float, T: int, noise_px: float, *, prior=None, time_offsets=False,
                    intrinsics=False, drift=0, missing=None):
    """The joint model at the true parameters of one design and the inverse of its Fisher
    matrix: ``(params, layout, cov_global, var_local)`` (:func:`vgjax.joint.stats.covariance`
    with the pixel weights ``1 / noise_px^2``, the prior's information included). Inputs
    validated; traceable in the cameras, ``X0`` and the modes (:func:`crlb` and
    :func:`vgjax.design.bound`)."""
    uv = np.ones((len(cameras), T, X0.shape[0], 2))  # values unused: the Jacobian at the truth does not depend on them
    if missing is not None:
        uv[np.asarray(missing, bool)] = np.nan
    params, layout, model = model_at_truth(cameras, uv, fs, X0, f, z, s, noise_px, prior=prior,
                                            time_offsets=time_offsets, intrinsics=intrinsics, drift=drift)
    cov_g, var_p, _ = covariance_jit(model, params)
    return params, layout, cov_g, var_p


def model_at_truth(cameras, uv, fs: float, X0, f, z, s, noise_px: float, *, prior=None, time_offsets=False,
                    intrinsics=False, drift=0):
    """The joint model of the observations ``uv (C, T, P, 2)`` with pixel weights
    ``1 / noise_px^2`` and its parameters at given values (``X0 (P, 3)`` mm; frequencies Hz,
    damping ratios, shapes ``(n, P, 3)`` mm; the cameras at the prior's centre, zero drift):
    ``(params, layout, model)``."""
    init = Modes(frequency=f, damping=z, shapes=s, emac=jnp.ones(f.shape[0]), mpc=jnp.ones(f.shape[0]))
    _, _, _, layout, model = _prepare(cameras, uv, fs, init, prior, time_offsets, drift, noise_px=noise_px,
                                      intrinsics=intrinsics)
    return pack_params(f, z, s, X0, layout.drift_degree, model.extra0()), layout, model
