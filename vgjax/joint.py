"""Joint refinement: the modal motion model fitted directly to the 2D observations.

Every target moves as ``X_p(t) = X0_p + sum_r Re(psi_pr exp(lambda_r t)) [+ drift_p(t)]``
and camera ``c`` sees ``uv_cp(t) = project_c(X_p(t + tau_c))``. Minimising the squared
reprojection residuals over camera poses, time offsets, poles, ``X0`` and ``psi`` is the
maximum-likelihood estimator under Gaussian pixel noise.

Parametrisation (real numbers): per mode the log decay rate ``log(sigma_r)``
(``sigma = zeta omega``, 1/s: a free decay decays) and the damped circular frequency
``omega_d`` (rad/s); per
target ``X0`` (mm), ``Re psi`` and ``Im psi`` (mm) and optional drift coefficients (mm);
per camera the rotation vector and translation, and for cameras 1.. a time offset (s).

Gauge: poses and ``X0`` are defined only up to a similarity, so the camera extrinsics
carry a Gaussian prior centred on the calibration (``Prior``: 1e-3 rad and 1 mm by
default), or are held fixed (``prior="fixed"``).

Solver: optimistix's Gauss–Newton machinery (``AbstractGaussNewton`` with its classical
trust region) with a custom descent, :class:`SchurDescent`: no residual couples two
targets, so each target's block is eliminated by a Schur complement (Triggs et al. 2000,
"Bundle adjustment — a modern synthesis", Sec. 6.1) and only the small system in the
global parameters (poses, time offsets, poles) is solved densely. The per-target
Jacobian blocks are formed one target at a time (``lax.map``), so memory grows with
``C T`` for one target, never with residuals × parameters. The block factorisations are
plain XLA loops (:mod:`vgjax._linalg`), not LAPACK calls: batched LAPACK kernels deadlock
XLA's CPU thread pool when two run at once.

Standard errors are computed in the decay rate itself, not its logarithm: the Fisher
information about ``sigma`` stays finite as ``sigma -> 0``, whereas the information about
``log sigma`` vanishes there, and a delta-method error from it shrank with the estimate
(a 2 s record gave ``zeta = 8e-14 ± 8e-8`` against a bound of 0.09). A record too short to
resolve a light damping now gives an estimate near 0 with the bound's error bar.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array, Float, PyTree, Scalar

from vgjax import _checks, _linalg
from vgjax.camera import Camera, project_points
from vgjax.eigensystem import Modes
from vgjax.errors import ConvergenceWarning, IllConditionedWarning, InputError, ModelWarning, ResolutionWarning
from vgjax.pipeline import despike_with_warning
from vgjax.triangulation import triangulate

__all__ = ["Prior", "Fit", "refine", "refine_batch", "crlb", "residuals", "outlier_report", "unexplained_peaks",
           "SchurDescent", "ILL_CONDITIONED", "MISFIT_RATIO", "UNEXPLAINED_PEAK_RATIO"]


@dataclass(frozen=True)
class Prior:
    """Gaussian prior on the camera extrinsics around their calibrated values (the gauge).

    Attributes:
        rotation_rad: standard deviation of each rotation-vector component, rad.
        translation_mm: standard deviation of each translation component, mm.
        focal_px, principal_px, distortion: with ``refine(..., intrinsics=True)``, the
            standard deviations of fx and fy (px), of cx and cy (px) and of each of
            k1, k2, p1, p2, k3 around their calibrated values (typical of a chessboard
            calibration; the skew stays fixed).
    """

    rotation_rad: float = 1e-3
    translation_mm: float = 1.0
    focal_px: float = 2.0
    principal_px: float = 2.0
    distortion: float = 0.01

    def sqrt_info(self):
        """``1/sigma`` of the pose ``(6,)`` and of the intrinsics ``(9,)`` (fx fy cx cy k1 k2 p1 p2 k3)."""
        for name in ("rotation_rad", "translation_mm", "focal_px", "principal_px", "distortion"):
            _checks.positive(f"prior.{name}", getattr(self, name))
        pose = np.r_[np.full(3, 1 / self.rotation_rad), np.full(3, 1 / self.translation_mm)]
        intr = np.r_[np.full(2, 1 / self.focal_px), np.full(2, 1 / self.principal_px), np.full(5, 1 / self.distortion)]
        return pose, intr


# -- the model ---------------------------------------------------------------------------
class _Data(eqx.Module):
    """Observations and fixed quantities of one recording."""

    uv: Float[Array, "C T P 2"]  # NaN replaced by 0
    weight: Float[Array, "C T P"]  # 1 where observed (times robust weights), 0 where missing
    t: Float[Array, "T"]  # frame times, s
    K: Float[Array, "C 3 3"]
    dist: Float[Array, "C 5"]
    pose0: Float[Array, "C 6"]
    prior_sqrt_info: Float[Array, "6"]  # 1/sigma of the pose prior (0: no prior)
    intr0: Float[Array, "C 9"]  # fx fy cx cy k1 k2 p1 p2 k3 from the calibration
    intr_sqrt_info: Float[Array, "9"]  # 1/sigma of the intrinsics prior
    noise_px: Float[Array, ""]  # pixel noise std the weights assume (weight = 1/noise_px^2 where observed)


@dataclass(frozen=True)
class _Layout:
    """Static description of the parameter vector."""

    n_modes: int
    n_cameras: int
    drift_degree: int
    time_offsets: bool
    free_cameras: bool
    duration: float
    free_intrinsics: bool = False

    @property
    def global_shapes(self) -> dict[str, tuple[int, ...]]:
        """Global parameter groups in their order in the flat global vector."""
        shapes = {"poles": (self.n_modes, 2)}  # (log sigma, omega_d) per mode, sigma in 1/s, rad/s
        if self.free_cameras:
            shapes["pose"] = (self.n_cameras, 6)  # rvec, tvec per camera
        if self.time_offsets:
            shapes["tau"] = (self.n_cameras - 1,)  # cameras 1.. (camera 0 is the reference)
        if self.free_intrinsics:
            shapes["intr"] = (self.n_cameras, 9)  # fx fy cx cy k1 k2 p1 p2 k3 per camera
        return shapes

    @property
    def global_slices(self) -> dict[str, slice]:
        """Where each global group sits in the flat global vector."""
        out, start = {}, 0
        for k, shape in self.global_shapes.items():
            size = int(np.prod(shape))
            out[k] = slice(start, start + size)
            start += size
        return out

    @property
    def global_size(self) -> int:
        return max(s.stop for s in self.global_slices.values())

    def split_global(self, flat) -> dict:
        """Flat global vector → ``{"poles": (n, 2), "pose": (C, 6), "tau": (C-1,)}``."""
        return {k: flat[sl].reshape(self.global_shapes[k]) for k, sl in self.global_slices.items()}


def _basis(poles, t, drift_degree: int, duration: float):
    """Time basis of the motion model at times ``t (...,)``: ``(..., 1 + 2n + d)``."""
    sigma = jnp.exp(poles[:, 0])
    wd = poles[:, 1]
    env = jnp.exp(-sigma * t[..., None])
    cols = [jnp.ones(t.shape + (1,)), env * jnp.cos(wd * t[..., None]), -env * jnp.sin(wd * t[..., None])]
    if drift_degree:
        s = (t / duration)[..., None]
        cols.append(s ** jnp.arange(1, drift_degree + 1))
    return jnp.concatenate(cols, axis=-1)


def _target_coeffs(theta_p, layout: _Layout):
    """Per-target parameters ``(d_p,)`` → coefficient matrix ``(1 + 2n + d, 3)`` of the basis."""
    n, d = layout.n_modes, layout.drift_degree
    X0 = theta_p[:3][None]
    re = theta_p[3:3 + 3 * n].reshape(n, 3)
    im = theta_p[3 + 3 * n:3 + 6 * n].reshape(n, 3)
    parts = [X0, re, im]
    if d:
        parts.append(theta_p[3 + 6 * n:].reshape(d, 3))
    return jnp.concatenate(parts, axis=0)


def _project(K, dist, pose, X):
    """Project ``X (..., 3)`` with one camera's intrinsics and a pose ``(6,)`` = (rvec, tvec)."""
    return project_points(K, dist, pose[:3], pose[3:], X)


