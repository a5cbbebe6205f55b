"""The solve shared by every observation model of the joint fit: the Schur-eliminated
Levenberg–Marquardt run and its statistics in one compiled call (:func:`core_jit`, batched
:func:`core_batch`), the start and result conversions between :class:`~vgjax.eigensystem.Modes`,
:class:`~vgjax.joint.motion.Params` and :class:`~vgjax.joint.fit.Fit` (model-based and
robust standard errors, residual diagnostics), and the IRLS weights of the robust losses.
Internal to :mod:`vgjax.joint`: its names carry no underscore because
:mod:`vgjax.joint.api`, :mod:`vgjax.joint.signals` and :mod:`vgjax.joint.bootstrap` build on
them, but they are not user API (``__all__`` is empty; the entry points are in those modules).
"""

from __future__ import annotations

from dataclasses import replace

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array

from vgjax import validation
from vgjax.camera import Camera
from vgjax.eigensystem import Modes
from vgjax.errors import InputError
from vgjax.joint.motion import Params, coefficients, log_poles, split_coefficients
from vgjax.joint.observe import Cameras, Signals, camera_params
from vgjax.joint.schur import global_slices, solve
from vgjax.joint.diagnostics import residual_diagnostics
from vgjax.joint.fit import Fit, Layout
from vgjax.joint.stats import (condition_number, linear_poles, modal_std, poles_to_modal, robust_covariance,
                               statistics, time_scores)

__all__: list[str] = []


class _Solution(eqx.Module):
    """One solve of the joint model and its statistics at the optimum."""

    params: Params
    result: optx.RESULTS
    n_steps: Array
    cost: Array
    rms: Array
    cov_global: Array  # (dg, dg) covariance of the global parameters
    var_local: Array  # (P, q k) variances of the local parameters
    reduced_scaled: Array  # (dg, dg) Jacobi-scaled reduced normal matrix (its condition number)


def _core(params0: Params, model, max_steps: int, rtol: float, atol: float) -> _Solution:
    params, result, n_steps = solve(params0, model, max_steps, rtol, atol)
    return _Solution(params, result, n_steps, *statistics(model, params))


core_jit = jax.jit(_core, static_argnames=("max_steps", "rtol", "atol"))


residuals_jit = jax.jit(lambda model, params: model.residuals(params)["obs"])


def core_batch(params, models, max_steps: int, rtol: float, atol: float, batch_size: int):
    """:func:`_core` over a leading batch axis: ``batch_size`` recordings at a time are
    vmapped (their solver loops run in lockstep), the groups run one after another."""
    return jax.lax.map(lambda a: _core(*a, max_steps, rtol, atol), (params, models), batch_size=batch_size)


core_batch = jax.jit(core_batch, static_argnames=("max_steps", "rtol", "atol", "batch_size"))


def init_modes(init, what: str = "init") -> Modes:
    if isinstance(init, Fit):
        init = init.modes
    if not isinstance(init, Modes):
        raise InputError(f"{what} must be a vgjax.Modes (from two_stage or identify) or a vgjax.Fit, "
                         f"got {type(init).__name__}")
    if init.n_modes == 0:
        raise InputError(f"{what} has no modes: nothing to refine")
    return init


def pack_params(frequency, damping, shapes, offset, drift_degree: int, extra: dict, drift=None) -> Params:
    """Parameters from modal values (Hz, ratio, ``(n, P, k)``), offsets ``(P, k)`` and
    optionally ``drift (P, d, k)``. Traceable (JAX in, JAX out)."""
    offset = jnp.asarray(offset)
    drift = jnp.zeros((offset.shape[0], drift_degree, offset.shape[1])) if drift is None else jnp.asarray(drift)
    return Params(poles=log_poles(frequency, damping), local=coefficients(offset, shapes, drift), extra=extra)


