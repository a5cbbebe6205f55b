"""Schur-eliminated Levenberg–Marquardt for models whose residual blocks each depend on
one local block of parameters plus the globals (bundle-adjustment structure).

The parameters are a :class:`vgjax.joint.motion.Params`: the poles and the observation
model's own global parameters (``extra``) form the global vector, the poles first, then
``extra`` by sorted name; ``local (P, q, k)`` holds one block per target, point or channel
group. No residual couples two blocks, so the Gauss–Newton matrix is block-arrow:

    ``N = [[U, W], [W^T, V]]``, ``U = blockdiag(U_p)``,

and each block is eliminated by a Schur complement (Triggs et al. 2000, "Bundle
adjustment — a modern synthesis", Sec. 6.1); only the small reduced system in the globals
is solved densely. The block factorisations are plain XLA loops (:mod:`vgjax.linalg`):
batched LAPACK kernels deadlock XLA's CPU thread pool when two run at once.

An observation model supplies its normal blocks (:meth:`Observation.normal_blocks`); the
default, :func:`normal_blocks_autodiff`, forms them from forward-mode Jacobians of one
block's residuals at a time, so a new model needs no derivative code.
"""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array, PyTree, Scalar

from vgjax import linalg
from vgjax.joint.motion import Params

__all__ = ["SchurDescent", "solve", "normal_blocks_autodiff", "time_scores_autodiff", "block_jacobian", "global_vector",
           "global_slices", "schur_solve", "prior_information"]


def global_slices(params: Params) -> dict[str, slice]:
    """Where ``poles`` and each entry of ``extra`` sit in the flat global vector."""
    out, start = {}, 0
    for key, value in [("poles", params.poles)] + [(k, params.extra[k]) for k in sorted(params.extra)]:
        out[key] = slice(start, start + int(np.prod(np.shape(value))))
        start = out[key].stop
    return out


def global_vector(params: Params):
    """The globals as one vector ``(dg,)``: poles first, then ``extra`` by sorted name."""
    return jnp.concatenate([params.poles.reshape(-1)] + [params.extra[k].reshape(-1) for k in sorted(params.extra)])


def with_globals(params: Params, flat) -> Params:
    """``params`` with its globals replaced by the flat vector ``flat (dg,)``."""
    sl = global_slices(params)
    extra = {k: flat[sl[k]].reshape(np.shape(v)) for k, v in params.extra.items()}
    return Params(poles=flat[sl["poles"]].reshape(params.poles.shape), local=params.local, extra=extra)


def normal_blocks_autodiff(model, params: Params):
    """Gauss–Newton blocks of any observation model from its block residuals.

    Returns ``(U (P, dp, dp), W (P, dp, dg), V (dg, dg), bp (P, dp), bg (dg,))`` with
    ``dp = q k`` and ``b = J^T r`` for the residuals ``r`` of ``model.residuals`` (prior
    terms included): one block's Jacobian ``(m, dp + dg)`` at a time (``lax.map``), so the
    memory grows with one block's residuals, never with residuals × parameters.
    """
    q, k = params.local.shape[1:]

    def block(args):
        res, J = block_jacobian(model, params, *args)
        res, J = res.reshape(-1), J.reshape(-1, J.shape[-1])
        Jl, Jg = J[:, :q * k], J[:, q * k:]
        return Jl.T @ Jl, Jl.T @ Jg, Jg.T @ Jg, Jl.T @ res, Jg.T @ res

    U, W, Vp, bp, bgp = jax.lax.map(block, (params.local, model.block_data()))
    V, bg = add_priors(model, params, jnp.sum(Vp, axis=0), jnp.sum(bgp, axis=0))
    return U, W, V, bp, bg


