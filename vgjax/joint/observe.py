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
from dataclasses import dataclass, replace

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from vgjax import validation
from vgjax.camera import image_coordinates, project_points, rodrigues
from vgjax.errors import InputError
from vgjax.joint.motion import Params, pole_derivatives, time_basis, time_basis_uniform
from vgjax.joint.schur import add_priors, global_slices, normal_blocks_autodiff, time_scores_autodiff

__all__ = ["Observation", "Cameras", "Signals", "Prior", "NOISE_FREE_PX", "channel_blocks"]

#: Below this rms (px) camera data count as noise-free: the weighting against the prior is kept.
NOISE_FREE_PX = 1e-6

#: Block-samples (target-frames) per chunk of the structured normal blocks and scores (bounds their
#: per-sample arrays).
CHUNK_SAMPLES = 2**15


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
    :meth:`reweighted`; the rest has defaults (:meth:`normal_blocks` and
    :meth:`time_scores` by autodiff; :class:`Cameras` and :class:`Signals` write faster
    ones, which a subclass that writes its own :meth:`block_residual` does not inherit).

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
        out = {"obs": self.stacked_residuals(params)}
        for key, centre, sqrt_info in self.prior_terms():
            out[f"prior_{key}"] = (params.extra[key] - centre) * sqrt_info
        return out

    def stacked_residuals(self, params: Params):
        """Every block's :meth:`block_residual`, stacked on the block axis (a ``vmap``; a
        subclass may compute them all at once, equal to these)."""
        return jax.vmap(lambda c, d: self.block_residual(c, params.poles, params.extra, d))(params.local,
                                                                                           self.block_data())

    def normal_blocks(self, params: Params):
        """Gauss–Newton blocks ``(U, W, V, bp, bg)`` (:func:`~vgjax.joint.schur.normal_blocks_autodiff`)."""
        return normal_blocks_autodiff(self, params)

    def time_scores(self, params: Params, UiW, d):
        """Each sample time's efficient score ``(T, dg)``
        (:func:`~vgjax.joint.schur.time_scores_autodiff`)."""
        return time_scores_autodiff(self, params, UiW, d)

    def _own_residuals(self, cls) -> bool:
        """Whether :meth:`block_residual` is ``cls``'s own: a subclass that writes its own
        residuals gets the autodiff blocks and scores, not ``cls``'s structured ones."""
        return type(self).block_residual is cls.block_residual

    def _time_chunks(self, n_blocks: int):
        """Time in chunks of about :data:`CHUNK_SAMPLES` block-samples: ``(Tc, starts,
        first_new)``, chunk ``k`` covering frames ``[k Tc, (k + 1) Tc)`` except the last,
        which starts at ``T - Tc`` and counts its frames from ``first_new`` on."""
        T = self.t.shape[0]
        n_chunks = min(T, -(-T * n_blocks // CHUNK_SAMPLES))
        Tc = -(-T // n_chunks)
        starts = np.minimum(np.arange(n_chunks) * Tc, T - Tc)
        return Tc, starts, np.arange(n_chunks) * Tc - starts


def _symmetric_pairs(n: int):
    """``(i, j, pair)``: the ``n(n+1)/2`` index pairs ``i <= j`` and ``pair (n, n)``, the
    position of ``(min, max)`` among them (a symmetric matrix's distinct entries)."""
    i, j = np.triu_indices(n)
    pair = np.zeros((n, n), int)
    pair[i, j] = pair[j, i] = np.arange(i.size)
    return i, j, pair


def _pair_products(a):
    """``(n(n+1)/2, ...)``: the products ``a_i a_j``, ``i <= j``, of the rows of ``a (n, ...)``
    in :func:`_symmetric_pairs`' order, by static slices (XLA's gather in a fused loop is
    slower)."""
    return jnp.concatenate([a[i:i + 1] * a[i:] for i in range(a.shape[0])])


def _sum_over_chunks(products, starts, first_new):
    """``sum_k products((starts[k], first_new[k]))`` (a pytree of arrays), by a scan."""
    chunks = (jnp.asarray(starts), jnp.asarray(first_new))
    products = jax.jit(products)  # its trace for the shapes below is the scan's: traced once
    zeros = jax.eval_shape(products, (chunks[0][0], chunks[1][0]))
    zeros = jax.tree_util.tree_map(lambda a: jnp.zeros(a.shape, a.dtype), zeros)
    return jax.lax.scan(lambda acc, chunk: (jax.tree_util.tree_map(jnp.add, acc, products(chunk)), None), zeros,
                        chunks)[0]


def _scores_over_chunks(scores, starts, first_new, T: int):
    """``(T, dg)`` from ``scores(chunk) (Tc, dg)`` of each chunk (a scan; a frame that two
    chunks hold weighs 0 in the later one)."""
    e = jax.lax.scan(lambda _, chunk: (None, scores(chunk)), None, (jnp.asarray(starts), jnp.asarray(first_new)))[1]
    return jnp.zeros((T, e.shape[-1])).at[starts[:, None] + np.arange(e.shape[1])].add(e)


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
        dt: ``None`` or the sampling interval (s, static) where the sample times are uniform,
            ``t_k = t_0 + k dt`` (checked on construction): the time basis then needs few
            cosines and sines and uses only ``t_0``. Other times: :meth:`with_times`.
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
    dt: float | None = eqx.field(static=True, default=None)
    time_axis = 1  # block residuals (C, T, 2)

    def __check_init__(self):
        if self.dt is None or validation.is_traced(self.t):
            return
        t = np.asarray(self.t)
        off = np.max(np.abs(t - (t[0] + np.arange(t.size) * self.dt)), initial=0.0)
        if off > 1e-6 * self.dt + 8 * np.finfo(float).eps * np.max(np.abs(t), initial=0.0):
            raise InputError(f"Cameras: t must be uniform sample times t_k = t_0 + k dt ({self.dt:g} s apart) "
                             f"where dt is given; they are up to {off:g} s off that grid (other times: "
                             "Cameras.with_times)")

    def with_times(self, t) -> "Cameras":
        """This model at the sample times ``t (T,)`` s, any spacing (the direct time basis,
        ``dt = None``): how to set other times (``eqx.tree_at`` cannot change :attr:`dt`,
        and a model whose times leave ``dt``'s grid would use the grid's)."""
        return replace(self, t=t, dt=None)

    @property
    def n_cameras(self) -> int:
        return self.K.shape[0]

    def _basis(self, poles, t, block: int | None = None):
        """The time basis ``(count, q)`` at the times ``t (count,)`` s: by the angle-addition
        formulas (:func:`time_basis_uniform`, in blocks of ``block`` samples) where the
        samples are uniform (:attr:`dt`), else directly (:func:`time_basis`)."""
        if self.dt is None:
            return time_basis(poles, t, self.drift_degree, self.duration)
        return time_basis_uniform(poles, t[0], self.dt, t.shape[0], self.drift_degree, self.duration, block=block)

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
            X = _held(hold_p, self._record_basis(poles, tau[c]) @ coeffs)
            r = _whitened(L_p, c, uv_p[c] - _project(K[c], dist[c], pose[c], X))
            res.append(r * jnp.sqrt(w_p[c])[:, None])
        return jnp.stack(res)

    def stacked_residuals(self, params: Params):
        """:meth:`block_residual` of every target ``(P, C, T, 2)``, per camera for all
        targets at once: one product of all coefficients ``(3P, q)`` with the time basis
        ``(q, T)`` (per target it would have 3 columns, a slow matrix product), the rigid
        motion as unrolled sums (as :meth:`_chunk_jacobians`), time last."""
        if not self._own_residuals(Cameras):
            return super().stacked_residuals(params)
        pose, tau, K, dist = self.at(params.extra)
        (P, q), T = params.local.shape[:2], self.t.shape[0]
        coeffs = jnp.swapaxes(params.local, 1, 2).reshape(3 * P, q)
        res = []
        for c, R in enumerate(jax.vmap(rodrigues)(pose[:, :3])):
            X = (coeffs @ self._record_basis(params.poles, tau[c]).T).reshape(P, 3, T)
            if self.hold is not None:
                X = _held(self.hold[:, :, None], X)
            Xc = [sum(R[j, b] * X[:, b] for b in range(3)) + pose[c, 3 + j] for j in range(3)]
            r = jnp.moveaxis(self.uv[c], 0, 1) - jnp.stack(image_coordinates(K[c], dist[c], *Xc), -1)  # (P, T, 2)
            if self.whiten is not None:
                r = jnp.einsum("tpij,ptj->pti", self.whiten[c], r)
            res.append(r * jnp.sqrt(self.weight[c]).T[..., None])
        return jnp.stack(res, axis=1)

    def _record_basis(self, poles, tau_c):
        """The time basis ``(T, q)`` at one camera's sample times (its time offset ``tau_c``
        s added; :meth:`_basis`, in blocks of about ``sqrt(T)`` samples on a uniform grid)."""
        return self._basis(poles, self.t + tau_c, block=int(np.ceil(np.sqrt(self.t.shape[0]))))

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

    def _per_camera(self, params: Params):
        """What :meth:`_chunk_jacobians` needs of each camera, stacked over cameras: index,
        time offset, rotation, its derivative by the rotation vector, translation, ``K``
        and the intrinsics vector."""
        pose, tau, K, dist = self.at(params.extra)
        rvec = pose[:, :3]
        return (jnp.arange(self.n_cameras), tau, jax.vmap(rodrigues)(rvec), jax.vmap(jax.jacfwd(rodrigues))(rvec),
                pose[:, 3:], K, intrinsics_vector(K, dist))

    def _chunk_jacobians(self, params: Params, cam, chunk, Tc: int):
        """One camera's weighted per-sample Jacobians over ``Tc`` frames from ``chunk = (s,
        first_new)`` (frames before ``s + first_new`` weigh 0), time last: its time basis
        ``B (q, Tc)``, ``PX = sqrt(w) d pixels / d X (2, 3, P, Tc)`` (whitened; a held
        coordinate's column kept: :meth:`_coefficient_mask` drops it on the coefficients'
        side) and, per pixel row, ``Y (m + 1, P, Tc)``: ``-J`` by the camera's globals other
        than the poles and its pose (intrinsics, time offset) and ``-r`` last; and the
        camera's sample times ``(Tc,)``, s (its time offset included). The poles' and the
        pose's columns are recombinations of the local ones (:func:`_pole_recombination`,
        :meth:`_pose_recombination`), never formed per sample. The small contractions are
        unrolled sums, which XLA fuses into one pass (einsum would make them batched
        products of 3-vectors)."""
        poles, coeffs = params.poles, params.local  # coeffs (P, q, 3)
        free = None if self.hold is None else jnp.isnan(self.hold).T[:, :, None]  # (3, P, 1) moves with the model
        c, tau_c, R_c, _, t_c, K_c, intr_c = cam
        s, new = chunk
        time_c = jax.lax.dynamic_slice_in_dim(self.t, s, Tc) + tau_c
        basis = lambda d: self._basis(poles, time_c + d).T  # noqa: E731
        if self.time_offsets:
            B, dBt = jax.jvp(basis, (0.0,), (1.0,))  # (q, Tc) each
        else:
            B = basis(0.0)
        data = lambda a: jax.lax.dynamic_slice_in_dim(a[c], s, Tc)  # noqa: E731  (Tc, P, ...)
        sw = jnp.sqrt(data(self.weight).T * (jnp.arange(Tc) >= new))  # (P, Tc)
        image = lambda intr, x: jnp.stack(image_coordinates(*_intrinsics_matrices(intr, K_c), *x))  # noqa: E731
        X = jnp.einsum("pia,it->apt", coeffs, B)  # (3, P, Tc)
        if free is not None:
            X = jnp.where(free, X, self.hold.T[:, :, None])
        Xc = sum(R_c[:, b, None, None] * X[b] for b in range(3)) + t_c[:, None, None]
        uvh, d_image = jax.linearize(lambda x: image(intr_c, x), Xc)  # pixels (2, P, Tc)
        G = jnp.stack([d_image(jnp.zeros_like(Xc).at[j].set(1.0)) for j in range(3)], axis=1) * sw  # d / d Xc
        PX = sum(G[:, j, None] * R_c[j][None, :, None, None] for j in range(3))  # d pixels / d X (2, 3, P, Tc)
        Y = []
        if self.free_intrinsics:
            _, d_intr = jax.linearize(lambda i: image(i, Xc), intr_c)
            Y.append(jnp.stack([d_intr(jnp.eye(9)[j]) for j in range(9)], axis=1) * sw)
        if self.time_offsets:
            dX_t = jnp.einsum("pia,it->apt", coeffs, dBt)  # (3, P, Tc)
            if free is not None:  # a held coordinate does not move
                dX_t = dX_t * free
            Y.append(sum(PX[:, a] * dX_t[a] for a in range(3))[:, None] * (c > 0))
        Y.append(((uvh - data(self.uv).transpose(2, 1, 0)) * sw)[:, None])  # -r
        Y = [jnp.concatenate([y[k] for y in Y]) for k in range(2)]  # per pixel row (m + 1, P, Tc)
        if self.whiten is not None:  # whitening: rows L_t times the rows of P_t and Y_t
            L = data(self.whiten).transpose(2, 3, 1, 0)  # (2, 2, P, Tc)
            PX = L[:, 0, None] * PX[0][None] + L[:, 1, None] * PX[1][None]
            Y = [L[k, 0] * Y[0] + L[k, 1] * Y[1] for k in range(2)]
        return B, PX, Y, time_c

    def _coefficient_mask(self, P: int, q: int):
        """``(P, q, 3)``: 1 where a target's coefficient moves its motion, 0 for a held
        coordinate's (:attr:`hold`)."""
        free = jnp.ones((P, 3)) if self.hold is None else jnp.isnan(self.hold).astype(float)
        return jnp.broadcast_to(free[:, None, :], (P, q, 3))

    def _pole_columns(self, params: Params):
        """``G (P, q, 3, 2n)``: :func:`_pole_recombination` per target, coefficient and pole,
        a held coordinate's rows 0 (its motion has no poles)."""
        P, q = params.local.shape[:2]
        return jnp.transpose(_pole_recombination(params), (2, 3, 1, 0)) * self._coefficient_mask(P, q)[..., None]

    def _pose_recombination(self, params: Params, R, dR):
        """``H (C, P, q, 3, 6)`` (``(C, P, q, 3, 0)`` with the cameras fixed) from the cameras'
        rotations ``R (C, 3, 3)`` and their derivatives by the rotation vector ``dR (C, 3, 3,
        3)`` (:meth:`_per_camera`'s): camera ``c``'s
        derivative of target ``p``'s pixels by its pose (rvec, tvec) is ``sum_(i, a) PX_a
        B_i H[c, p, i, a]``, the local Jacobian's columns recombined (``PX`` of
        :meth:`_chunk_jacobians`). With ``Xc = R X + t``: ``d Xc / d t_m = e_m`` and ``d Xc /
        d rvec_l = dR_l X``, and ``d pixels / d Xc = PX R^T``, so ``H`` holds ``R^T`` in the
        constant basis function's rows (``i = 0``) and ``R^T dR_l c_pi`` (the target's
        coefficients ``c_pi (3,)``, a held coordinate's as its value in the constant row)."""
        C, (P, q) = self.n_cameras, params.local.shape[:2]
        if not self.free_cameras:
            return jnp.zeros((C, P, q, 3, 0))
        constant = (jnp.arange(q) == 0)[:, None]  # (q, 1) the basis' constant function
        coeffs = params.local
        if self.hold is not None:
            coeffs = jnp.where(jnp.isnan(self.hold)[:, None], coeffs, constant * jnp.nan_to_num(self.hold)[:, None])
        rot = jnp.einsum("cja,cjbl,pib->cpial", R, dR, coeffs)  # (C, P, q, 3, 3)
        trans = jnp.broadcast_to(constant[..., None] * jnp.swapaxes(R, 1, 2)[:, None, None], rot.shape)
        return jnp.concatenate([rot, trans], axis=-1)

    def normal_blocks(self, params: Params):
        """Gauss–Newton blocks from the separable target Jacobian, by matrix products
        over time.

        ``b = J^T r`` with ``r`` the residuals of :meth:`residuals` and ``J = dr/dy``. The
        local part of a target's Jacobian is separable, ``J_p = -P ⊗ B`` (projection
        Jacobian ``P`` (2×3) times the time basis ``B``), and a camera's rows depend on
        the poles and that camera's own globals only (pose, intrinsics, time offset). So
        for each camera and target, with ``M_t = P_t^T P_t`` and ``Y_t = -[J_c, r]_t``
        (2 × (m + 1); ``J_c`` the rows' derivatives by the camera's ``m`` globals other
        than the poles and its pose: intrinsics, time offset),

            ``U = sum_t B_t B_t^T ⊗ M_t``,  ``[W, bp] = sum_t B_t ⊗ P_t^T Y_t``,
            ``[V, bg] = sum_t Y_t^T Y_t``

        are products with time as the contracted axis; ``J_p`` is never formed. The
        poles' columns are not formed per sample either: the motion's derivative by a
        pole is ``t`` times the motion of other coefficients (``d B_t / d pole_k = t D_k
        B_t`` with a constant ``D_k``, :func:`~vgjax.joint.motion.pole_derivatives`), so
        ``J_pole,t = t (P_t ⊗ B_t) G`` with ``G (3q, 2n)`` from the target's coefficients,
        and the poles' blocks follow from the time-weighted products ``U^(k) = sum_t t^k
        B_t B_t^T ⊗ M_t`` (``k = 1, 2``) and ``sum_t t B_t ⊗ P_t^T Y_t``: ``W_poles = U^(1)
        G``, ``V_poles = sum_p G^T U^(2) G``, ``V_poles,c = sum_p G^T sum_t t B_t ⊗ P_t^T
        Y_t`` (``t`` the camera's sample times, its time offset included). A camera's pose
        columns are recombinations of the local ones too (``J_pose,t = (P_t ⊗ B_t) H`` with
        ``H (3q, 6)`` from the target's coefficients and the camera's rotation,
        :meth:`_pose_recombination`), so ``W_pose = U^(0) H``, ``V_pose = sum_p H^T U^(0) H``,
        ``V_poles,pose = sum_p G^T U^(1) H`` and ``bg_pose = H^T bp``, each camera's own ``U``
        before the sum over cameras; ``Y_t`` keeps only the intrinsics', the time offset's and
        the residual's columns (one column with the cameras' intrinsics fixed and no time
        offsets, the default). A held coordinate's rows of ``P_t`` are kept in the products
        and its coefficients' rows and columns dropped after them (its pose derivative
        stays). A camera's time basis is the same for all its targets, so each product runs
        over all targets at once: ``U`` from the ``q(q+1)/2`` distinct products ``B_i B_j``
        against the six distinct entries of each target's ``M_t``, ``[W, bp]`` from ``B`` against every
        target's ``P_t^T Y_t``, ``[V, bg]`` from the targets' ``Y_t`` stacked. Time runs in
        chunks of about :data:`CHUNK_SAMPLES` target-frames (a scan), which bounds the
        memory of the per-sample arrays (``(m + 1)`` columns per target and frame;
        :meth:`_chunk_jacobians`). Equals :func:`~vgjax.joint.schur.normal_blocks_autodiff`
        (tested).
        """
        if not self._own_residuals(Cameras):
            return super().normal_blocks(params)
        C, P, q = self.n_cameras, params.local.shape[0], params.local.shape[1]
        n2 = params.poles.size  # the poles' 2n columns lead each camera's globals
        index = self._camera_columns(params)  # (C, 2n + m) each camera's globals in the global vector
        dg = max(s.stop for s in global_slices(params).values())
        pair, entry = _symmetric_pairs(q)[2], _symmetric_pairs(3)[2]
        Tc, starts, first_new = self._time_chunks(P)

        def chunk_products(cam, chunk):
            """One camera's products over one chunk of frames: ``Uu (3, q(q+1)/2, 6P)`` (the
            powers 0, 1, 2 of time), ``cross (2, q, 3 (m + 1) P)`` (powers 0, 1) and ``YY (m + 1,
            m + 1)``."""
            B, PX, Y, time_c = _camera_chunk_jacobians(self, params, cam, chunk, Tc)
            Y = jnp.stack(Y)  # (2, m + 1, P, Tc)
            M = (_pair_products(PX[0]) + _pair_products(PX[1])).reshape(-1, Tc)  # (6P, Tc) the distinct entries of M_t
            Uu = _time_weighted(_pair_products(B), time_c, 3) @ M.T
            N = (PX[0][:, None] * Y[0][None] + PX[1][:, None] * Y[1][None]).reshape(-1, Tc)  # (3 (m + 1) P, Tc)
            cross = _time_weighted(B, time_c, 2) @ N.T
            Y = Y.reshape(2, Y.shape[1], -1)
            return Uu.reshape(3, -1, 6 * P), cross.reshape(2, q, -1), Y[0] @ Y[0].T + Y[1] @ Y[1].T

        cams = self._per_camera(params)
        # (C, 3, q(q+1)/2, 6P), (C, 2, q, 3 (m + 1) P), (C, m + 1, m + 1)
        Uu, cross, YY = jax.lax.map(lambda cam: _sum_over_chunks(lambda ch: chunk_products(cam, ch), starts, first_new),
                                    cams)
        U = jnp.moveaxis(Uu.reshape(C, 3, -1, 6, P)[:, :, pair[:, None, :, None], entry[None, :, None, :]], -1, 2)
        U = U.reshape(C, 3, P, 3 * q, 3 * q)  # per camera sum_t t^k B_t B_t^T ⊗ M_t, held coordinates' rows kept
        m1 = YY.shape[-1]
        cross = jnp.moveaxis(cross.reshape(C, 2, q, 3, m1, P), -1, 2).reshape(C, 2, P, 3 * q, m1)
        free = self._coefficient_mask(P, q).reshape(P, 3 * q)
        G = self._pole_columns(params).reshape(P, 3 * q, n2)
        H = self._pose_recombination(params, *cams[2:4]).reshape(C, P, 3 * q, -1)  # J_pose = (P ⊗ B) H
        mp = H.shape[-1]
        # each camera's own columns (its pose, then those of Y) against the local ones, times t^0 and t^1
        own = jnp.concatenate([jnp.einsum("ckpij,cpjl->ckpil", U[:, :2], H), cross], axis=-1)  # (C, 2, P, 3q, m + 1)
        own_own = jnp.einsum("cpil,cpin->cln", H, own[:, 0])  # (C, mp, m + 1) the pose's rows
        own_own = jnp.concatenate([own_own, jnp.concatenate([jnp.swapaxes(own_own[..., mp:], 1, 2), YY], -1)], 1)
        own_poles = jnp.einsum("pik,cpin->ckn", G, own[:, 1])  # (C, 2n, m + 1)
        U = jnp.sum(U, axis=0) * free[:, :, None] * free[:, None, :]
        own_local = own[:, 0] * free[:, :, None]
        W_poles = U[1] @ G
        V_poles = jnp.einsum("pik,pij,pjl->kl", G, U[2], G)
        cols = index[:, n2:]  # (C, m) the globals other than the poles
        W = jnp.zeros((P, 3 * q, dg)).at[:, :, index[0, :n2]].add(W_poles)
        W = W.at[:, :, cols.reshape(-1)].add(jnp.moveaxis(own_local[..., :-1], 0, 2).reshape(P, 3 * q, -1))
        V = jnp.zeros((dg, dg)).at[index[0, :n2, None], index[0, None, :n2]].add(V_poles)
        V_pc = jnp.zeros((dg, dg)).at[index[0, :n2, None, None], cols[None, :, :]].add(
            jnp.moveaxis(own_poles[..., :-1], 0, 1))
        V = V + V_pc + V_pc.T
        V = V.at[cols[:, :, None], cols[:, None, :]].add(own_own[:, :-1, :-1])
        bg = jnp.zeros(dg).at[index[0, :n2]].add(jnp.sum(own_poles[..., -1], axis=0))
        bg = bg.at[cols].add(own_own[:, :-1, -1])
        V, bg = add_priors(self, params, V, bg)
        return U[0], W, V, jnp.sum(own_local[..., -1], axis=0), bg

    def time_scores(self, params: Params, UiW, d):
        """Each frame's efficient score ``e_t = d * sum_p J_gpt^T r_pt - sum_p (J_lpt^T r_pt)^T
        (U_p^-1 W_p)`` ``(T, dg)`` from the per-sample Jacobians of :meth:`_chunk_jacobians`,
        by products over the targets: ``J_lpt^T r_pt = B_t ⊗ P_t^T r_t``, so the second term
        is ``sum_i B_it sum_(p, a) (P_t^T r_t)_pa (U_p^-1 W_p)_(i a)``, and the poles' and the
        pose's parts of the first the same sum with ``t G_p`` and ``H`` (:meth:`normal_blocks`)
        in place of ``U_p^-1 W_p``. Equals :func:`~vgjax.joint.schur.time_scores_autodiff`
        (tested)."""
        if not self._own_residuals(Cameras):
            return super().time_scores(params, UiW, d)
        P, q = params.local.shape[:2]
        T, dg = self.t.shape[0], UiW.shape[-1]
        index = self._camera_columns(params)
        poles, n2 = index[0, :params.poles.size], params.poles.size
        Tc, starts, first_new = self._time_chunks(P)
        UiWG = jnp.concatenate([UiW.reshape(P, q, 3, dg) * self._coefficient_mask(P, q)[..., None],
                                self._pole_columns(params)], axis=-1)  # (P, q, 3, dg + 2n)
        cams = self._per_camera(params)

        def chunk_scores(cam, own_c, H_c, chunk):
            B, PX, Y, time_c = _camera_chunk_jacobians(self, params, cam, chunk, Tc)
            n = PX[0] * Y[0][-1] + PX[1] * Y[1][-1]  # (3, P, Tc) P^T r
            g = jnp.sum(Y[0][:-1] * Y[0][-1] + Y[1][:-1] * Y[1][-1], axis=1)  # (m', Tc) J^T r of Y's globals
            local = jnp.einsum("it,tig->tg", B, jnp.einsum("apt,piag->tig", n, jnp.concatenate([UiWG, H_c], -1)))
            own = jnp.concatenate([local[:, dg + n2:], g.T], axis=-1)  # (Tc, m) the pose's, then Y's
            own = jnp.zeros((Tc, dg)).at[:, own_c].add(own).at[:, poles].add(local[:, dg:dg + n2] * time_c[:, None])
            return own * d - local[:, :dg]

        e = jax.lax.map(lambda a: _scores_over_chunks(lambda ch: chunk_scores(*a, ch), starts, first_new, T),
                        (cams, jnp.asarray(index[:, n2:]), self._pose_recombination(params, *cams[2:4])))
        return jnp.sum(e, axis=0)

    def _camera_columns(self, params: Params) -> np.ndarray:
        """``(C, 2n + m)`` where each camera's globals sit in the global vector: the poles
        (``2n``, the same for every camera), then its ``m`` own: its pose (rvec, tvec), its
        intrinsics, its time offset (camera 0 has none: its column is zero and points at
        camera 1's)."""
        cols, C = global_slices(params), self.n_cameras
        poles = np.arange(cols["poles"].start, cols["poles"].stop)
        parts = [np.broadcast_to(poles, (C, poles.size))]
        if self.free_cameras:
            parts.append(cols["pose"].start + 6 * np.arange(C)[:, None] + np.arange(6))
        if self.free_intrinsics:
            parts.append(cols["intr"].start + 9 * np.arange(C)[:, None] + np.arange(9))
        if self.time_offsets:
            parts.append(cols["tau"].start + np.maximum(np.arange(C) - 1, 0)[:, None])
        return np.concatenate(parts, axis=1)


def _held(hold_p, X):
    """``X`` with the coordinates that ``hold_p`` holds (not NaN) at their values: ``X (T,
    3)`` and ``hold_p (3,)``, or any shapes that broadcast."""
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


#: :meth:`Cameras._chunk_jacobians` as a function of its own: JAX keeps a jitted function's
#: trace per argument types, so :meth:`~Cameras.normal_blocks` and :meth:`~Cameras.time_scores`
#: in one program (the solve's statistics) trace the per-sample Jacobians once between them
#: (the same program: XLA inlines the call).
_camera_chunk_jacobians = jax.jit(lambda model, params, cam, chunk, Tc: model._chunk_jacobians(params, cam, chunk, Tc),
                                  static_argnums=4)


def _time_weighted(a, time, powers: int):
    """``[a, t a, t^2 a, ...]`` (``powers`` of them) stacked on the first axis, ``a (k, Tc)``
    against the sample times ``t (Tc,)``: the rows whose products over time give a block and
    its time-weighted copies (the poles' blocks, :func:`_pole_recombination`)."""
    return jnp.concatenate([a * time**k for k in range(powers)])


def _pole_recombination(params: Params):
    """``G (2n, k, P, q)``: the derivative of block ``p``'s motion component ``a`` by pole
    ``l`` is ``t sum_i G[l, a, p, i] B_i(t)`` (the basis' pole derivatives are ``t`` times a
    constant recombination of the basis: :func:`~vgjax.joint.motion.pole_derivatives` of
    each basis function at ``t = 1``)."""
    q = params.local.shape[1]
    return pole_derivatives(params.poles, 1.0, jnp.eye(q)[:, None, :], jnp.moveaxis(params.local, 0, -1)[..., None])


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

    def _chunk_jacobians(self, params: Params, chunk, Tc: int):
        """The weighted per-sample Jacobians over ``Tc`` samples from ``chunk = (s,
        first_new)`` (samples before ``s + first_new`` weigh 0), time last: the time basis
        ``B (q, Tc)``, ``sqrt(w) (P, k, Tc)`` (``J_l = -sqrt(w) B`` per channel), ``-r (P, k,
        Tc)`` (the poles' columns are ``t`` times a recombination of the local ones:
        :func:`_pole_recombination`) and the sample times ``(Tc,)``, s."""
        s, new = chunk
        time = jax.lax.dynamic_slice_in_dim(self.t, s, Tc)
        B = time_basis(params.poles, time, self.drift_degree, self.duration).T  # (q, Tc)
        data = lambda a: jax.lax.dynamic_slice_in_dim(a, s, Tc).transpose(1, 2, 0)  # noqa: E731  (P, k, Tc)
        sw = jnp.sqrt(data(self.weight) * (jnp.arange(Tc) >= new))
        return B, sw, (jnp.einsum("pia,it->pat", params.local, B) - data(self.y)) * sw, time

    def normal_blocks(self, params: Params):
        """Gauss–Newton blocks by products over time, all blocks at once: with
        ``r = sqrt(w) (y - B^T c)`` a channel's local Jacobian is ``-sqrt(w) B``, so
        ``U_p = sum_t w_pt B_t B_t^T`` per channel (from the ``q(q+1)/2`` distinct products
        ``B_i B_j``) and ``bp = -sum_t B_t sqrt(w) r_t``. The poles' columns are ``t`` times a
        recombination of the local ones (``J_pole,t = t J_l,t G``, ``G (q, 2n)`` per channel
        from its coefficients, :func:`_pole_recombination`), so ``W = U^(1) G``, ``V = sum G^T
        U^(2) G`` and ``bg = -sum G^T sum_t t B_t sqrt(w) r_t`` from the time-weighted ``U^(k)
        = sum_t t^k w_pt B_t B_t^T``; no per-sample pole column is formed (time in chunks of
        about :data:`CHUNK_SAMPLES` block-samples). Equals
        :func:`~vgjax.joint.schur.normal_blocks_autodiff` (tested)."""
        if not self._own_residuals(Signals):
            return super().normal_blocks(params)
        P, q, k = params.local.shape
        pair = _symmetric_pairs(q)[2]
        Tc, starts, first_new = self._time_chunks(P)

        def chunk_products(chunk):
            """``Uu (3, q(q+1)/2, P k)`` (the powers 0, 1, 2 of time) and ``cross (2, q, P k)``
            (powers 0, 1)."""
            B, sw, r, time = self._chunk_jacobians(params, chunk, Tc)
            Uu = _time_weighted(_pair_products(B), time, 3) @ (sw**2).reshape(-1, Tc).T
            cross = _time_weighted(B, time, 2) @ (r * sw).reshape(-1, Tc).T
            return Uu.reshape(3, -1, P * k), cross.reshape(2, q, P * k)

        Uu, cross = _sum_over_chunks(chunk_products, starts, first_new)
        U0, U1, U2 = Uu[:, pair].reshape(3, q, q, P, k)  # sum_t t^j w B_t B_t^T per channel
        cross = cross.reshape(2, q, P, k)
        G = _pole_recombination(params)  # (2n, k, P, q)
        U = jnp.moveaxis(U0, (2, 3), (0, 2))[..., None] * jnp.eye(k)[:, None]  # (P, q, k, q, k)
        W = jnp.einsum("ijpa,lapj->pial", U1, G).reshape(P, q * k, -1)
        V = jnp.einsum("lapi,ijpa,mapj->lm", G, U2, G)
        V, bg = add_priors(self, params, V, jnp.einsum("lapi,ipa->l", G, cross[1]))
        return U.reshape(P, q * k, q * k), W, V, jnp.moveaxis(cross[0], 0, 1).reshape(P, q * k), bg

    def time_scores(self, params: Params, UiW, d):
        """Each sample's efficient score ``(T, dg)`` from the per-sample Jacobians of
        :meth:`_chunk_jacobians` (``J_lpt^T r_pt = B_t sqrt(w_pt) r_pt`` per channel, and
        ``J_pole,t^T r_t`` the same sum with ``t G`` in place of ``U^-1 W``). Equals
        :func:`~vgjax.joint.schur.time_scores_autodiff` (tested)."""
        if not self._own_residuals(Signals):
            return super().time_scores(params, UiW, d)
        P, q, k = params.local.shape
        Tc, starts, first_new = self._time_chunks(P)
        dg = UiW.shape[-1]  # the 2n poles
        UiWG = jnp.concatenate([UiW.reshape(P, q, k, dg), jnp.transpose(_pole_recombination(params), (2, 3, 1, 0))],
                               axis=-1)

        def chunk_scores(chunk):
            B, sw, r, time = self._chunk_jacobians(params, chunk, Tc)
            s = jnp.einsum("it,tig->tg", B, jnp.einsum("pat,piag->tig", r * sw, UiWG))  # (Tc, dg + 2n)
            return s[:, dg:] * time[:, None] * d - s[:, :dg]

        return _scores_over_chunks(chunk_scores, starts, first_new, self.t.shape[0])

    def unweighted(self, obs):
        """Residuals ``observed - model`` ``(T, P, k)`` (NaN where missing) from ``obs (P, T, k)``."""
        res = np.moveaxis(np.asarray(obs), 0, 1)
        w = np.asarray(self.weight)
        return np.where(w > 0, res / np.sqrt(np.where(w > 0, w, 1.0)), np.nan)