def _intrinsics_vector(K, dist):
    """``K (..., 3, 3)``, ``dist (..., 5)`` → ``(..., 9)`` = fx fy cx cy k1 k2 p1 p2 k3."""
    return jnp.concatenate([jnp.stack([K[..., 0, 0], K[..., 1, 1], K[..., 0, 2], K[..., 1, 2]], -1), dist], -1)


def _intrinsics_matrices(intr, K_fixed):
    """Inverse of :func:`_intrinsics_vector` for one camera; the skew comes from ``K_fixed``."""
    K = jnp.array([[intr[0], K_fixed[0, 1], intr[2]], [0.0, intr[1], intr[3]], [0.0, 0.0, 1.0]])
    return K, intr[4:]


def _camera_params(cameras):
    """Stacked ``pose (C, 6)`` = (rvec, tvec) and ``intrinsics (C, 9)`` of ``cameras``."""
    return (jnp.stack([jnp.concatenate([c.rvec, c.tvec]) for c in cameras]),
            jnp.stack([_intrinsics_vector(c.K, c.dist) for c in cameras]))


def _global(y, data: _Data, layout: _Layout):
    """``(poles, pose (C, 6), tau (C,), K (C, 3, 3), dist (C, 5))`` at the parameters ``y``."""
    pose = y["pose"] if layout.free_cameras else data.pose0
    tau = jnp.concatenate([jnp.zeros(1), y["tau"]]) if layout.time_offsets else jnp.zeros(layout.n_cameras)
    if layout.free_intrinsics:
        K, dist = jax.vmap(_intrinsics_matrices)(y["intr"], data.K)
    else:
        K, dist = data.K, data.dist
    return y["poles"], pose, tau, K, dist


def _target_residual(theta_p, g, data_p, data: _Data, layout: _Layout):
    """Weighted residuals ``(C, T, 2)`` of one target; ``g`` from :func:`_global`."""
    poles, pose, tau, K, dist = g
    uv_p, w_p = data_p
    coeffs = _target_coeffs(theta_p, layout)
    res = []
    for c in range(layout.n_cameras):
        B = _basis(poles, data.t + tau[c], layout.drift_degree, layout.duration)
        X = B @ coeffs
        res.append((uv_p[c] - _project(K[c], dist[c], pose[c], X)) * jnp.sqrt(w_p[c])[:, None])
    return jnp.stack(res)


def _residuals(y, data: _Data, layout: _Layout):
    g = _global(y, data, layout)
    uv_t = jnp.moveaxis(data.uv, 2, 0)  # (P, C, T, 2)
    w_t = jnp.moveaxis(data.weight, 2, 0)
    obs = jax.vmap(lambda th, u, w: _target_residual(th, g, (u, w), data, layout))(y["targets"], uv_t, w_t)
    out = {"obs": obs}
    for key, centre, sqrt_info in _priors(data, layout):
        out[f"prior_{key}"] = (y[key] - centre) * sqrt_info
    return out


def _priors(data: _Data, layout: _Layout):
    """``(parameter group, centre, 1/sigma)`` of each Gaussian prior in use."""
    out = []
    if layout.free_cameras:
        out.append(("pose", data.pose0, data.prior_sqrt_info))
    if layout.free_intrinsics:
        out.append(("intr", data.intr0, data.intr_sqrt_info))
    return out


def _normal_blocks(y, data: _Data, layout: _Layout):
    """Gauss–Newton blocks: per target ``U (P,dp,dp)``, ``W (P,dp,dg)``, ``bp (P,dp)``; global ``V``, ``bg``.

    ``b = J^T r`` with ``r`` the residuals of :func:`_residuals` and ``J = dr/dy``. The
    per-target Jacobian is separable, ``J_p = -P ⊗ B`` (projection Jacobian ``P`` (2×3)
    times the time basis ``B``), so ``U``, ``W`` and ``bp`` are formed from ``B`` and
    ``P`` without materialising ``J_p``; only ``J_g`` (``T × 2 × d_g`` per camera and
    target) is formed, one target at a time.
    """
    poles, pose, tau, K, dist = _global(y, data, layout)
    n, C = layout.n_modes, layout.n_cameras
    cols = layout.global_slices
    dg = layout.global_size
    basis = lambda pl, tt: _basis(pl, tt, layout.drift_degree, layout.duration)  # noqa: E731
    Bs, dBs, dBts = [], [], []
    for c in range(C):
        tc = data.t + tau[c]
        B, dBt = jax.jvp(lambda tt: basis(poles, tt), (tc,), (jnp.ones_like(tc),))
        dB = jax.jacfwd(lambda pl: basis(pl, tc))(poles).reshape(tc.shape[0], -1, 2 * n)  # (T, q, 2n)
        Bs.append(B)
        dBs.append(dB)
        dBts.append(dBt)

    def project_jac(intr_c, K_c, pose_c, X):
        """Pixels (2,), d/dpose (2, 6), d/dX (2, 3), d/dintrinsics (2, 9) of one point."""
        def f(pc, x, ic):
            Kc, dc = _intrinsics_matrices(ic, K_c)
            return _project(Kc, dc, pc, x)

        return f(pose_c, X, intr_c), *jax.jacfwd(f, argnums=(0, 1, 2))(pose_c, X, intr_c)

    project_jac_v = jax.vmap(project_jac, in_axes=(None, None, None, 0))
    intr = _intrinsics_vector(K, dist)

    def one(args):
        theta_p, uv_p, w_p = args
        coeffs = _target_coeffs(theta_p, layout)  # (q, 3)
        q = coeffs.shape[0]
        U = jnp.zeros((q, 3, q, 3))
        W = jnp.zeros((q, 3, dg))
        V = jnp.zeros((dg, dg))
        bp = jnp.zeros((q, 3))
        bg = jnp.zeros(dg)
        for c in range(C):
            X = Bs[c] @ coeffs
            uvh, Jpose, PX, Jintr = project_jac_v(intr[c], K[c], pose[c], X)
            sw = jnp.sqrt(w_p[c])[:, None, None]
            r = (uv_p[c] - uvh) * sw[..., 0]  # (T, 2)
            Pw = PX * sw  # (T, 2, 3)
            T = X.shape[0]
            Jg = jnp.zeros((T, 2, dg))
            Jg = Jg.at[:, :, : 2 * n].set(-jnp.einsum("tia,tkg,ka->tig", Pw, dBs[c], coeffs))
            if layout.free_cameras:
                start = cols["pose"].start + 6 * c
                Jg = Jg.at[:, :, start:start + 6].set(-Jpose * sw)
            if layout.free_intrinsics:
                start = cols["intr"].start + 9 * c
                Jg = Jg.at[:, :, start:start + 9].set(-Jintr * sw)
            if layout.time_offsets and c > 0:
                Jg = Jg.at[:, :, cols["tau"].start + c - 1].set(-jnp.einsum("tia,tk,ka->ti", Pw, dBts[c], coeffs))
            B = Bs[c]
            PtP = jnp.einsum("tia,tib->tab", Pw, Pw)
            U = U + jnp.einsum("tk,tl,tab->kalb", B, B, PtP)
            W = W - jnp.einsum("tk,tia,tig->kag", B, Pw, Jg)
            V = V + jnp.einsum("tig,tih->gh", Jg, Jg)
            bp = bp - jnp.einsum("tk,tia,ti->ka", B, Pw, r)
            bg = bg + jnp.einsum("tig,ti->g", Jg, r)
        d = 3 * q
        return U.reshape(d, d), W.reshape(d, dg), V, bp.reshape(d), bg

    uv_t = jnp.moveaxis(data.uv, 2, 0)
    w_t = jnp.moveaxis(data.weight, 2, 0)
    U, W, Vp, bp, bgp = jax.lax.map(one, (y["targets"], uv_t, w_t))
    V = jnp.sum(Vp, axis=0)
    bg = jnp.sum(bgp, axis=0)
    for key, centre, sqrt_info in _priors(data, layout):
        # prior residuals (y - centre) s: Jacobian diag(s) on those entries
        s = jnp.tile(sqrt_info, C)
        sl = cols[key]
        V = V.at[sl, sl].add(jnp.diag(s**2))
        bg = bg.at[sl].add(s * ((y[key] - centre).reshape(-1) * s))
    return U, W, V, bp, bg