def time_scores_autodiff(model, params: Params, UiW, d):
    """Each sample time's efficient score ``(T, dg)`` of any observation model:
    ``e_t = d * sum_p J_gpt^T r_pt - sum_p (J_lpt^T r_pt)^T UiW_p`` with ``UiW (P, dp, dg)``
    the Schur reduction's ``U_p^-1 W_p`` and ``d (dg,)`` the globals' scale (as
    :func:`vgjax.joint.stats.time_scores` uses them), from one block's Jacobian at a time
    (:func:`block_jacobian`)."""
    dp = params.local.shape[1] * params.local.shape[2]
    T = model.t.shape[0]

    def one_block(acc, args):
        local_p, data_p, UiW_p = args
        res, J = block_jacobian(model, params, local_p, data_p)
        g = jnp.einsum("tci,tc->ti", J.reshape(T, -1, J.shape[-1]), res.reshape(T, -1))  # (T, dp + dg)
        return acc + g[:, dp:] * d - g[:, :dp] @ UiW_p, None

    return jax.lax.scan(one_block, jnp.zeros((T, UiW.shape[-1])), (params.local, model.block_data(), UiW))[0]


def block_jacobian(model, params: Params, local_p, data_p):
    """One block's weighted residuals and their Jacobian, time first.

    Returns ``(res (T, ...), J (T, ..., q k + dg))``: the residuals of
    :meth:`~vgjax.joint.observe.Observation.block_residual` with the model's time axis moved
    to the front, and their derivatives with respect to the block's coefficients (flat,
    ``(q, k)`` row-major) and then the globals (:func:`global_vector`)."""
    g0 = global_vector(params)
    q, k = params.local.shape[1:]

    def r(x):
        p = with_globals(params, x[q * k:])
        out = model.block_residual(x[:q * k].reshape(q, k), p.poles, p.extra, data_p)
        return jnp.moveaxis(out, model.time_axis, 0)

    x = jnp.concatenate([local_p.reshape(-1), g0])
    return r(x), jax.jacfwd(r)(x)


def add_priors(model, params: Params, V, bg):
    """``V`` and ``bg`` with the Gaussian priors' terms: residuals ``(y - centre) s`` on an
    ``extra`` entry have the Jacobian ``diag(s)``."""
    sl = global_slices(params)
    for key, centre, sqrt_info in model.prior_terms():
        s = jnp.broadcast_to(sqrt_info, np.shape(centre)).reshape(-1)
        V = V.at[sl[key], sl[key]].add(jnp.diag(s**2))
        bg = bg.at[sl[key]].add(s * ((params.extra[key] - centre).reshape(-1) * s))
    return V, bg


def prior_information(model, params: Params):
    """``(dg, dg)`` the Gaussian priors' information ``diag(1/sigma^2)`` on the globals."""
    sl = global_slices(params)
    dg = max(v.stop for v in sl.values())
    P = jnp.zeros((dg, dg))
    for key, centre, sqrt_info in model.prior_terms():
        s = jnp.broadcast_to(sqrt_info, np.shape(centre)).reshape(-1)
        P = P.at[sl[key], sl[key]].add(jnp.diag(s**2))
    return P


def schur_solve(U, W, V, bp, bg, lam):
    """Solve ``(N + lam diag(N)) x = b`` for the block-arrow normal matrix by eliminating
    the blocks ``U``; returns ``(xp, xg, cho, UiW, S, Uib, rhs)``: the solution, the
    blocks' Cholesky factors, ``U^-1 W``, the reduced matrix ``S`` of the global unknowns,
    ``U^-1 bp`` and the reduced right side."""
    dU = jnp.diagonal(U, axis1=1, axis2=2)
    Ud = U + (lam * dU + 1e-12 * (1.0 + dU))[:, :, None] * jnp.eye(U.shape[1])
    dV = jnp.diagonal(V)
    Vd = V + jnp.diag(lam * dV + 1e-12 * (1.0 + dV))
    cho = linalg.cholesky(Ud)
    UiWb = linalg.cho_solve(cho, jnp.concatenate([W, bp[..., None]], axis=-1))
    UiW, Uib = UiWb[..., :-1], UiWb[..., -1]  # (P, dp, dg), (P, dp)
    S = Vd - jnp.einsum("pij,pik->jk", W, UiW)
    rhs = bg - jnp.einsum("pij,pi->j", W, Uib)
    xg = linalg.cho_solve(linalg.cholesky(S), rhs)
    xp = Uib - jnp.einsum("pij,j->pi", UiW, xg)
    return xp, xg, cho, UiW, S, Uib, rhs


