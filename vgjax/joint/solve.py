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
                               statistics)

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
    scores: Array | None = None  # (T, dg) time_scores' per-sample scores (with scores=True)
    scores_S_inv: Array | None = None  # (dg, dg) their S^-1
    prior: Array | None = None  # (dg, dg) the priors' information


def _core(params0: Params, model, max_steps, rtol, atol, scores: bool = True) -> _Solution:
    """The solve and its statistics; with ``scores`` (outside ``jax.grad``) also the
    per-sample scores of the robust covariance, in the same program, and the statistics
    from the Gauss–Newton blocks the solve formed at its optimum (formed and compiled once)."""
    params, result, n_steps, blocks = solve(params0, model, max_steps, rtol, atol, return_blocks=True)
    return _Solution(params, result, n_steps, *statistics(model, params, scores=scores,
                                                          blocks=blocks if scores else None))


#: One program per data shape and ``scores``: the step budget and tolerances are traced.
core_jit = jax.jit(_core, static_argnames=("scores",))


def solver_settings(max_steps: int, rtol: float, atol: float):
    """``(max_steps, rtol, atol)`` as the arrays :func:`core_jit` and :func:`core_batch` take."""
    return jnp.asarray(int(max_steps)), jnp.asarray(float(rtol)), jnp.asarray(float(atol))


def run_core(params: Params, model, max_steps: int, rtol: float, atol: float) -> _Solution:
    """:func:`core_jit` with the scores only where they are used: outside ``jax.grad``
    (under it, :func:`make_fit` reports the model-based errors)."""
    traced = any(validation.is_traced(x) for x in jax.tree_util.tree_leaves((params, model)))
    return core_jit(params, model, *solver_settings(max_steps, rtol, atol), scores=not traced)


residuals_jit = jax.jit(lambda model, params: model.residuals(params)["obs"])


def core_batch(params, models, max_steps, rtol, atol, batch_size: int, scores: bool = True):
    """:func:`_core` over a leading batch axis: ``batch_size`` recordings at a time are
    vmapped (their solver loops run in lockstep), the groups run one after another."""
    return jax.lax.map(lambda a: _core(*a, max_steps, rtol, atol, scores), (params, models), batch_size=batch_size)


core_batch = jax.jit(core_batch, static_argnames=("batch_size", "scores"))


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


def _fit_arrays(params: Params, var_local, cov_model, cov_g, rms, model, n_modes: int, n_cameras: int,
                free: tuple[bool, bool, bool], channel_shape: tuple, robust: bool) -> dict:
    """The arrays :func:`make_fit` reports, in one program (eager, each operation would
    compile a program of its own on first use): poles → frequency (Hz) and damping with
    their model-based (``cov_model``) and, with ``robust``, robust (``cov_g``) standard
    errors, the offsets, shapes and drift with the offsets' errors, and for cameras their
    fitted poses and intrinsics and the errors of the free ones (``free``: poses, time
    offsets, intrinsics)."""
    block = global_slices(params)
    poles = linear_poles(params.poles)
    f, z = poles_to_modal(poles)
    pp = block["poles"]
    f_model, z_model = modal_std(poles, cov_model[pp, pp])
    nan = jnp.full(n_modes, jnp.nan)
    f_robust, z_robust = modal_std(poles, cov_g[pp, pp]) if robust else (nan, nan)
    offset, shapes, drift = split_coefficients(params.local, n_modes)
    offset_std = jnp.sqrt(var_local.reshape(params.local.shape)[:, 0, :])
    C = n_cameras
    diag_g = jnp.diagonal(cov_g)
    free_cameras, time_offsets, free_intrinsics = free
    zero = jnp.zeros(1)
    out = dict(f=f, z=z, f_model=f_model, z_model=z_model, f_robust=f_robust, z_robust=z_robust, nan=nan, drift=drift,
               # reported: the robust errors, never below the model-based ones (the Cramér–Rao bound at the estimate:
               # no estimator's spread is smaller; the sandwich's own sampling error can take it there on short records)
               f_std=jnp.maximum(f_robust, f_model) if robust else f_model,
               z_std=jnp.maximum(z_robust, z_model) if robust else z_model,
               pose_std=jnp.sqrt(diag_g[block["pose"]]).reshape(C, 6) if free_cameras else jnp.zeros((C, 6)),
               tau=jnp.concatenate([zero, params.extra["tau"]]) if time_offsets else jnp.zeros(C),
               tau_std=jnp.concatenate([zero, jnp.sqrt(diag_g[block["tau"]])]) if time_offsets else jnp.zeros(C),
               intr_std=jnp.sqrt(diag_g[block["intr"]]).reshape(C, 9) if free_intrinsics else jnp.zeros((C, 9)))
    if isinstance(model, Cameras):
        pose, _, K, dist = model.at(params.extra)
        out.update(cameras=[(K[i], dist[i], pose[i, :3], pose[i, 3:]) for i in range(C)], shapes=shapes,
                   offset=offset, offset_std=offset_std, noise=model.noise_px, rms=rms)
    else:
        cs = channel_shape
        out.update(shapes=shapes.reshape(n_modes, *cs), offset=offset.reshape(cs), offset_std=offset_std.reshape(cs),
                   noise=model.noise.reshape(cs), rms=rms.reshape(cs))
    return out


