"""A moving-block bootstrap of a signals fit: the check on its robust standard errors.

Residuals that are not white carry their correlation in time; resampling them in blocks
of consecutive samples (the same blocks for every channel, so that correlation between
channels is kept too) and adding them to the fitted free decay gives records that share
the data's noise structure. Refitting each from the fit's optimum gives the spread of the
estimates (Künsch 1989, Ann. Statist. 17(3); for regression residuals, Lahiri 2003,
*Resampling Methods for Dependent Data*, Ch. 2–3).
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from vgjax.errors import InputError
from vgjax.joint.fit import Fit
from vgjax.joint.stats import linear_poles, poles_to_modal
from vgjax.linalg import few_blas_threads

__all__ = ["block_bootstrap"]


@few_blas_threads
def block_bootstrap(fit: Fit, y, fs: float, *, n_resamples: int = 200, block_length: int | None = None,
                    seed: int = 0, max_steps: int = 50, batch_size: int = 8) -> dict:
    """Standard errors of a free-decay signals fit by the moving-block bootstrap.

    Args:
        fit: a :class:`vgjax.Fit` of :func:`vgjax.refine_signals` (free decay).
        y: ``(T, ...)`` the data it was fitted to. fs: Hz.
        n_resamples: bootstrap records. block_length: samples per block (default
            ``max(T^(1/3), 2 x`` the fit's HAC bandwidth``)``: long enough for the
            residuals' correlation). seed: random seed.
        max_steps: solver steps per refit (each starts at the fit's optimum).
        batch_size: refits vmapped together.

    Returns:
        dict: ``frequency`` and ``damping`` ``(n,)`` standard deviations over the resamples,
        ``block_length``, ``n_resamples``, and ``converged`` (how many refits converged; the
        statistics use those).

    Reference: Künsch 1989; Lahiri 2003.
    """
    from vgjax.joint.signals import signals_model
    from vgjax.joint.solve import core_batch, params_from_fit, residuals_jit, solver_settings

    if not isinstance(fit, Fit) or fit.layout.observation != "signals" or fit.layout.excitation != "free":
        raise InputError("block_bootstrap takes a free-decay Fit of vgjax.refine_signals")
    y = np.asarray(y, float)
    y = y[:, None] if y.ndim == 1 else y
    T = y.shape[0]
    if tuple(y.shape[1:]) != fit.layout.channel_shape:
        raise InputError(f"y must have channels {fit.layout.channel_shape} as the fit, got {tuple(y.shape[1:])}")
    model, seen = signals_model(y, fs, fit.layout.drift_degree, np.asarray(fit.noise), False)
    params = params_from_fit(fit, fit.layout, model)
    res = model.unweighted(residuals_jit(model, params))  # (T, P, k), NaN where missing
    fitted = np.asarray(model.y) - np.nan_to_num(res)
    bandwidth = float(fit.diagnostics.bandwidth) if fit.diagnostics is not None else 1.0
    L = int(block_length) if block_length is not None else max(math.ceil(T ** (1 / 3)),
                                                                 math.ceil(2 * np.nan_to_num(bandwidth, nan=1.0)))
    L = min(max(L, 1), T)
    rng = np.random.default_rng(seed)
    n_blocks = math.ceil(T / L)
    e = np.nan_to_num(res)
    samples = []
    for _ in range(int(n_resamples)):
        starts = rng.integers(0, T - L + 1, n_blocks)
        idx = (starts[:, None] + np.arange(L)[None]).reshape(-1)[:T]
        samples.append(np.where(seen, fitted + e[idx], 0.0))
    models = jax.tree_util.tree_map(lambda *a: jnp.stack(a),
                                    *[eqx.tree_at(lambda m: m.y, model, jnp.asarray(s)) for s in samples])
    starts = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (len(samples), *jnp.shape(a))), params)
    sol = core_batch(starts, models, *solver_settings(max_steps, 1e-10, 1e-10), min(int(batch_size), len(samples)),
                     scores=False)
    f, z = jax.vmap(lambda p: poles_to_modal(linear_poles(p)))(sol.params.poles)
    ok = np.asarray(sol.result._value) == 0
    f, z = np.asarray(f)[ok], np.asarray(z)[ok]
    return {"frequency": f.std(axis=0, ddof=1), "damping": z.std(axis=0, ddof=1), "block_length": L,
            "n_resamples": int(n_resamples), "converged": int(ok.sum())}
