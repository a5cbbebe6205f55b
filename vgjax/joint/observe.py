"""Observation models of the joint fit: what the motion model's blocks predict.

Each model is an ``eqx.Module`` holding its observations and fixed quantities. It maps
one local block's motion coefficients (and the globals: the poles and the parameters the
model owns, ``Params.extra``) to that block's weighted residuals, and says which global
parameters it owns and which priors it puts on them. The Schur solver
(:mod:`vgjax.joint.schur`) and the statistics (:mod:`vgjax.joint.stats`) need nothing
else, so a new observation model (accelerometers with a sensor model, forced response,
...) is one subclass of :class:`Observation` that writes :meth:`~Observation.block_data`
and :meth:`~Observation.block_residual`; the normal equations then come from autodiff
(:func:`vgjax.joint.schur.normal_blocks_autodiff`) unless it writes faster ones.

- :class:`Cameras`: several calibrated cameras see 3D targets (poses, time offsets and
  intrinsics optionally free under a :class:`Prior`); one block per target, ``k = 3`` (mm).
- :class:`Signals`: the channels are the motion itself (accelerometers, strain gauges,
  triangulated displacements, one camera's image-plane positions); one block per channel
  group, ``k`` channels each, with a noise level per channel (or one shared level).
"""

from __future__ import annotations

import abc
from dataclasses import dataclass

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from vgjax import validation
from vgjax.camera import project_points
from vgjax.joint.motion import Params, time_basis
from vgjax.joint.schur import add_priors, global_slices, normal_blocks_autodiff

__all__ = ["Observation", "Cameras", "Signals", "Prior", "NOISE_FREE_PX", "channel_blocks"]

#: Below this rms (px) camera data count as noise-free: the weighting against the prior is kept.
NOISE_FREE_PX = 1e-6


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
            validation.positive(f"prior.{name}", getattr(self, name))
        pose = np.r_[np.full(3, 1 / self.rotation_rad), np.full(3, 1 / self.translation_mm)]
        intr = np.r_[np.full(2, 1 / self.focal_px), np.full(2, 1 / self.principal_px), np.full(5, 1 / self.distortion)]
        return pose, intr


class Observation(eqx.Module):
    """An observation model: the residuals of every local block given the parameters.

    Subclasses hold their data (arrays with the block axis where :meth:`block_data` says)
    and write :meth:`block_data`, :meth:`block_residual`, :meth:`rms` and
    :meth:`reweighted`; the rest has defaults.

    Attributes:
        t: ``(T,)`` sample times, s. drift_degree: polynomial drift per block (static).
        duration: record length, s (static; the drift's time unit and the pole step limit).
        time_axis: the axis of :meth:`block_residual`'s output that is time (class
            constant; the robust covariance groups the residuals by sample time).
    """

    t: Float[Array, "T"]
    drift_degree: int = eqx.field(static=True)
    duration: float = eqx.field(static=True)
    time_axis = 0

    @abc.abstractmethod
    def block_data(self):
        """The observations split by block: a pytree whose leaves have the block axis first."""

    @abc.abstractmethod
    def block_residual(self, coeffs, poles, extra, data_p):
        """Weighted residuals of one block (any shape): ``coeffs (q, k)`` its motion
        coefficients, ``poles (n, 2)``, ``extra`` the model's globals, ``data_p`` its
        slice of :meth:`block_data`."""

    @abc.abstractmethod
    def rms(self, obs):
        """RMS of the unweighted residuals from the weighted ``obs`` (the noise level the
        data show): a scalar, or one per channel, in the data's units."""

    @abc.abstractmethod
    def reweighted(self, rms) -> "Observation":
        """The model with its weights set for noise standard deviation(s) ``rms`` (the
        maximum-likelihood weighting once the noise level is estimated)."""

    @abc.abstractmethod
    def n_observations(self):
        """Number of observed residual components (a JAX scalar)."""

    def extra0(self) -> dict:
        """Starting values of the global parameters this model owns (none by default)."""
        return {}

    def prior_terms(self) -> tuple:
        """``(name in extra, centre, 1/sigma)`` of each Gaussian prior (none by default)."""
        return ()

    def cost_unit(self):
        """Factor that turns ``0.5 sum r^2`` of the weighted residuals into the cost's unit."""
        return jnp.asarray(1.0)

    def residuals(self, params: Params) -> dict:
        """``{"obs": block residuals stacked on the block axis, "prior_<name>": ...}``."""
        obs = jax.vmap(lambda c, d: self.block_residual(c, params.poles, params.extra, d))(params.local,
                                                                                          self.block_data())
        out = {"obs": obs}
        for key, centre, sqrt_info in self.prior_terms():
            out[f"prior_{key}"] = (params.extra[key] - centre) * sqrt_info
        return out

    def normal_blocks(self, params: Params):
        """Gauss–Newton blocks ``(U, W, V, bp, bg)`` (:func:`~vgjax.joint.schur.normal_blocks_autodiff`)."""
        return normal_blocks_autodiff(self, params)


