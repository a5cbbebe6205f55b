"""N-view linear triangulation, jit-compiled and vectorised over points and frames.

Each camera that sees a point gives the two linear equations of the seed paper
(Xu et al. 2014, Sec. 1.1; Hartley & Zisserman, *Multiple View Geometry*, 12.2) in
normalised, undistorted coordinates ``(x, y)``::

    (x r3 - r1) . X = t1 - x t3,     (y r3 - r2) . X = t2 - y t3

Their least-squares solution comes from the 3×3 normal equations, summed over the
cameras and solved in closed form. Everything is written element-wise over
structure-of-arrays inputs, which XLA fuses into one pass over memory: no per-point SVD
and no batched small-matrix solve. Optional Gauss–Newton steps then minimise the
reprojection error (in pixels, focal-length weighted) from that start.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from vgjax import _checks
from vgjax.camera import Camera, rodrigues
from vgjax.camera import undistort as undistort_normalized
from vgjax.errors import InputError

__all__ = ["triangulate", "triangulation_angle"]


def _solve_sym3(m00, m01, m02, m11, m12, m22, b0, b1, b2, ok=None):
    """Closed-form solve of a symmetric 3×3 system, element-wise; also returns the determinant.

    Where ``ok`` is False, or the matrix is numerically singular, the solution is NaN.
    """
    c00 = m11 * m22 - m12 * m12
    c01 = m02 * m12 - m01 * m22
    c02 = m01 * m12 - m02 * m11
    c11 = m00 * m22 - m02 * m02
    c12 = m01 * m02 - m00 * m12
    c22 = m00 * m11 - m01 * m01
    det = m00 * c00 + m01 * c01 + m02 * c02
    trace = m00 + m11 + m22
    good = jnp.abs(det) > 1e-14 * trace**3
    if ok is not None:
        good = good & ok
    inv = jnp.where(good, 1.0 / det, jnp.nan)
    x0 = (c00 * b0 + c01 * b1 + c02 * b2) * inv
    x1 = (c01 * b0 + c11 * b1 + c12 * b2) * inv
    x2 = (c02 * b0 + c12 * b1 + c22 * b2) * inv
    return x0, x1, x2, det


def _accumulate(R, t, x, y, w, X=None):
    """Normal-equation terms of the linear (``X is None``) or Gauss–Newton problem.

    ``R (C,3,3)``, ``t (C,3)``; ``x, y, w`` are ``(C, N)``; ``X`` a triple of ``(N,)`` arrays.
    Returns the six unique entries of the normal matrix and the three of the right side.
    """
    m = [0.0] * 6
    b = [0.0] * 3
    for c in range(R.shape[0]):
        r1, r2, r3 = R[c, 0], R[c, 1], R[c, 2]
        xc, yc, wc = x[c], y[c], w[c]
        if X is None:
            rows = [([xc * r3[i] - r1[i] for i in range(3)], t[c, 0] - xc * t[c, 2]),
                    ([yc * r3[i] - r2[i] for i in range(3)], t[c, 1] - yc * t[c, 2])]
        else:
            Xc = [r1[0] * X[0] + r1[1] * X[1] + r1[2] * X[2] + t[c, 0],
                  r2[0] * X[0] + r2[1] * X[1] + r2[2] * X[2] + t[c, 1],
                  r3[0] * X[0] + r3[1] * X[1] + r3[2] * X[2] + t[c, 2]]
            iz = 1.0 / Xc[2]
            px, py = Xc[0] * iz, Xc[1] * iz
            # d(px)/dX = (r1 - px r3)/Z ; residual = observed - predicted
            rows = [([(r1[i] - px * r3[i]) * iz for i in range(3)], xc - px),
                    ([(r2[i] - py * r3[i]) * iz for i in range(3)], yc - py)]
        for a, rhs in rows:
            m[0] += wc * a[0] * a[0]
            m[1] += wc * a[0] * a[1]
            m[2] += wc * a[0] * a[2]
            m[3] += wc * a[1] * a[1]
            m[4] += wc * a[1] * a[2]
            m[5] += wc * a[2] * a[2]
            b[0] += wc * a[0] * rhs
            b[1] += wc * a[1] * rhs
            b[2] += wc * a[2] * rhs
    return m, b


@functools.partial(jax.jit, static_argnames=("undistort", "refine_steps", "complete"))
def _triangulate_kernel(K, dist, rvec, tvec, uv, *, undistort: bool, refine_steps: int, complete: bool = False):
    """``K (C,3,3)``, ``dist (C,5)``, ``rvec, tvec (C,3)``; ``uv (C, ..., 2)`` pixels (NaN = missing).
    Returns ``(..., 3)``."""
    batch = uv.shape[1:-1]
    # (C, N, 2) -> contiguous u and v planes first: the element-wise solve runs about
    # twice as fast on unit-stride inputs, and the barrier keeps XLA from fusing the
    # strided reads back into it.
    planes = jax.lax.optimization_barrier(jnp.moveaxis(jnp.reshape(uv, (uv.shape[0], -1, 2)), -1, 0))
    u, v = planes[0], planes[1]
    R = rodrigues(rvec)
    if complete:  # no NaN anywhere (checked by the caller): skip the masks
        seen = jnp.ones(u.shape, bool)
    else:
        seen = jnp.isfinite(u) & jnp.isfinite(v)
        u = jnp.where(seen, u, 0.0)
        v = jnp.where(seen, v, 0.0)
    # per-camera reciprocals: the per-point work is multiplications only
    ify = (1.0 / K[:, 1, 1])[:, None]
    ifx = (1.0 / K[:, 0, 0])[:, None]
    yd = (v - K[:, 1, 2, None]) * ify
    xd = (u - K[:, 0, 2, None] - K[:, 0, 1, None] * yd) * ifx
    if undistort:
        x, y = jax.vmap(undistort_normalized)(dist, xd, yd)
    else:
        x, y = xd, yd
    w = seen.astype(u.dtype)
    m, b = _accumulate(R, tvec, x, y, w)
    n_views = sum(w[c] for c in range(w.shape[0]))
    X0, X1, X2, _ = _solve_sym3(*m, *b, ok=n_views >= 2)
    if refine_steps:
        # Gauss–Newton on the reprojection error, weighted by the squared focal length,
        # so the objective is in pixels squared.
        wf = w * (0.5 * (K[:, 0, 0] + K[:, 1, 1]))[:, None] ** 2

        def step(_, X):
            mm, bb = _accumulate(R, tvec, x, y, wf, X)
            d0, d1, d2, _ = _solve_sym3(*mm, *bb)
            return (X[0] + d0, X[1] + d1, X[2] + d2)

        X0, X1, X2 = jax.lax.fori_loop(0, refine_steps, step, (X0, X1, X2))
    # the barrier keeps XLA from fusing the (N, 3) interleave into the solve, which would
    # make it recompute the solve per component (3x slower on the CPU)
    X = jnp.stack(jax.lax.optimization_barrier((X0, X1, X2)), axis=-1)
    return jnp.reshape(X, (*batch, 3))


def _stack_cameras(cameras):
    return (jnp.stack([c.K for c in cameras]), jnp.stack([c.dist for c in cameras]),
            jnp.stack([c.rvec for c in cameras]), jnp.stack([c.tvec for c in cameras]))


def triangulate(cameras: list[Camera], uv: Float[Array, "C ... 2"], *, refine_steps: int = 0) -> Float[Array, "... 3"]:
    """Triangulate points seen by two or more cameras.

    Args:
        cameras: ``C >= 2`` calibrated cameras.
        uv: ``(C, ..., 2)`` observed pixel coordinates (distorted, as in the images; the
            distortion is removed inside). NaN marks a missing observation.
        refine_steps: Gauss–Newton steps on the reprojection error after the linear
            solution (0: the linear DLT solution only; 2–3 reach the optimum in practice).

    Returns:
        ``(..., 3)`` world points in mm; NaN where fewer than two cameras see the point or
        the rays are degenerate.

    Reference: Xu et al. 2014, Sec. 1.1; Hartley & Zisserman 12.2 (linear triangulation).

    Example:
        >>> import numpy as np, vgjax
        >>> K = [[800.0, 0, 320], [0, 800.0, 240], [0, 0, 1]]
        >>> cams = [vgjax.Camera(K, tvec=[100.0, 0, 0], image_size=(640, 480)),
        ...         vgjax.Camera(K, tvec=[-100.0, 0, 0], image_size=(640, 480))]
        >>> X = np.array([[10.0, 20.0, 1500.0]])
        >>> uv = np.stack([c.project(X) for c in cams])
        >>> np.round(np.asarray(vgjax.triangulate(cams, uv)), 6).tolist()
        [[10.0, 20.0, 1500.0]]
    """
    cameras = _checks.cameras("cameras", cameras, min_count=2)
    uv, complete = _checks.with_missing("uv", uv, min_ndim=2, last=2)
    if uv.shape[0] != len(cameras):
        raise InputError(f"uv must have shape (C, ..., 2) with C = {len(cameras)} cameras on axis 0, "
                         f"got shape {tuple(uv.shape)}")
    refine_steps = int(_checks.nonnegative("refine_steps", refine_steps))
    K, dist, rvec, tvec = _stack_cameras(cameras)
    undistort = _checks.is_traced(dist) or bool(np.any(np.asarray(dist) != 0))
    if isinstance(uv, np.ndarray):
        uv = jax.device_put(uv)  # explicitly: 3x faster than jit's conversion of a NumPy argument
    return _triangulate_kernel(K, dist, rvec, tvec, uv, undistort=undistort, refine_steps=refine_steps,
                               complete=complete)


def triangulation_angle(cameras: list[Camera], X: Float[Array, "... 3"]) -> Float[Array, "..."]:
    """Largest angle (degrees) between the rays from any two camera centres to each point.

    Small angles (a few degrees) mean poor depth resolution.
    """
    cameras = _checks.cameras("cameras", cameras, min_count=2)
    X = jnp.asarray(_checks.array("X", X, last=3, allow_nan=True))
    rays = [X - c.center for c in cameras]
    rays = [r / jnp.linalg.norm(r, axis=-1, keepdims=True) for r in rays]
    best = jnp.zeros(X.shape[:-1])
    for i in range(len(rays)):
        for j in range(i + 1, len(rays)):
            cosang = jnp.clip(jnp.sum(rays[i] * rays[j], axis=-1), -1.0, 1.0)
            best = jnp.maximum(best, jnp.degrees(jnp.arccos(cosang)))
    return best