#: Traced once per argument types: the descent's query and step and the statistics, in one
#: program, share its trace (``lam`` as an array of the blocks' type in all of them).
schur_solve = jax.jit(schur_solve)


def _schur_solve_given(UiW, S, Uib, rhs, xg_fixed):
    """The minimiser of the same quadratic model with the first ``k = xg_fixed.size``
    global unknowns held at ``xg_fixed``: ``S_rr x_r = rhs_r - S_rk xg_fixed``."""
    k = xg_fixed.size
    if k == S.shape[0]:
        xg = xg_fixed
    else:
        L = linalg.cholesky(S[k:, k:])
        xg = jnp.concatenate([xg_fixed, linalg.cho_solve(L, rhs[k:] - S[k:, :k] @ xg_fixed)])
    return Uib - jnp.einsum("pij,j->pi", UiW, xg), xg


def pole_step_limits(n_modes: int, duration: float):
    """Largest pole step ``(n, 2)`` (in log decay rate and damped frequency, rad/s) over
    which the modal model stays close to linear over a record of ``duration`` s: the
    damped frequency moves by at most a quarter cycle over the record
    (``|d omega_d| T <= pi/2``) and the decay rate by at most a factor e."""
    return jnp.stack([jnp.ones(n_modes), jnp.full(n_modes, jnp.pi / 2 / duration)], axis=1)


#: Marquardt damping ``lam`` at optimistix's initial trust-region size 1: close to a plain
#: Gauss-Newton step; rejected steps raise it (lam = _LAM0 / step size).
_LAM0 = 1e-9
#: Converged when the full Gauss-Newton step would lower the cost by less than this
#: fraction of the cost per residual (the step is then ~1e-4 standard errors long).
_GN_DECREASE_TOL = 1e-8


class _SchurState(eqx.Module):
    blocks: tuple
    params: Params
    at_floor: Array


class SchurDescent(optx.AbstractDescent):
    """Levenberg–Marquardt descent with Marquardt scaling, solved by Schur complement.

    At each accepted point the Gauss–Newton blocks come from ``model.normal_blocks``; a
    step of trust-region size ``s`` solves ``(J^T J + lam diag(J^T J)) dy = -J^T r`` with
    ``lam = 1e-9 / s`` by eliminating every local block. Where a pole would move further
    than the modal model stays near-linear (:func:`pole_step_limits`), that pole's step is
    clipped to the limit and the other unknowns are solved again given the clipped poles.
    Each accepted point also records whether the full Gauss–Newton step would lower the
    cost by less than 1e-8 of the cost per residual: the solver stops there (besides
    optimistix's Cauchy test) instead of trying steps below the rounding level of the cost.
    Plugs into optimistix's ``AbstractGaussNewton`` in place of ``DampedNewtonDescent``.
    """

    model: eqx.Module

    def init(self, y, f_info_struct):
        blocks = jax.eval_shape(_normal_blocks, self.model, y)
        return _SchurState(jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype), blocks), y,
                           jnp.array(False))

    def query(self, y, f_info, state):
        blocks = _normal_blocks(self.model, y)
        U, W, V, bp, bg = blocks
        xp, xg, *_ = schur_solve(U, W, V, bp, bg, jnp.zeros((), V.dtype))
        gn_decrease = 0.5 * (jnp.sum(bp * xp) + jnp.dot(bg, xg))  # 0.5 b^T N^{-1} b
        residual = jax.tree_util.tree_leaves(f_info.residual)
        cost = 0.5 * sum(jnp.sum(r**2) for r in residual)
        n_res = sum(r.size for r in residual)
        return _SchurState(blocks, y, gn_decrease <= _GN_DECREASE_TOL * cost / n_res)

    def step(self, step_size: Scalar, state: _SchurState):
        U, W, V, bp, bg = state.blocks
        pred = step_size > jnp.finfo(step_size.dtype).eps
        lam = jnp.where(pred, _LAM0 / jnp.where(pred, step_size, 1.0), 1e12)
        xp, xg, _, UiW, S, Uib, rhs = schur_solve(U, W, V, bp, bg, lam)
        # b = J^T r with J = dr/dy, so the (damped) Gauss-Newton step is dy = -N^{-1} b
        n = state.params.poles.shape[0]
        limit = pole_step_limits(n, self.model.duration).reshape(-1)
        xp_c, xg_c = _schur_solve_given(UiW, S, Uib, rhs, jnp.clip(xg[:2 * n], -limit, limit))
        bounded = jnp.any(jnp.abs(xg[:2 * n]) > limit)
        xp = jnp.where(bounded, xp_c, xp)
        xg = jnp.where(bounded, xg_c, xg)
        step = with_globals(state.params, -xg)
        return eqx.tree_at(lambda p: p.local, step, -xp.reshape(state.params.local.shape)), optx.RESULTS.successful