# -- several calibrated cameras ----------------------------------------------------------
def intrinsics_vector(K, dist):
    """``K (..., 3, 3)``, ``dist (..., 5)`` → ``(..., 9)`` = fx fy cx cy k1 k2 p1 p2 k3."""
    return jnp.concatenate([jnp.stack([K[..., 0, 0], K[..., 1, 1], K[..., 0, 2], K[..., 1, 2]], -1), dist], -1)


def _intrinsics_matrices(intr, K_fixed):
    """Inverse of :func:`intrinsics_vector` for one camera; the skew comes from ``K_fixed``."""
    K = jnp.array([[intr[0], K_fixed[0, 1], intr[2]], [0.0, intr[1], intr[3]], [0.0, 0.0, 1.0]])
    return K, intr[4:]


def _project(K, dist, pose, X):
    """Project ``X (..., 3)`` with one camera's intrinsics and a pose ``(6,)`` = (rvec, tvec)."""
    return project_points(K, dist, pose[:3], pose[3:], X)


def camera_params(cameras):
    """Stacked ``pose (C, 6)`` = (rvec, tvec) and ``intrinsics (C, 9)`` of ``cameras``."""
    return (jnp.stack([jnp.concatenate([c.rvec, c.tvec]) for c in cameras]),
            jnp.stack([intrinsics_vector(c.K, c.dist) for c in cameras]))