def _schur_solve(U, W, V, bp, bg, lam):
    """Solve ``(N + lam diag(N)) x = b`` for the block-arrow normal matrix by eliminating
    the target blocks ``U``; returns ``(xp, xg, cho, UiW, S, Uib, rhs)``: the solution, the
    targets' Cholesky factors, ``U^-1 W``, the reduced matrix ``S`` of the global unknowns,
    ``U^-1 bp`` and the reduced right side."""
    dU = jnp.diagonal(U, axis1=1, axis2=2)
    Ud = U + (lam * dU + 1e-12 * (1.0 + dU))[:, :, None] * jnp.eye(U.shape[1])
    dV = jnp.diagonal(V)
    Vd = V + jnp.diag(lam * dV + 1e-12 * (1.0 + dV))
    cho = _linalg.cholesky(Ud)
    UiWb = _linalg.cho_solve(cho, jnp.concatenate([W, bp[..., None]], axis=-1))
    UiW, Uib = UiWb[..., :-1], UiWb[..., -1]  # (P, dp, dg), (P, dp)
    S = Vd - jnp.einsum("pij,pik->jk", W, UiW)
    rhs = bg - jnp.einsum("pij,pi->j", W, Uib)
    xg = _linalg.cho_solve(_linalg.cholesky(S), rhs)
    xp = Uib - jnp.einsum("pij,j->pi", UiW, xg)
    return xp, xg, cho, UiW, S, Uib, rhs


def _schur_solve_given(UiW, S, Uib, rhs, xg_fixed):
    """The minimiser of the same quadratic model with the first ``k = xg_fixed.size``
    global unknowns held at ``xg_fixed``: ``S_rr x_r = rhs_r - S_rk xg_fixed``."""
    k = xg_fixed.size
    if k == S.shape[0]:
        xg = xg_fixed
    else:
        L = _linalg.cholesky(S[k:, k:])
        xg = jnp.concatenate([xg_fixed, _linalg.cho_solve(L, rhs[k:] - S[k:, :k] @ xg_fixed)])
    return Uib - jnp.einsum("pij,j->pi", UiW, xg), xg


class _SchurState(eqx.Module):
    blocks: tuple
    poles: Array
    at_floor: Array


def _pole_step_limits(poles, duration: float):
    """Largest pole step ``(n, 2)`` (in log decay rate and damped frequency, rad/s) over
    which the modal model stays close to linear over a record of ``duration`` s: the
    damped frequency moves by at most a quarter cycle over the record
    (``|d omega_d| T <= pi/2``) and the decay rate by at most a factor e."""
    return jnp.stack([jnp.ones(poles.shape[0]), jnp.full(poles.shape[0], jnp.pi / 2 / duration)], axis=1)


#: Marquardt damping ``lam`` at optimistix's initial trust-region size 1: close to a plain
#: Gauss-Newton step; rejected steps raise it (lam = _LAM0 / step size).
_LAM0 = 1e-9
#: Converged when the full Gauss-Newton step would lower the cost by less than this
#: fraction of the cost per residual (the step is then ~1e-4 standard errors long).
_GN_DECREASE_TOL = 1e-8


class SchurDescent(optx.AbstractDescent):
    """Levenberg–Marquardt descent with Marquardt scaling, solved by Schur complement.

    At each accepted point the Gauss–Newton blocks are formed per target; a step of
    trust-region size ``s`` solves ``(J^T J + lam diag(J^T J)) dy = -J^T r`` with
    ``lam = 1e-9 / s`` by eliminating every target block. Where a pole would move further
    than the modal model stays near-linear (:func:`_pole_step_limits`), that pole's step is
    clipped to the limit and the other unknowns are solved again given the clipped poles.
    Each accepted point also records whether the full Gauss–Newton step would lower the
    cost by less than 1e-8 of the cost per residual: the solver stops there (besides
    optimistix's Cauchy test) instead of trying steps below the rounding level of the cost.
    Plugs into optimistix's ``AbstractGaussNewton`` in place of ``DampedNewtonDescent``.
    """

    data: _Data
    layout: _Layout = eqx.field(static=True)

    def init(self, y, f_info_struct):
        blocks = jax.eval_shape(lambda: _normal_blocks(y, self.data, self.layout))
        return _SchurState(jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype), blocks),
                           jnp.zeros_like(y["poles"]), jnp.array(False))

    def query(self, y, f_info, state):
        blocks = _normal_blocks(y, self.data, self.layout)
        U, W, V, bp, bg = blocks
        xp, xg, *_ = _schur_solve(U, W, V, bp, bg, 0.0)
        gn_decrease = 0.5 * (jnp.sum(bp * xp) + jnp.dot(bg, xg))  # 0.5 b^T N^{-1} b
        residual = jax.tree_util.tree_leaves(f_info.residual)
        cost = 0.5 * sum(jnp.sum(r**2) for r in residual)
        n_res = sum(r.size for r in residual)
        return _SchurState(blocks, y["poles"], gn_decrease <= _GN_DECREASE_TOL * cost / n_res)

    def step(self, step_size: Scalar, state: _SchurState):
        U, W, V, bp, bg = state.blocks
        pred = step_size > jnp.finfo(step_size.dtype).eps
        lam = jnp.where(pred, _LAM0 / jnp.where(pred, step_size, 1.0), 1e12)
        xp, xg, _, UiW, S, Uib, rhs = _schur_solve(U, W, V, bp, bg, lam)
        # b = J^T r with J = dr/dy, so the (damped) Gauss-Newton step is dy = -N^{-1} b
        n_pole = state.poles.size
        limit = _pole_step_limits(state.poles, self.layout.duration).reshape(-1)
        xp_c, xg_c = _schur_solve_given(UiW, S, Uib, rhs, jnp.clip(xg[:n_pole], -limit, limit))
        bounded = jnp.any(jnp.abs(xg[:n_pole]) > limit)
        xp = jnp.where(bounded, xp_c, xp)
        xg = jnp.where(bounded, xg_c, xg)
        return {"targets": -xp, **self.layout.split_global(-xg)}, optx.RESULTS.successful