_fit_arrays_jit = jax.jit(_fit_arrays, static_argnames=("n_modes", "n_cameras", "free", "channel_shape", "robust"))


def make_fit(sol: _Solution, n_steps, model, layout: Layout, cameras, fs: float, *, res=None, spectrum=None) -> Fit:
    """The :class:`Fit` of a solve; ``n_steps`` summed over every solve that led to it.

    Outside ``jax.grad`` (``sol`` concrete) the globals' covariance is the robust sandwich
    (:func:`~vgjax.joint.stats.robust_covariance`) and the residuals are checked
    (:func:`~vgjax.joint.diagnostics.residual_diagnostics`); traced, the model-based one.
    ``res`` (time first: :func:`fit_residuals`) and their ``spectrum``
    (:func:`~vgjax.joint.diagnostics.residual_spectrum`), where the caller has them already."""
    params = sol.params
    traced = validation.is_traced(sol.cost)
    if traced:
        cov_g, bandwidth, diagnostics = sol.cov_global, np.nan, None
    else:
        if sol.scores is None:
            raise ValueError("make_fit: the solve was run without scores (scores=False)")
        cov_g, bandwidth = robust_covariance(sol.scores, sol.scores_S_inv, sol.prior,
                                             columns=global_slices(params)["poles"])
    a = _fit_arrays_jit(params, sol.var_local, sol.cov_global, cov_g, sol.rms, model, n_modes=layout.n_modes,
                        n_cameras=layout.n_cameras, channel_shape=tuple(layout.channel_shape), robust=not traced,
                        free=(layout.free_cameras, layout.time_offsets, layout.free_intrinsics))
    layout = replace(layout, standard_errors="model" if traced else "robust")
    if isinstance(model, Cameras):
        cameras = [Camera(K=K, dist=dist, rvec=rvec, tvec=tvec, image_size=c.image_size)
                   for (K, dist, rvec, tvec), c in zip(a["cameras"], cameras)]
    if not traced:
        res = fit_residuals(model, params, layout) if res is None else res
        diagnostics = residual_diagnostics(res, fs, np.asarray(a["f"]), np.asarray(a["z"]), bandwidth=bandwidth,
                                           spectrum=spectrum)
    modes = Modes(frequency=a["f"], damping=a["z"], shapes=a["shapes"], emac=a["nan"], mpc=a["nan"],
                  frequency_std=a["f_std"], damping_std=a["z_std"])
    return Fit(modes=modes, cameras=list(cameras), X0=a["offset"], X0_std=a["offset_std"], drift=a["drift"],
               time_offsets=a["tau"], time_offsets_std=a["tau_std"], pose_std=a["pose_std"],
               intrinsics_std=a["intr_std"], rms_px=a["rms"], noise=a["noise"], cost=sol.cost,
               condition_number=condition_number(sol.reduced_scaled), n_steps=n_steps, result=sol.result._value,
               model_std={"frequency": a["f_model"], "damping": a["z_model"]},
               robust_std={"frequency": a["f_robust"], "damping": a["z_robust"]}, diagnostics=diagnostics,
               layout=layout)


def fit_residuals(model, params, layout: Layout):
    """A concrete fit's residuals in the data's units, time first: ``(T, C, P, 2)`` px for
    :class:`~vgjax.joint.observe.Cameras`, ``(T, *channel_shape)`` for signals."""
    res = model.unweighted(residuals_jit(model, params))
    return np.moveaxis(res, 1, 0) if isinstance(model, Cameras) else res.reshape(res.shape[0], *layout.channel_shape)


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