class Cameras(Observation):
    """Several calibrated cameras see the targets' 3D motion (the seed paper's model).

    Camera ``c`` sees ``uv_cp(t) = project_c(X_p(t + tau_c))``; the blocks are targets
    (``k = 3``, mm). The model owns ``pose (C, 6)`` (rotation vector rad, translation mm)
    unless the cameras are fixed, ``tau (C-1,)`` (s, camera 0 the reference) with time
    offsets, and ``intr (C, 9)`` (fx fy cx cy px, k1 k2 p1 p2 k3) with free intrinsics,
    each under its Gaussian prior around the calibration. Residuals are weighted by
    ``1 / noise_px^2`` (times robust weights) against the priors' unit-variance terms; with
    ``whiten`` each observation's residual is first multiplied by its own ``(2, 2)`` matrix
    (per-observation uncertainties; the 1-D mode's one equation per camera).

    Attributes:
        uv: ``(C, T, P, 2)`` observed pixels, 0 where missing.
        weight: ``(C, T, P)`` ``1 / noise_px^2`` where observed (times robust weights), else 0.
        whiten: ``None`` or ``(C, T, P, 2, 2)``: each observation's square-root information
            relative to ``noise_px`` (:func:`vgjax.triangulation.pixel_sqrt_information`
            times ``noise_px``; a zero row for a component not measured). The residual is
            ``sqrt(weight) whiten (uv - projection)``.
        hold: ``None`` or ``(P, 3)``: NaN where a target's coordinate moves with the model,
            else the value it is held at (a coordinate the observations do not determine:
            its motion and rest position are no unknowns of the fit).
        K, dist, pose0, intr0: the calibration (pose as rvec, tvec; intrinsics as fx fy cx cy
            k1 k2 p1 p2 k3).
        prior_sqrt_info: ``(6,)`` the pose prior's ``1/sigma`` (0: no prior).
        intr_sqrt_info: ``(9,)`` the intrinsics prior's ``1/sigma``.
        noise_px: the pixel noise standard deviation the weights assume, px.
    """

    uv: Float[Array, "C T P 2"]
    weight: Float[Array, "C T P"]
    K: Float[Array, "C 3 3"]
    dist: Float[Array, "C 5"]
    pose0: Float[Array, "C 6"]
    prior_sqrt_info: Float[Array, "6"]
    intr0: Float[Array, "C 9"]
    intr_sqrt_info: Float[Array, "9"]
    noise_px: Float[Array, ""]
    time_offsets: bool = eqx.field(static=True)
    free_cameras: bool = eqx.field(static=True)
    free_intrinsics: bool = eqx.field(static=True)
    whiten: Float[Array, "C T P 2 2"] | None = None
    hold: Float[Array, "P 3"] | None = None
    time_axis = 1  # block residuals (C, T, 2)

    @property
    def n_cameras(self) -> int:
        return self.K.shape[0]

    def extra0(self) -> dict:
        extra = {}
        if self.free_cameras:
            extra["pose"] = self.pose0
        if self.time_offsets:
            extra["tau"] = jnp.zeros(self.n_cameras - 1)
        if self.free_intrinsics:
            extra["intr"] = self.intr0
        return extra

    def prior_terms(self) -> tuple:
        out = []
        if self.free_cameras:
            out.append(("pose", self.pose0, self.prior_sqrt_info))
        if self.free_intrinsics:
            out.append(("intr", self.intr0, self.intr_sqrt_info))
        return tuple(out)

    def at(self, extra):
        """``(pose (C, 6), tau (C,), K (C, 3, 3), dist (C, 5))`` at the globals ``extra``."""
        pose = extra["pose"] if self.free_cameras else self.pose0
        tau = jnp.concatenate([jnp.zeros(1), extra["tau"]]) if self.time_offsets else jnp.zeros(self.n_cameras)
        if self.free_intrinsics:
            K, dist = jax.vmap(_intrinsics_matrices)(extra["intr"], self.K)
        else:
            K, dist = self.K, self.dist
        return pose, tau, K, dist

    def block_data(self):
        # (P, C, T, 2), (P, C, T), (P, C, T, 2, 2) or None
        whiten = None if self.whiten is None else jnp.moveaxis(self.whiten, 2, 0)
        return jnp.moveaxis(self.uv, 2, 0), jnp.moveaxis(self.weight, 2, 0), whiten, self.hold

    def block_residual(self, coeffs, poles, extra, data_p):
        """Weighted residuals ``(C, T, 2)`` of one target."""
        pose, tau, K, dist = self.at(extra)
        uv_p, w_p, L_p, hold_p = data_p
        res = []
        for c in range(self.n_cameras):
            X = _held(hold_p, time_basis(poles, self.t + tau[c], self.drift_degree, self.duration) @ coeffs)
            r = _whitened(L_p, c, uv_p[c] - _project(K[c], dist[c], pose[c], X))
            res.append(r * jnp.sqrt(w_p[c])[:, None])
        return jnp.stack(res)

    def _row_scale(self):
        """``(C, T, P, 2)`` squared norms of the whitening rows (1 for plain weights)."""
        if self.whiten is None:
            return jnp.ones(self.uv.shape)
        return jnp.sum(self.whiten**2, axis=-1)

    def rms(self, obs):
        """Weight-normalised RMS pixel residual (px): the plain RMS without robust weights
        (with ``whiten``: the residuals relative to each observation's uncertainty, in
        units of ``noise_px``)."""
        return jnp.sqrt(jnp.sum(obs**2) / jnp.sum(self.weight[..., None] * self._row_scale()))

    def reweighted(self, rms):
        scale = jnp.maximum(rms, NOISE_FREE_PX) / self.noise_px
        return eqx.tree_at(lambda m: (m.weight, m.noise_px), self, (self.weight / scale**2, self.noise_px * scale))

    def n_observations(self):
        return jnp.sum((self.weight[..., None] > 0) & (self._row_scale() > 0)).astype(float)

    def cost_unit(self):
        return self.noise_px**2  # px^2

    def unweighted(self, obs):
        """Residuals ``observed - model`` ``(C, T, P, 2)`` px (NaN where unobserved) from
        ``obs (P, C, T, 2)``; with ``whiten``, along each observation's own axes (``u, v``,
        or along and across a 1-D direction) and NaN for a component not measured."""
        res = np.moveaxis(np.asarray(obs), 0, 2)
        w = np.asarray(self.weight)[..., None] * np.asarray(self._row_scale())
        return np.where(w > 0, res / np.sqrt(np.where(w > 0, w, 1.0)), np.nan)

    def position_information(self, params: Params):
        """``(P, 3, 3)`` information that the weighted observations hold on each target's
        position, at its rest position (the projection Jacobians at ``X0``; the motion
        is small): singular where they leave a direction in space unconstrained (1-D
        observations, e.g. motion along stripes)."""
        pose, _, K, dist = self.at(params.extra)
        X0 = params.local[:, 0, :]  # (P, 3): the offsets lead the coefficients
        jac = jax.vmap(lambda Kc, dc, pc: jax.vmap(jax.jacfwd(lambda x: _project(Kc, dc, pc, x)))(X0))(K, dist, pose)
        L = jnp.ones(self.uv.shape[:3] + (1, 1)) * jnp.eye(2) if self.whiten is None else self.whiten
        info = jnp.einsum("ctp,ctpki,ctpkj->cpij", self.weight, L, L)  # (C, P, 2, 2) summed over time
        return jnp.einsum("cpia,cpij,cpjb->pab", jac, info, jac)

    def normal_blocks(self, params: Params):
        """Gauss–Newton blocks from the separable target Jacobian.

        ``b = J^T r`` with ``r`` the residuals of :meth:`residuals` and ``J = dr/dy``. The
        per-target Jacobian is separable, ``J_p = -P ⊗ B`` (projection Jacobian ``P``
        (2×3) times the time basis ``B``), so ``U``, ``W`` and ``bp`` are formed from ``B``
        and ``P`` without materialising ``J_p``; only ``J_g`` (``T × 2 × d_g`` per camera
        and target) is formed, one target at a time. Equals
        :func:`~vgjax.joint.schur.normal_blocks_autodiff` (tested), several times faster.
        """
        poles = params.poles
        pose, tau, K, dist = self.at(params.extra)
        n, C = poles.shape[0], self.n_cameras
        cols = global_slices(params)
        dg = max(s.stop for s in cols.values())
        basis = lambda pl, tt: time_basis(pl, tt, self.drift_degree, self.duration)  # noqa: E731
        Bs, dBs, dBts = [], [], []
        for c in range(C):
            tc = self.t + tau[c]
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
        intr = intrinsics_vector(K, dist)

        def one(args):
            coeffs, uv_p, w_p, L_p, hold_p = args  # (q, 3), (C, T, 2), (C, T), (C, T, 2, 2) or None, (3,) or None
            q = coeffs.shape[0]
            U = jnp.zeros((q, 3, q, 3))
            W = jnp.zeros((q, 3, dg))
            V = jnp.zeros((dg, dg))
            bp = jnp.zeros((q, 3))
            bg = jnp.zeros(dg)
            for c in range(C):
                X = _held(hold_p, Bs[c] @ coeffs)
                uvh, Jpose, PX, Jintr = project_jac_v(intr[c], K[c], pose[c], X)
                if hold_p is not None:  # a held coordinate does not depend on the coefficients
                    PX = PX * jnp.isnan(hold_p)
                Jpose, PX, Jintr = (_whitened(L_p, c, J) for J in (Jpose, PX, Jintr))
                sw = jnp.sqrt(w_p[c])[:, None, None]
                r = _whitened(L_p, c, uv_p[c] - uvh) * sw[..., 0]  # (T, 2)
                Pw = PX * sw  # (T, 2, 3)
                Jg = jnp.zeros((X.shape[0], 2, dg))
                Jg = Jg.at[:, :, cols["poles"]].set(-jnp.einsum("tia,tkg,ka->tig", Pw, dBs[c], coeffs))
                if self.free_cameras:
                    start = cols["pose"].start + 6 * c
                    Jg = Jg.at[:, :, start:start + 6].set(-Jpose * sw)
                if self.free_intrinsics:
                    start = cols["intr"].start + 9 * c
                    Jg = Jg.at[:, :, start:start + 9].set(-Jintr * sw)
                if self.time_offsets and c > 0:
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

        U, W, Vp, bp, bgp = jax.lax.map(one, (params.local, *self.block_data()))
        V, bg = add_priors(self, params, jnp.sum(Vp, axis=0), jnp.sum(bgp, axis=0))
        return U, W, V, bp, bg