def params_from_fit(fit: Fit, layout: Layout, model) -> Params:
    """Start from an earlier :class:`Fit` of the same layout (all its parameters); no
    triangulation, so this path is traceable."""
    m = fit.modes
    if fit.drift.shape[-2] != layout.drift_degree:
        raise InputError(f"init: the Fit has drift degree {fit.drift.shape[-2]}, the fit was asked for "
                         f"{layout.drift_degree}")
    blocks = model.y.shape[1:] if isinstance(model, Signals) else None
    shapes = m.shapes if blocks is None else jnp.reshape(m.shapes, (m.n_modes, *blocks))
    offset = fit.X0 if blocks is None else jnp.reshape(fit.X0, blocks)
    if isinstance(model, Cameras) and not validation.is_traced(shapes):  # NaN: motion the fit held (undetermined)
        shapes, drift = jnp.nan_to_num(shapes), jnp.nan_to_num(fit.drift)
        fit = eqx.tree_at(lambda f: f.drift, fit, drift)
    extra = {}
    if isinstance(model, Cameras):
        pose, intr = camera_params(fit.cameras)
        extra = {"pose": pose, "tau": jnp.asarray(fit.time_offsets)[1:], "intr": intr}
        extra = {k: extra[k] for k in model.extra0()}
    return pack_params(m.frequency, m.damping, shapes, offset, layout.drift_degree, extra, fit.drift)


def start_poles(init: Modes):
    damping = np.clip(np.nan_to_num(np.asarray(init.damping, float)), 1e-5, 0.5)  # log decay rate: damping > 0
    return np.asarray(init.frequency, float), damping


_scores_jit = jax.jit(time_scores)


def make_fit(sol: _Solution, n_steps, model, layout: Layout, cameras, fs: float) -> Fit:
    """The :class:`Fit` of a solve; ``n_steps`` summed over every solve that led to it.

    Outside ``jax.grad`` (``sol`` concrete) the globals' covariance is the robust sandwich
    (:func:`~vgjax.joint.stats.robust_covariance`) and the residuals are checked
    (:func:`~vgjax.joint.diagnostics.residual_diagnostics`); traced, the model-based one."""
    params = sol.params
    n = layout.n_modes
    poles = linear_poles(params.poles)
    f, z = poles_to_modal(poles)
    block = global_slices(params)
    f_model, z_model = modal_std(poles, sol.cov_global[block["poles"], block["poles"]])
    traced = validation.is_traced(sol.cost)
    if traced:
        cov_g, bandwidth, diagnostics = sol.cov_global, jnp.nan, None
        f_robust, z_robust = jnp.full(n, jnp.nan), jnp.full(n, jnp.nan)
    else:
        e, S_inv, prior = _scores_jit(model, params)
        cov_g, bandwidth = robust_covariance(e, S_inv, prior, columns=block["poles"])
        cov_g = jnp.asarray(cov_g)
        f_robust, z_robust = modal_std(poles, cov_g[block["poles"], block["poles"]])
    layout = replace(layout, standard_errors="model" if traced else "robust")
    offset, shapes, drift = split_coefficients(params.local, n)
    var = sol.var_local.reshape(params.local.shape)
    offset_std = jnp.sqrt(var[:, 0, :])
    diag_g = jnp.diagonal(cov_g)
    C = layout.n_cameras
    tau = tau_std = jnp.zeros(C)
    pose_std, intr_std = jnp.zeros((C, 6)), jnp.zeros((C, 9))
    if isinstance(model, Cameras):
        if layout.free_cameras:
            pose_std = jnp.sqrt(diag_g[block["pose"]]).reshape(C, 6)
        if layout.time_offsets:
            tau = jnp.concatenate([jnp.zeros(1), params.extra["tau"]])
            tau_std = jnp.concatenate([jnp.zeros(1), jnp.sqrt(diag_g[block["tau"]])])
        if layout.free_intrinsics:
            intr_std = jnp.sqrt(diag_g[block["intr"]]).reshape(C, 9)
        pose, _, K, dist = model.at(params.extra)
        cameras = [Camera(K=K[i], dist=dist[i], rvec=pose[i, :3], tvec=pose[i, 3:], image_size=c.image_size)
                   for i, c in enumerate(cameras)]
        noise = model.noise_px
    else:
        cs = layout.channel_shape
        shapes, offset, offset_std = shapes.reshape(n, *cs), offset.reshape(cs), offset_std.reshape(cs)
        noise = model.noise.reshape(cs)
        sol = eqx.tree_at(lambda s: s.rms, sol, sol.rms.reshape(cs))
    if not traced:
        res = model.unweighted(residuals_jit(model, params))
        res = np.moveaxis(res, 1, 0) if isinstance(model, Cameras) else res.reshape(res.shape[0], *layout.channel_shape)
        diagnostics = residual_diagnostics(res, fs, np.asarray(f), np.asarray(z), bandwidth=bandwidth)
    # reported: the robust errors, never below the model-based ones (the Cramér–Rao bound at the estimate: no
    # estimator's spread is smaller; the sandwich's own sampling error can take it there on short records)
    f_std, z_std = (f_model, z_model) if traced else (jnp.maximum(f_robust, f_model), jnp.maximum(z_robust, z_model))
    modes = Modes(frequency=f, damping=z, shapes=shapes, emac=jnp.full(n, jnp.nan), mpc=jnp.full(n, jnp.nan),
                  frequency_std=f_std, damping_std=z_std)
    return Fit(modes=modes, cameras=list(cameras), X0=offset, X0_std=offset_std, drift=drift, time_offsets=tau,
               time_offsets_std=tau_std, pose_std=pose_std, intrinsics_std=intr_std, rms_px=sol.rms, noise=noise,
               cost=sol.cost, condition_number=condition_number(sol.reduced_scaled), n_steps=n_steps,
               result=jnp.asarray(sol.result._value), model_std={"frequency": f_model, "damping": z_model},
               robust_std={"frequency": f_robust, "damping": z_robust}, diagnostics=diagnostics, layout=layout)