class _SchurLM(optx.AbstractGaussNewton):
    rtol: float
    atol: float
    norm: Callable[[PyTree], Scalar]
    descent: SchurDescent
    search: optx.ClassicalTrustRegion
    verbose: Callable[..., None]

    def terminate(self, fn, y, args, options, state, tags):
        """optimistix's Cauchy test, or the Gauss–Newton decrease below tolerance at ``y``."""
        return state.terminate | state.descent_state.at_floor, state.result


def _solver(data, layout, rtol, atol):
    return _SchurLM(rtol=rtol, atol=atol, norm=optx.max_norm, descent=SchurDescent(data, layout),
                    search=optx.ClassicalTrustRegion(), verbose=lambda **kw: None)


def _solve(y0, data: _Data, layout: _Layout, max_steps: int, rtol: float, atol: float):
    fn = lambda y, args: _residuals(y, args, layout)  # noqa: E731
    # the descent's copy of the data carries no tangents: derivatives with respect to the
    # observations and calibration flow through ``args`` by the implicit function theorem
    solver = _solver(jax.lax.stop_gradient(data), layout, rtol, atol)
    sol = optx.least_squares(fn, solver, jax.lax.stop_gradient(y0), args=data, max_steps=max_steps, throw=False,
                             adjoint=optx.ImplicitAdjoint())
    return sol.value, sol.result, sol.stats["num_steps"]


class _Solution(eqx.Module):
    """One solve of the joint model and its statistics at the optimum."""

    y: dict  # parameters (poles, targets, pose, tau, intr)
    result: optx.RESULTS
    n_steps: Array
    cost: Array  # px^2
    rms_px: Array
    cov_global: Array  # (dg, dg) covariance of the global parameters
    var_targets: Array  # (P, dp) variances of the per-target parameters
    reduced_scaled: Array  # (dg, dg) Jacobi-scaled reduced normal matrix (its condition number)


def _statistics(y, data: _Data, layout: _Layout):
    """Cost (px²), RMS pixel residual, and the covariance (inverse Gauss–Newton matrix ×
    residual variance) as ``(cost, rms, cov_global, var_targets, reduced_scaled)``."""
    r = _residuals(y, data, layout)
    obs = r["obs"]
    n_obs = 2.0 * jnp.sum(data.weight > 0)
    cost = 0.5 * sum(jnp.sum(v**2) for v in jax.tree_util.tree_leaves(r)) * data.noise_px**2  # px^2
    # weight-normalised: the plain RMS without robust weights, a noise level with them
    rms = jnp.sqrt(jnp.sum(obs**2) / (2.0 * jnp.sum(data.weight)))
    U, W, V, _, _ = _normal_blocks(y, data, layout)
    cov_g, var_p, scaled = _covariance(U, *_in_decay_rate(y["poles"], W, V))
    n_par = y["targets"].size + V.shape[0]
    s2 = jnp.sum(obs**2) / jnp.maximum(n_obs - n_par, 1.0)
    return cost, rms, s2 * cov_g, s2 * var_p, scaled


def _covariance(U, W, V):
    """Inverse of the block-arrow matrix: the global block ``S^-1`` and the diagonals of
    the target blocks, ``diag(U^-1 + U^-1 W S^-1 W^T U^-1)`` (Triggs et al. 2000, Sec. 6.1);
    and the reduced (Schur) matrix ``S`` after Jacobi scaling (``D^-1/2 S D^-1/2``,
    ``D = diag S``), whose condition number does not depend on the parameters' units."""
    zeros_p, zeros_g = jnp.zeros(U.shape[:2]), jnp.zeros(V.shape[0])
    _, _, cho, UiW, S, _, _ = _schur_solve(U, W, V, zeros_p, zeros_g, 0.0)
    Sinv = _linalg.spd_inverse(S)
    Uinv = _linalg.cho_solve(cho, jnp.broadcast_to(jnp.eye(U.shape[1]), U.shape))
    var_p = jnp.diagonal(Uinv, axis1=1, axis2=2) + jnp.einsum("pij,jk,pik->pi", UiW, Sinv, UiW)
    d = 1.0 / jnp.sqrt(jnp.maximum(jnp.diagonal(S), jnp.finfo(S.dtype).tiny))
    return Sinv, var_p, S * d[:, None] * d[None, :]


def _in_decay_rate(poles, W, V):
    """``W (P, dp, dg)`` and ``V (dg, dg)`` of the normal matrix with the poles' first
    column in the decay rate ``sigma`` instead of ``log sigma`` (``J_sigma = J_log / sigma``;
    the poles lead the global vector): the covariance and standard errors then stay
    honest as ``sigma -> 0``."""
    n = poles.shape[0]
    d = jnp.ones(V.shape[0]).at[: 2 * n: 2].set(jnp.exp(-poles[:, 0]))
    return W * d, V * d[:, None] * d[None, :]


def _linear_poles(poles):
    """``(log sigma, omega_d)`` → ``(sigma, omega_d)``, ``(n, 2)``."""
    return jnp.stack([jnp.exp(poles[:, 0]), poles[:, 1]], axis=1)


def _condition_number(scaled):
    """Condition number of the Jacobi-scaled reduced matrix (one eigenvalue decomposition,
    outside the compiled solve)."""
    xp = jnp if _checks.is_traced(scaled) else np
    eig = xp.linalg.eigvalsh(xp.asarray(scaled))
    return eig[-1] / xp.maximum(eig[0], eig[-1] * np.finfo(float).eps)


def _poles_to_modal(poles):
    """Poles ``(n, 2)`` = (decay rate 1/s, damped frequency rad/s) → frequency (Hz), damping ratio."""
    sigma = poles[:, 0]
    wd = poles[:, 1]
    wn = jnp.sqrt(sigma**2 + wd**2)
    return wn / (2 * jnp.pi), sigma / wn


def _modal_std(poles, cov_poles):
    """Delta-method standard errors of frequency (Hz) and damping from the pole covariance."""
    J = jax.vmap(jax.jacfwd(lambda p: jnp.stack(_poles_to_modal(p[None])).reshape(2)))(poles)  # (n, 2, 2)
    n = poles.shape[0]
    cov = cov_poles.reshape(n, 2, n, 2)[jnp.arange(n), :, jnp.arange(n), :]  # (n, 2, 2) diagonal blocks
    var = jnp.einsum("nij,njk,nik->ni", J, cov, J)
    return jnp.sqrt(var[:, 0]), jnp.sqrt(var[:, 1])