def _held(hold_p, X):
    """``X (T, 3)`` with the coordinates that ``hold_p (3,)`` holds (not NaN) at their values."""
    return X if hold_p is None else jnp.where(jnp.isnan(hold_p), X, hold_p)


def _whitened(L_p, c, a):
    """``a (T, 2, ...)`` of camera ``c`` times its observations' whitening ``L_p[c] (T, 2, 2)``
    (unchanged where the model has none)."""
    return a if L_p is None else jnp.einsum("tij,tj...->ti...", L_p[c], a)


# -- the channels are the motion ---------------------------------------------------------
def channel_blocks(channel_shape) -> tuple[int, int]:
    """``(P, k)`` blocks of a channel shape: the last axis groups channels (one block of
    ``k``), a flat ``(M,)`` is ``M`` blocks of 1."""
    if len(channel_shape) == 1:
        return channel_shape[0], 1
    return int(np.prod(channel_shape[:-1])), channel_shape[-1]


class Signals(Observation):
    """Channels that measure the motion directly: ``y_pa(t) = x_pa(t) + noise``.

    Accelerometers, strain gauges, triangulated displacements ``(T, P, 3)``, or one
    camera's image-plane positions ``(T, P, 2)``. The blocks are groups of ``k`` channels
    (the last axis of ``(T, ..., k)``; ``k = 1`` for ``(T, M)``) that share no parameter
    but the poles. Each channel has its own noise level (``shared_noise``: one level for
    all, as for the two pixel axes of one camera). The model owns no global parameter
    beyond the poles.

    Attributes:
        y: ``(T, P, k)`` samples, 0 where missing. weight: ``(T, P, k)`` ``1/noise^2``
            where observed, else 0. noise: ``(P, k)`` the noise standard deviations the
            weights assume, in the data's units. floor: ``(P, k)`` the level below which
            a channel counts as noise-free (1e-9 of its spread).
        shared_noise: one noise level for every channel (static).
    """

    y: Float[Array, "T P k"]
    weight: Float[Array, "T P k"]
    noise: Float[Array, "P k"]
    floor: Float[Array, "P k"]
    shared_noise: bool = eqx.field(static=True)

    def block_data(self):
        return jnp.moveaxis(self.y, 1, 0), jnp.moveaxis(self.weight, 1, 0)  # (P, T, k) each

    def block_residual(self, coeffs, poles, extra, data_p):
        """Weighted residuals ``(T, k)`` of one channel group."""
        y_p, w_p = data_p
        return (y_p - time_basis(poles, self.t, self.drift_degree, self.duration) @ coeffs) * jnp.sqrt(w_p)

    def rms(self, obs):
        """RMS residual per channel ``(P, k)`` in the data's units (the shared value with ``shared_noise``)."""
        num, den = jnp.sum(obs**2, axis=1), jnp.sum(self.weight, axis=0)  # obs (P, T, k)
        if self.shared_noise:
            return jnp.broadcast_to(jnp.sqrt(jnp.sum(num) / jnp.sum(den)), num.shape)
        return jnp.sqrt(num / jnp.maximum(den, jnp.finfo(den.dtype).tiny))

    def reweighted(self, rms):
        noise = jnp.maximum(rms, self.floor)
        scale = noise / self.noise
        return eqx.tree_at(lambda m: (m.weight, m.noise), self, (self.weight / scale[None] ** 2, noise))

    def n_observations(self):
        return jnp.sum(self.weight > 0).astype(float)

    def unweighted(self, obs):
        """Residuals ``observed - model`` ``(T, P, k)`` (NaN where missing) from ``obs (P, T, k)``."""
        res = np.moveaxis(np.asarray(obs), 0, 1)
        w = np.asarray(self.weight)
        return np.where(w > 0, res / np.sqrt(np.where(w > 0, w, 1.0)), np.nan)