def robust_weights(res_norm, kind: str, scale: float):
    """IRLS weights from residual lengths ``res_norm`` (any shape), per observation."""
    r = res_norm / scale
    if kind == "huber":
        return np.where(r <= 1.0, 1.0, 1.0 / np.maximum(r, 1e-12))
    if kind == "cauchy":
        return 1.0 / (1.0 + r**2)
    raise InputError(f"robust must be None, 'huber' or 'cauchy', got {kind!r}")


def irls(run, sol, model, lengths, base, loss: str, scale, median: float, rounds: int = 3):
    """Iteratively reweighted least squares for the robust losses (Huber 1981; Holland &
    Welsch 1977): ``rounds`` more solves, each weighted by ``base × w(length / scale)`` of the
    previous solve's residual ``lengths``. The one IRLS loop of every observation model.

    Args:
        run: ``run(params, model) -> solution`` (the compiled solve).
        sol: the unweighted solve to start from.
        model: its observation model (its ``weight`` is replaced).
        lengths: ``lengths(params) -> array``: residual lengths, ``base``'s shape, or without
            its last axis (one weight for all components of an observation).
        base: the weights without the loss (``1 / σ²`` where observed, 0 elsewhere).
        loss: ``"huber"`` or ``"cauchy"``.
        scale: the loss's scale in the units of ``lengths``; None: three robust standard
            deviations, ``3 × median(length) / median`` over the observed residuals.
        median: the median of the length of a standard Gaussian residual
            (:data:`RAYLEIGH_MEDIAN` for 2-D lengths, :data:`HALF_NORMAL_MEDIAN` for 1-D).

    Returns:
        ``(solution, model, steps)``: the last solve, its model, the solver steps taken.
    """
    base = np.asarray(base, float)
    steps = 0
    for _ in range(rounds):
        length = np.asarray(lengths(sol.params))
        per_observation = length.ndim < base.ndim
        seen = (base > 0).any(-1) if per_observation else base > 0
        s = scale or 3.0 * np.median(length[seen & np.isfinite(length)]) / median
        w = np.nan_to_num(robust_weights(length, loss, s))
        w = np.broadcast_to(w[..., None] if per_observation else w, base.shape)
        model = eqx.tree_at(lambda m: m.weight, model, jnp.asarray(w * base))
        sol = run(sol.params, model)
        steps = steps + sol.n_steps
    return sol, model, steps


#: Median of the length of a 2-D standard Gaussian vector (Rayleigh median, sqrt(2 ln 2)).
RAYLEIGH_MEDIAN = float(np.sqrt(2 * np.log(2)))


#: Median of |x| for a standard Gaussian x.
HALF_NORMAL_MEDIAN = 0.6744897501960817


def check_robust(robust, robust_scale, name, traced):
    if robust is None:
        return robust_scale
    robust_weights(np.zeros(1), robust, 1.0)  # validate the name before any work
    if robust_scale is not None:
        robust_scale = validation.positive(name, robust_scale)
    if traced:
        raise InputError("robust reweighting is not differentiable: use robust=None under jax.grad")
    return robust_scale