# -- results -------------------------------------------------------------------------------
class Fit(eqx.Module):
    """Result of :func:`refine` (a pytree; :func:`refine_batch` gives batched arrays).

    Attributes:
        modes: :class:`vgjax.Modes` with ``shapes (n, P, 3)`` (mm) and the standard errors
            ``frequency_std`` (Hz) and ``damping_std``, in the order of ``init``'s modes (not
            re-sorted: mode ``i`` of the fit is the refinement of mode ``i`` of the start).
            The damping is fitted positive (log decay rate) and its standard error is that
            of the decay rate itself: where a record does not resolve it, the estimate may
            sit near 0 with an error bar as large as the bound (:func:`refine` warns).
        cameras: :class:`vgjax.Camera` list with the refined poses (the prior's centres
            with ``prior="fixed"``); with ``refine(..., intrinsics=True)`` also the refined
            fx, fy, cx, cy and distortion (the skew is kept).
        X0: ``(P, 3)`` rest positions, mm. X0_std: ``(P, 3)`` their standard errors.
        drift: ``(P, d, 3)`` polynomial drift coefficients (mm, in powers of ``t / duration``).
        time_offsets: ``(C,)`` s (camera 0: 0). time_offsets_std: ``(C,)`` s.
        pose_std: ``(C, 6)`` standard errors of rotation vector (rad) and translation (mm).
        intrinsics_std: ``(C, 9)`` standard errors of fx, fy, cx, cy (px) and k1, k2, p1,
            p2, k3 (0 unless ``intrinsics=True``).
        std: dict of all standard errors above, by name.
        rms_px: RMS reprojection residual over the used observations, px (with
            ``robust=``, weighted by the robust weights and normalised by their sum).
        cost: final objective in px², ``0.5 sum r^2 + 0.5 noise_px^2 sum q^2`` over the
            pixel residuals ``r`` and the prior's normalised residuals ``q``.
        condition_number: of the reduced (Schur) normal matrix of the global parameters
            (poles, poses, offsets, intrinsics), Jacobi-scaled; above about 1e10 some
            combination of them is not determined by the data (:func:`refine` warns).
        n_steps: solver steps (summed over the solves: the noise re-weighting and robust
            rounds). result: optimistix result code of the last solve (0 = success).
        layout: what was estimated (static): number of modes and cameras, drift degree,
            whether poses, time offsets and intrinsics were free, record length.
    """

    modes: Modes
    cameras: list
    X0: Float[Array, "P 3"]
    X0_std: Float[Array, "P 3"]
    drift: Float[Array, "P d 3"]
    time_offsets: Float[Array, "C"]
    time_offsets_std: Float[Array, "C"]
    pose_std: Float[Array, "C 6"]
    intrinsics_std: Float[Array, "C 9"]
    rms_px: Float[Array, ""]
    cost: Float[Array, ""]
    condition_number: Float[Array, ""]
    n_steps: Array
    result: Array
    layout: _Layout = eqx.field(static=True)

    @property
    def std(self) -> dict:
        return {"frequency": self.modes.frequency_std, "damping": self.modes.damping_std, "X0": self.X0_std,
                "time_offsets": self.time_offsets_std, "pose": self.pose_std, "intrinsics": self.intrinsics_std}

    @property
    def converged(self) -> bool:
        return bool(np.all(np.asarray(self.result) == 0))


def _core(y0, data: _Data, layout: _Layout, max_steps: int, rtol: float, atol: float) -> _Solution:
    y, result, n_steps = _solve(y0, data, layout, max_steps, rtol, atol)
    return _Solution(y, result, n_steps, *_statistics(y, data, layout))


_core_jit = jax.jit(_core, static_argnames=("layout", "max_steps", "rtol", "atol"))
_residuals_jit = jax.jit(_residuals, static_argnames=("layout",))


def _core_batch(ys, datas, layout: _Layout, max_steps: int, rtol: float, atol: float, batch_size: int):
    """:func:`_core` over a leading batch axis: ``batch_size`` recordings at a time are
    vmapped (their solver loops run in lockstep), the groups run one after another."""
    return jax.lax.map(lambda a: _core(*a, layout, max_steps, rtol, atol), (ys, datas), batch_size=batch_size)


_core_batch = jax.jit(_core_batch, static_argnames=("layout", "max_steps", "rtol", "atol", "batch_size"))


# -- entry points -------------------------------------------------------------------------
def _prepare(cameras, uv, fs, init, prior, time_offsets, drift_degree, noise_px=1.0, intrinsics=False):
    """Validate the inputs; return ``(cameras, uv, fs, layout, data)``. The pixel residuals
    are weighted by ``1 / noise_px^2`` against the prior's unit-variance terms.
    ``uv`` and the cameras may be JAX tracers (under ``jax.grad``): value checks are then skipped."""
    cameras = _checks.cameras("cameras", cameras, min_count=1)
    uv = _checks.array("uv", uv, ndim=4, last=2, allow_nan=True)
    C, T, P, _ = uv.shape
    if C != len(cameras):
        raise InputError(f"uv must have shape (C, T, P, 2) with C = {len(cameras)} cameras, got {tuple(uv.shape)}")
    fs = _checks.positive("fs", fs)
    if isinstance(init, Fit):
        init = init.modes
    if not isinstance(init, Modes):
        raise InputError(f"init must be a vgjax.Modes (from two_stage or identify) or a vgjax.Fit, "
                         f"got {type(init).__name__}")
    if init.n_modes == 0:
        raise InputError("init has no modes: nothing to refine")
    if tuple(np.shape(init.shapes)) != (init.n_modes, P, 3):
        raise InputError(f"init.shapes must have shape (n, P, 3) = ({init.n_modes}, {P}, 3), "
                         f"got {tuple(np.shape(init.shapes))}")
    if not _checks.is_traced(uv):
        uv = np.asarray(uv, float)  # a concrete jax.Array too: no weakly typed weights, no recompile
    xp = jnp if _checks.is_traced(uv) else np
    seen = xp.isfinite(uv).all(axis=-1)
    if not _checks.is_traced(uv):
        empty = np.nonzero(~np.asarray(seen).any(axis=(0, 1)))[0]
        if empty.size:
            raise InputError(f"uv: targets {empty.tolist()} have no observation in any camera; drop them first")
    if time_offsets and C < 2:
        raise InputError("time_offsets=True needs at least 2 cameras")
    free_cameras = not (isinstance(prior, str) and prior == "fixed")
    prior = Prior() if prior is None or not free_cameras else prior
    if not isinstance(prior, Prior):
        raise InputError(f"prior must be a vgjax.Prior or 'fixed', got {prior!r}")
    sqrt_info, intr_sqrt_info = prior.sqrt_info()
    if not free_cameras:
        sqrt_info = np.zeros(6)
    drift_degree = int(_checks.nonnegative("drift", drift_degree))
    layout = _Layout(n_modes=init.n_modes, n_cameras=C, drift_degree=drift_degree, time_offsets=bool(time_offsets),
                     free_cameras=free_cameras, duration=T / fs, free_intrinsics=bool(intrinsics))
    noise_px = _checks.positive("noise_px", noise_px)
    weight = seen / xp.asarray(noise_px**2, float)
    pose0, intr0 = _camera_params(cameras)
    data = _Data(uv=jnp.where(jnp.asarray(seen)[..., None], jnp.asarray(uv), 0.0), weight=jnp.asarray(weight),
                 t=jnp.arange(T) / fs, K=jnp.stack([c.K for c in cameras]), dist=jnp.stack([c.dist for c in cameras]),
                 pose0=pose0, prior_sqrt_info=jnp.asarray(sqrt_info), intr0=intr0,
                 intr_sqrt_info=jnp.asarray(intr_sqrt_info), noise_px=jnp.asarray(noise_px, float))
    return cameras, uv, fs, layout, data


def _pack_params(frequency, damping, shapes, X0, layout: _Layout, data: _Data, drift=None):
    """Parameter pytree of the joint model from modal values (Hz, ratio, ``(n, P, 3)`` mm),
    ``X0 (P, 3)`` and optionally ``drift (P, d, 3)``. Traceable (JAX in, JAX out)."""
    wn = 2 * jnp.pi * jnp.asarray(frequency)
    z = jnp.asarray(damping)
    shapes = jnp.asarray(shapes)
    P = X0.shape[0]
    drift = jnp.zeros((P, layout.drift_degree, 3)) if drift is None else jnp.asarray(drift)
    targets = [jnp.asarray(X0), shapes.real.transpose(1, 0, 2).reshape(P, -1),
               shapes.imag.transpose(1, 0, 2).reshape(P, -1), drift.reshape(P, -1)]
    y = {"poles": jnp.stack([jnp.log(z * wn), wn * jnp.sqrt(1 - z**2)], axis=1),
         "targets": jnp.concatenate(targets, axis=1)}
    if layout.free_cameras:
        y["pose"] = data.pose0
    if layout.time_offsets:
        y["tau"] = jnp.zeros(layout.n_cameras - 1)
    if layout.free_intrinsics:
        y["intr"] = data.intr0
    return y