#: ``model.normal_blocks(params)`` as a function of its own inside the solve's program: JAX
#: keeps a jitted function's trace per argument types, so the descent's ``init`` (which needs
#: only the blocks' shapes) and its ``query`` trace the model's Jacobian products once
#: between them instead of twice (the same program: XLA inlines the call).
_normal_blocks = jax.jit(lambda model, params: model.normal_blocks(params))


class _SchurLM(optx.AbstractGaussNewton):
    rtol: float | Array
    atol: float | Array
    norm: Callable[[PyTree], Scalar]
    descent: SchurDescent
    search: optx.ClassicalTrustRegion
    verbose: Callable[..., None]
    max_steps: Array  # the step budget: a traced value, so that a new budget is no new program

    def terminate(self, fn, y, args, options, state, tags):
        """optimistix's Cauchy test, or the Gauss–Newton decrease below tolerance at ``y``;
        or out of steps (optimistix's ``nonlinear_max_steps_reached``)."""
        converged = state.terminate | state.descent_state.at_floor
        out_of_steps = state.num_steps >= self.max_steps
        result = optx.RESULTS.where(converged | ~out_of_steps, state.result, optx.RESULTS.nonlinear_max_steps_reached)
        return converged | out_of_steps, result


def solve(params0: Params, model, max_steps, rtol, atol, return_blocks: bool = False):
    """Minimise ``model.residuals`` from ``params0``: ``(params, result, n_steps)``, and with
    ``return_blocks`` the Gauss–Newton blocks ``model.normal_blocks(params)`` at the
    returned point (the descent forms them at every accepted point; no tangents).

    The descent's copy of the model carries no tangents: derivatives with respect to the
    observations and calibration flow through ``args`` by the implicit function theorem
    (``optimistix.ImplicitAdjoint``). ``max_steps``, ``rtol`` and ``atol`` may be traced:
    the step budget is kept by the solver's own termination test, not by a static loop bound."""
    solver = _SchurLM(rtol=rtol, atol=atol, norm=optx.max_norm, descent=SchurDescent(jax.lax.stop_gradient(model)),
                      search=optx.ClassicalTrustRegion(), verbose=lambda **kw: None, max_steps=jnp.asarray(max_steps))
    sol = optx.least_squares(lambda y, m: m.residuals(y), solver, jax.lax.stop_gradient(params0), args=model,
                             max_steps=None, throw=False, adjoint=optx.ImplicitAdjoint())
    out = sol.value, sol.result, sol.stats["num_steps"]
    return (*out, sol.state.descent_state.blocks) if return_blocks else out