def _params_from_fit(fit: Fit, layout: _Layout, data: _Data):
    """Start from an earlier :class:`Fit` of the same layout (its poles, shapes, ``X0``,
    drift, poses and time offsets); no triangulation, so this path is traceable."""
    m = fit.modes
    if fit.drift.shape[-2] != layout.drift_degree:
        raise InputError(f"init: the Fit has drift degree {fit.drift.shape[-2]}, refine was asked for "
                         f"{layout.drift_degree}")
    y = _pack_params(m.frequency, m.damping, m.shapes, fit.X0, layout, data, fit.drift)
    pose, intr = _camera_params(fit.cameras)
    if layout.free_cameras:
        y["pose"] = pose
    if layout.time_offsets:
        y["tau"] = jnp.asarray(fit.time_offsets)[1:]
    if layout.free_intrinsics:
        y["intr"] = intr
    return y


def _initial_params(cameras, uv, fs, init: Modes, layout: _Layout, data: _Data):
    """Start from ``init``'s modes; ``X0`` from the triangulated tracks minus their modal motion."""
    damping = np.clip(np.nan_to_num(np.asarray(init.damping, float)), 1e-5, 0.5)  # log decay rate: damping > 0
    shapes = np.nan_to_num(np.asarray(init.shapes))
    y = _pack_params(init.frequency, damping, shapes, jnp.zeros((uv.shape[2], 3)), layout, data)
    t = jnp.arange(uv.shape[1]) / fs
    modal = np.asarray(_basis(y["poles"], t, 0, layout.duration))[:, 1:]  # (T, 2n)
    coeff = np.concatenate([shapes.real, shapes.imag], axis=0)  # (2n, P, 3)
    X0 = np.full((uv.shape[2], 3), np.nan)
    if len(cameras) >= 2:
        X = np.asarray(triangulate(cameras, uv, refine_steps=1))
        X0 = np.nanmedian(X - np.einsum("tk,kpa->tpa", modal, coeff), axis=0)
    if np.isnan(X0).any():
        raise InputError("uv: cannot place every target in 3D (each needs frames seen by two cameras)")
    y["targets"] = y["targets"].at[:, :3].set(X0)
    return y


def _fixed_camera_data(cameras):
    """The fields of :class:`_Data` that :func:`_global` reads when a group is held fixed."""
    return _Data(uv=None, weight=None, t=None, K=jnp.stack([c.K for c in cameras]),
                 dist=jnp.stack([c.dist for c in cameras]), pose0=_camera_params(cameras)[0], prior_sqrt_info=None,
                 intr0=None, intr_sqrt_info=None, noise_px=None)


def _make_fit(sol: _Solution, n_steps, cameras, layout: _Layout) -> Fit:
    """The :class:`Fit` of a solve; ``n_steps`` summed over every solve that led to it."""
    y, cov_g, var_p = sol.y, sol.cov_global, sol.var_targets
    n, C = layout.n_modes, layout.n_cameras
    poles = _linear_poles(y["poles"])
    f, z = _poles_to_modal(poles)
    block = layout.global_slices
    f_std, z_std = _modal_std(poles, cov_g[block["poles"], block["poles"]])
    th = y["targets"]
    P = th.shape[0]
    re = th[:, 3:3 + 3 * n].reshape(P, n, 3)
    im = th[:, 3 + 3 * n:3 + 6 * n].reshape(P, n, 3)
    shapes = jnp.transpose(re + 1j * im, (1, 0, 2))
    drift = th[:, 3 + 6 * n:].reshape(P, layout.drift_degree, 3)
    diag_g = jnp.diagonal(cov_g)
    pose_std = jnp.sqrt(diag_g[block["pose"]]).reshape(C, 6) if layout.free_cameras else jnp.zeros((C, 6))
    if layout.time_offsets:
        tau = jnp.concatenate([jnp.zeros(1), y["tau"]])
        tau_std = jnp.concatenate([jnp.zeros(1), jnp.sqrt(diag_g[block["tau"]])])
    else:
        tau = tau_std = jnp.zeros(C)
    modes = Modes(frequency=f, damping=z, shapes=shapes, emac=jnp.full(n, jnp.nan), mpc=jnp.full(n, jnp.nan),
                  frequency_std=f_std, damping_std=z_std)
    _, pose, _, K, dist = _global(y, _fixed_camera_data(cameras), layout)
    cams = [Camera(K=K[i], dist=dist[i], rvec=pose[i, :3], tvec=pose[i, 3:], image_size=c.image_size)
            for i, c in enumerate(cameras)]
    intr_std = jnp.sqrt(diag_g[block["intr"]]).reshape(C, 9) if layout.free_intrinsics else jnp.zeros((C, 9))
    return Fit(modes=modes, cameras=cams, X0=th[..., :3], X0_std=jnp.sqrt(var_p[..., :3]), drift=drift,
               time_offsets=tau, time_offsets_std=tau_std, pose_std=pose_std,
               intrinsics_std=intr_std, rms_px=sol.rms_px, cost=sol.cost,
               condition_number=_condition_number(sol.reduced_scaled), n_steps=n_steps,
               result=jnp.asarray(sol.result._value), layout=layout)


#: Below this rms (px) the data count as noise-free: the weighting against the prior is kept.
_NOISE_FREE_PX = 1e-6


def _weighted_by_rms(data: _Data, rms):
    """``data`` re-weighted for ``noise_px = rms``: the maximum-likelihood weighting of the
    pixels against the prior once the noise level has been estimated."""
    scale = jnp.maximum(rms, _NOISE_FREE_PX) / data.noise_px
    return eqx.tree_at(lambda d: (d.weight, d.noise_px), data, (data.weight / scale**2, data.noise_px * scale))


def _robust_weights(obs_res, kind: str, scale: float):
    """IRLS weights ``(C, T, P)`` from the residuals ``(C, T, P, 2)`` (px), per observation."""
    r = np.linalg.norm(obs_res, axis=-1) / scale
    if kind == "huber":
        return np.where(r <= 1.0, 1.0, 1.0 / np.maximum(r, 1e-12))
    if kind == "cauchy":
        return 1.0 / (1.0 + r**2)
    raise InputError(f"robust must be None, 'huber' or 'cauchy', got {kind!r}")


def refine(cameras: Sequence[Camera], uv, fs: float, init: Modes | Fit, *, prior: Prior | str | None = None,
           robust: str | None = None, robust_scale_px: float | None = None, time_offsets: bool = False,
           drift: int = 0, intrinsics: bool = False, noise_px: float | None = None, despike_tracks: bool = True,
           max_steps: int = 100, rtol: float = 1e-10, atol: float = 1e-10) -> Fit:
    """Refine cameras and modes jointly against the 2D observations (maximum likelihood).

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
        max_steps: solver step limit.

    Returns:
        :class:`Fit`.

    Warns:
        ConvergenceWarning: the solver stopped at ``max_steps``.
        IllConditionedWarning: the data do not determine the global parameters.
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
    small). The robust option is not differentiable.

    Reference: the maximum-likelihood motion-model fit described in this module;
    Schur elimination: Triggs et al. 2000, Sec. 6.1; LM: Marquardt 1963.
    """
    if robust is not None:
        _robust_weights(np.zeros((1, 2)), robust, 1.0)  # validate the name before any work
        if robust_scale_px is not None:
            robust_scale_px = _checks.positive("robust_scale_px", robust_scale_px)
        if _checks.is_traced(uv):
            raise InputError("robust reweighting is not differentiable: use robust=None under jax.grad")
    if despike_tracks and not _checks.is_traced(uv):
        uv = despike_with_warning(uv, "refine")
    cameras, uv, fs, layout, data = _prepare(cameras, uv, fs, init, prior, time_offsets, drift,
                                             noise_px=1.0 if noise_px is None else noise_px, intrinsics=intrinsics)
    if isinstance(init, Fit):
        y0 = _params_from_fit(init, layout, data)
    else:
        y0 = _initial_params(cameras, uv, fs, init, layout, data)
    solve = lambda y, d: _core_jit(y, d, layout, int(max_steps), float(rtol), float(atol))  # noqa: E731
    sol = solve(y0, data)
    steps = sol.n_steps  # Fit.n_steps counts the steps of every solve below
    if robust is not None:
        seen = np.isfinite(uv).all(-1) / float(data.noise_px) ** 2
        for _ in range(3):
            res = _pixel_residuals(sol.y, data, layout)
            scale = robust_scale_px or 3.0 * np.median(np.linalg.norm(res, axis=-1)[seen > 0]) / _RAYLEIGH_MEDIAN
            weight = np.nan_to_num(_robust_weights(res, robust, scale)) * seen  # 0 where unobserved
            data = eqx.tree_at(lambda d: d.weight, data, jnp.asarray(weight))
            sol = solve(sol.y, data)
            steps = steps + sol.n_steps
    if noise_px is None and (_checks.is_traced(sol.rms_px) or float(sol.rms_px) > _NOISE_FREE_PX):
        sol = solve(sol.y, _weighted_by_rms(data, sol.rms_px))
        steps = steps + sol.n_steps
    fit = _make_fit(sol, steps, cameras, layout)
    if not _checks.is_traced(fit.cost):
        _warn_health(fit, _pixel_residuals(sol.y, data, layout), fs, max_steps=max_steps, robust=robust is not None,
                     noise_px=noise_px)
    return fit


#: Median of the length of a 2-D standard Gaussian vector (Rayleigh median, sqrt(2 ln 2)).
_RAYLEIGH_MEDIAN = float(np.sqrt(2 * np.log(2)))
#: Jacobi-scaled condition number above which a fit's global parameters count as not determined.
ILL_CONDITIONED = 1e10
#: rms_px above this multiple of the noise level (given, or robust from the residuals) warns.
MISFIT_RATIO = 1.5
#: A residual-spectrum peak this many times the spectrum's median level, away from every
#: fitted mode, warns as a missed mode.
UNEXPLAINED_PEAK_RATIO = 30.0


def _pixel_residuals(y, data: _Data, layout: _Layout):
    """Unweighted residuals ``observed - model`` ``(C, T, P, 2)`` px (NaN where unobserved)."""
    res = np.moveaxis(np.asarray(_residuals_jit(y, data, layout)["obs"]), 0, 2)
    w = np.asarray(data.weight)[..., None]
    return np.where(w > 0, res / np.sqrt(np.where(w > 0, w, 1.0)), np.nan)


def unexplained_peaks(res, fs: float, frequency, damping=None, *, ratio: float = UNEXPLAINED_PEAK_RATIO):
    """Frequencies (Hz) where a residual spectrum holds a peak no fitted mode explains.

    The Hann-windowed periodograms of every channel of ``res`` are averaged (zero-padded
    8×, so that a peak is located to a fraction of ``1/T``). A peak is a local maximum
    above ``ratio`` × the spectrum's median, above the drift band (``2/T``) and farther
    than ``max(1/T, 3 ζ f)`` from every fitted frequency ``f`` (``T``: record length, s).

    Args:
        res: ``(T, ...)`` residual time histories (NaN or 0 where unobserved).
        fs: sampling rate, Hz. frequency, damping: ``(n,)`` fitted modes (Hz, ratio).

    Returns:
        ``(k,)`` peak frequencies, Hz, strongest first.
    """
    r = np.nan_to_num(np.asarray(res, float)).reshape(np.shape(res)[0], -1)
    n_t = r.shape[0]
    if n_t < 16:
        return np.zeros(0)
    duration = n_t / fs
    window = np.hanning(n_t)[:, None]
    power = np.mean(np.abs(np.fft.rfft((r - r.mean(axis=0)) * window, n=8 * n_t, axis=0)) ** 2, axis=1)
    freq = np.fft.rfftfreq(8 * n_t, 1.0 / fs)
    floor = np.median(power)
    if not floor > 0:
        return np.zeros(0)
    local_max = np.r_[False, (power[1:-1] > power[:-2]) & (power[1:-1] >= power[2:]), False]
    candidate = local_max & (power > ratio * floor) & (freq > 2.0 / duration)
    damping = np.zeros(np.size(frequency)) if damping is None else np.abs(np.asarray(damping, float))
    for f, z in zip(np.atleast_1d(frequency), np.atleast_1d(damping)):
        candidate &= np.abs(freq - f) > max(1.0 / duration, 3 * z * f)
    order = np.nonzero(candidate)[0][np.argsort(power[candidate])[::-1]]
    peaks = []
    for k in order:
        if all(abs(freq[k] - p) > 1.0 / duration for p in peaks):
            peaks.append(float(freq[k]))
    return np.asarray(peaks)


def _warn_health(fit: Fit, res, fs: float, *, max_steps: int, robust: bool = False, noise_px=None,
                 what: str = "refine") -> None:
    """Say so when a fit did not converge, the data do not determine its parameters, its
    pixel residuals ``res (C, T, P, 2)`` (NaN where unobserved) show something the model
    misses, or a damping is not resolved."""
    if not fit.converged:
        warnings.warn(f"{what} did not converge (optimistix result {int(np.asarray(fit.result))}; "
                      f"{int(fit.n_steps)} steps over all solves, max_steps={max_steps} per solve); check "
                      "Fit.converged before using the estimates", ConvergenceWarning, stacklevel=3)
    cond = float(fit.condition_number)
    if not cond < ILL_CONDITIONED:
        warnings.warn(f"{what}: the reduced normal matrix has condition number {cond:.1e}: some combination of "
                      "poles, camera poses, offsets or intrinsics is not determined by the data (its standard "
                      "errors are not meaningful); fix cameras (prior='fixed'), drop intrinsics, or add data",
                      IllConditionedWarning, stacklevel=3)
    rms = float(fit.rms_px)
    level = float(noise_px) if noise_px is not None else float(1.4826 * np.nanmedian(np.abs(res)))
    resolved = rms > _NOISE_FREE_PX  # noise-free data: the residuals are rounding, nothing to read in them
    if resolved and not robust and rms > MISFIT_RATIO * max(level, _NOISE_FREE_PX):
        source = "the given noise_px" if noise_px is not None else "the robust noise level of the residuals"
        warnings.warn(f"{what}: rms residual {rms:.3g} px is {rms / max(level, _NOISE_FREE_PX):.1f} x {source} "
                      f"({level:.3g} px): outliers or mis-tracks (see vgjax.outlier_report; despike the tracks or use "
                      "robust='huber') or motion the model misses", ModelWarning, stacklevel=3)
    m = fit.modes
    peaks = (unexplained_peaks(np.moveaxis(res, 1, 0), fs, np.asarray(m.frequency), np.asarray(m.damping))
             if resolved else ())
    if len(peaks):
        listed = ", ".join(f"{p:.3f}" for p in peaks[:5])
        warnings.warn(f"{what}: the residual spectrum has a peak at {listed} Hz that no fitted mode explains: a "
                      "mode missing from the start (identify with a wider frequency_range or higher orders, then "
                      "refine from modes that include it)", ModelWarning, stacklevel=3)
    z, z_std = np.asarray(m.damping), np.asarray(m.damping_std)
    for i in np.nonzero(~(z > 1.96 * z_std))[0]:
        warnings.warn(f"{what}: mode {i} ({float(m.frequency[i]):.4g} Hz): the record does not resolve its damping "
                      f"(zeta = {100 * z[i]:.3g} % ± {100 * z_std[i]:.2g} %; a resolved damping is positive with "
                      "its 95 % interval above 0); a longer record or lower noise is needed", ResolutionWarning,
                      stacklevel=3)


def residuals(fit: Fit, uv, fs: float):
    """Pixel residuals ``observed - model`` of a joint fit, ``(C, T, P, 2)`` px (NaN where unobserved).

    Args:
        fit: a :class:`Fit` of ``uv``. uv: ``(C, T, P, 2)`` the observations it was fitted
            to (or new ones of the same layout), px. fs: frame rate, Hz.
    """
    if not isinstance(fit, Fit):
        raise InputError(f"fit must be a vgjax.Fit (from refine), got {type(fit).__name__}")
    lay = fit.layout
    prior = None if lay.free_cameras else "fixed"
    cameras, uv, fs, layout, data = _prepare(fit.cameras, uv, fs, fit, prior, lay.time_offsets, lay.drift_degree,
                                             intrinsics=lay.free_intrinsics)
    if layout.duration != lay.duration:
        raise InputError(f"uv: {uv.shape[1]} frames at {fs:g} Hz span {layout.duration:g} s, the fit's record "
                         f"{lay.duration:g} s")
    return _pixel_residuals(_params_from_fit(fit, layout, data), data, layout)


def outlier_report(fit: Fit, uv, fs: float, *, top: int = 10) -> dict:
    """Where a joint fit's residuals are largest: mis-tracked observations show up here.

    Returns:
        dict with ``largest``: the ``top`` observations by residual length, each
        ``{"camera", "frame", "target", "residual_px"}``; ``max_px`` and ``rms_px``:
        ``(C, P)`` largest and RMS residual length per camera and target (lists); and
        ``robust_sigma_px``: 1.4826 × the median absolute residual component (the noise
        level an outlier-free fit would show).
    """
    r = residuals(fit, uv, fs)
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


def refine_batch(cameras: Sequence[Camera], uv, fs: float, init, *, prior: Prior | str | None = None,
                 time_offsets: bool = False, drift: int = 0, intrinsics: bool = False, noise_px: float | None = None,
                 despike_tracks: bool = True, max_steps: int = 100, rtol: float = 1e-10, atol: float = 1e-10,
                 batch_size: int = 1) -> Fit:
    """:func:`refine` over a batch of recordings of one layout, in one compiled call.

    Args:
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
    uv = _checks.array("uv", uv, ndim=5, last=2, allow_nan=True)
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
    batch_size = B if batch_size is None else _checks.positive("batch_size", batch_size, integer=True)
    ys, datas = [], []
    for b in range(B):
        mb = jax.tree_util.tree_map(lambda a: a[b], init)
        cams, _, fs_, layout, data = _prepare(cameras, uv[b], fs, mb, prior, time_offsets, drift,
                                              noise_px=1.0 if noise_px is None else noise_px, intrinsics=intrinsics)
        ys.append(_initial_params(cams, uv[b], fs_, mb, layout, data))
        datas.append(data)
    stack = lambda xs: jax.tree_util.tree_map(lambda *a: jnp.stack(a), *xs)  # noqa: E731
    solve = lambda y, d: _core_batch(y, d, layout, int(max_steps), float(rtol), float(atol), min(batch_size, B))  # noqa: E731
    data = stack(datas)
    sol = solve(stack(ys), data)
    steps = sol.n_steps
    if noise_px is None:  # as in refine: second solve weighted by each recording's rms
        rms = jnp.where(sol.rms_px > _NOISE_FREE_PX, sol.rms_px, data.noise_px)
        sol = solve(sol.y, jax.vmap(_weighted_by_rms)(data, rms))
        steps = steps + sol.n_steps
    fits = []
    for b in range(B):
        sol_b = jax.tree_util.tree_map(lambda a: a[b], sol)
        fits.append(_make_fit(sol_b, steps[b], cams, layout))
        _warn_health(fits[-1], _pixel_residuals(sol_b.y, datas[b], layout), fs_, max_steps=max_steps,
                     noise_px=noise_px, what=f"refine_batch: recording {b}")
    return stack(fits)


def crlb(cameras: Sequence[Camera], X0, modes, fs: float, duration: float, noise_px: float, *,
         prior: Prior | str | None = None, time_offsets: bool = False, intrinsics: bool = False, drift: int = 0,
         missing=None) -> dict:
    """Cramér–Rao bound of the joint model's parameters for one experiment design.

    The Fisher matrix is ``J^T J / noise_px^2`` of the residuals at the true parameters
    (plus the prior's information); its inverse, by the same Schur structure as the fit,
    gives the bound. Args as :func:`vgjax.simulate.experiment`; ``drift`` is the degree of
    the polynomial drift per target and axis that the fit would also estimate (its
    coefficients at 0); ``missing`` is an optional ``(C, T, P)`` boolean mask of
    unobserved samples.

    Returns:
        dict of standard-deviation bounds: ``frequency`` (Hz), ``damping``, ``X0`` (mm),
        ``time_offsets`` (s) and ``intrinsics`` ``(C, 9)`` when estimated.
    """
    from vgjax.simulate import _modes_arrays

    cameras = _checks.cameras("cameras", cameras)
    X0 = _checks.array("X0", X0, ndim=2, last=3)
    f, z, s = _modes_arrays(modes, X0.shape[0])
    fs = _checks.positive("fs", fs)
    noise_px = _checks.positive("noise_px", noise_px)
    T = int(round(_checks.positive("duration", duration) * fs))
    C, P = len(cameras), X0.shape[0]
    uv = np.ones((C, T, P, 2))  # values unused: the Jacobian at the truth does not depend on them
    if missing is not None:
        uv[np.asarray(missing, bool)] = np.nan
    init = Modes(frequency=jnp.asarray(f), damping=jnp.asarray(z), shapes=jnp.asarray(s), emac=jnp.ones(f.size),
                 mpc=jnp.ones(f.size))
    # pixel weights 1/noise^2 make J^T J the Fisher information, prior included
    _, _, _, layout, data = _prepare(cameras, uv, fs, init, prior, time_offsets, drift, noise_px=noise_px,
                                     intrinsics=intrinsics)
    y = _pack_params(f, z, s, jnp.asarray(X0), layout, data)
    U, W, V, _, _ = _normal_blocks(y, data, layout)
    cov_g, var_p, _ = _covariance(U, *_in_decay_rate(y["poles"], W, V))
    block = layout.global_slices
    f_std, z_std = _modal_std(_linear_poles(y["poles"]), cov_g[block["poles"], block["poles"]])
    out = {"frequency": np.asarray(f_std), "damping": np.asarray(z_std), "X0": np.sqrt(np.asarray(var_p[:, :3]))}
    if layout.time_offsets:
        out["time_offsets"] = np.r_[0.0, np.sqrt(np.diag(np.asarray(cov_g))[block["tau"]])]
    if layout.free_intrinsics:
        out["intrinsics"] = np.sqrt(np.diag(np.asarray(cov_g))[block["intr"]]).reshape(C, 9)
    return out
