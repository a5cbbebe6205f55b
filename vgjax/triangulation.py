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

from vgjax import validation
from vgjax.camera import Camera, distort, rodrigues
from vgjax.camera import undistort as undistort_normalized
from vgjax.errors import InputError
from vgjax.host_transfer import to_device
from vgjax.linalg import few_blas_threads

__all__ = ["triangulate", "triangulation_angle", "pixel_sqrt_information", "undetermined_coordinates",
           "undetermined_message"]

#: Relative ridge of the weighted solve (:func:`triangulate` with ``uv_std``): it holds the
#: component along a direction the observations do not constrain at its unweighted value.
_RIDGE = 1e-12
#: A coordinate is undetermined when the ridged inverse's diagonal exceeds this multiple of
#: ``1 / (mean eigenvalue)``: an unconstrained direction with a component above 1e-3 along it
#: (or a constrained one weaker than 1e-6 of the mean: a triangulation angle below ~0.06°).
_UNDETERMINED = 1e-6 / _RIDGE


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


def _inverse_diagonal(m00, m01, m02, m11, m12, m22):
    """Diagonal of the inverse of a symmetric 3×3 matrix (element-wise), from its cofactors."""
    c00 = m11 * m22 - m12 * m12
    c11 = m00 * m22 - m02 * m02
    c22 = m00 * m11 - m01 * m01
    det = m00 * c00 + m01 * (m02 * m12 - m01 * m22) + m02 * (m01 * m12 - m02 * m11)
    return c00 / det, c11 / det, c22 / det


def _undetermined(m):
    """``(3,)`` masks of the coordinates that the normal matrix ``m`` (its six unique
    entries, element-wise) does not determine: the ridged inverse's diagonal is
    ``e_i² / ridge`` along an unconstrained direction ``e``."""
    scale = (m[0] + m[3] + m[5]) / 3.0
    ridge = _RIDGE * scale
    inv = _inverse_diagonal(m[0] + ridge, m[1], m[2], m[3] + ridge, m[4], m[5] + ridge)
    return tuple(~(d * scale <= _UNDETERMINED) for d in inv)  # NaN (no information at all) counts too


def undetermined_coordinates(information) -> np.ndarray:
    """Which coordinates of a point an information (normal) matrix leaves undetermined.

    A point seen only along some image directions (the 1-D mode of
    :func:`vgjax.tracking.track`: one equation per camera) has a direction ``e`` in space
    that nothing constrains; coordinate ``i`` is undetermined where ``|e_i| > 1e-3`` (or
    where the information along a direction is below 1e-6 of its mean eigenvalue).

    Args:
        information: ``(..., 3, 3)`` symmetric positive semi-definite matrices (any unit).

    Returns:
        ``(..., 3)`` bool, True where undetermined.
    """
    M = np.asarray(information, dtype=float)
    m = (M[..., 0, 0], M[..., 0, 1], M[..., 0, 2], M[..., 1, 1], M[..., 1, 2], M[..., 2, 2])
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.stack(_undetermined(m), axis=-1)


def undetermined_message(what: str, undetermined) -> str:
    """The warning that ``what`` (a function's name) gives for the targets' coordinates
    ``undetermined (P, 3)`` (bool) that its observations do not determine."""
    und = np.asarray(undetermined, bool)
    targets = np.nonzero(und.any(axis=1))[0]
    axes = ", ".join("xyz"[i] for i in np.nonzero(und.any(axis=0))[0])
    listed = f"{targets.tolist()[:10]}{' ...' if targets.size > 10 else ''}"
    return (f"{what}: the observations do not determine the motion of targets {listed} along {axes} (1-D tracks "
            "give one equation per camera: motion along stripes is not seen); their mode shapes are NaN there")


def pixel_sqrt_information(uv_std, directions=None, *, shape=None):
    """Square roots of the information of pixel observations from their standard uncertainties.

    Each observation's residual ``L (uv - model)`` has unit variance per row, ``L (2, 2)``
    in 1/px. Where ``directions`` is zero (or not given) the rows are the image axes:
    ``L = diag(1 / uv_std)``. Where it is a unit vector ``n`` (the 1-D mode of
    :func:`vgjax.tracking.track`) the rows are ``n / uv_std[0]`` and ``n⊥ / uv_std[1]``: the
    observation measures the position along ``n`` (one equation, not two); an
    ``inf`` standard uncertainty (the component across ``n`` in the 1-D mode) gives a zero
    row, and so does NaN (a missing observation).

    Args:
        uv_std: ``(..., 2)`` standard uncertainties, px (as :attr:`vgjax.tracking.Tracks.std`):
            positive, ``inf`` where not measured, NaN where missing.
        directions: optional unit vectors, ``(..., 2)`` broadcastable to ``uv_std``, or
            ``(C, P, 2)`` for ``uv_std (C, T, P, 2)`` (as :attr:`vgjax.tracking.Tracks.directions`).
        shape: the observations' shape ``(..., 2)`` that ``uv_std`` must have (checked).

    Returns:
        ``(..., 2, 2)`` float64 (a JAX array for JAX input).

    Raises:
        InputError: wrong shapes, a zero or negative uncertainty, a non-finite direction.
    """
    std = validation.array("uv_std", uv_std, last=2, finite=False)
    if shape is not None and tuple(std.shape) != tuple(shape):
        raise InputError(f"uv_std must have the shape of uv {tuple(shape)}, got {tuple(std.shape)}")
    xp = jnp if isinstance(std, jax.Array) else np
    if not validation.is_traced(std) and bool(xp.any(std <= 0)):
        raise InputError("uv_std must be positive (inf: a component not measured; NaN: a missing observation)")
    inv = xp.where(xp.isfinite(std), 1.0 / xp.where(xp.isfinite(std), std, 1.0), 0.0)  # (..., 2) 1/px
    if directions is None:
        return inv[..., :, None] * xp.eye(2)
    n = validation.array("directions", directions, last=2)
    if n.ndim == std.ndim - 1 and std.ndim >= 3:  # (C, P, 2) for (C, T, P, 2): the same in every frame
        n = n[:, None]
    try:
        n = xp.broadcast_to(xp.asarray(n), std.shape)
    except ValueError:
        raise InputError(f"directions {tuple(n.shape)} does not fit uv_std {tuple(std.shape)} (give (C, P, 2) for "
                         "(C, T, P, 2) observations, or uv_std's shape)") from None
    norm = xp.linalg.norm(n, axis=-1, keepdims=True)
    n = xp.where(norm > 0, n / xp.where(norm > 0, norm, 1.0), 0.0)
    one_d = norm > 0
    a = xp.where(one_d, n, xp.stack([xp.ones_like(n[..., 0]), xp.zeros_like(n[..., 0])], axis=-1))
    b = xp.stack([-a[..., 1], a[..., 0]], axis=-1)  # across (for 2-D points: the v axis)
    return xp.stack([a * inv[..., :1], b * inv[..., 1:]], axis=-2)


def _to_pixels(K_c, dist_c, undistort: bool, px, py, rows):
    """Gauss–Newton rows in undistorted normalised coordinates ``rows`` (the two rows'
    coefficients) at the projection ``(px, py)`` → the pixel ``(u, v)`` of the projection
    and the rows in pixels (``K₂ J`` applied, ``J`` the distortion's Jacobian)."""
    if undistort:
        one, zero = jnp.ones_like(px), jnp.zeros_like(px)
        (xd, yd), (j00, j10) = jax.jvp(lambda a, c: distort(dist_c, a, c), (px, py), (one, zero))
        j01, j11 = jax.jvp(lambda a, c: distort(dist_c, a, c), (px, py), (zero, one))[1]
    else:
        xd, yd, j00, j01, j10, j11 = px, py, 1.0, 0.0, 0.0, 1.0
    fx, sk, fy = K_c[0, 0], K_c[0, 1], K_c[1, 1]
    a00, a01, a10, a11 = fx * j00 + sk * j10, fx * j01 + sk * j11, fy * j10, fy * j11
    gx, gy = rows
    u = fx * xd + sk * yd + K_c[0, 2]
    v = fy * yd + K_c[1, 2]
    return u, v, ([a00 * gx[i] + a01 * gy[i] for i in range(3)], [a10 * gx[i] + a11 * gy[i] for i in range(3)])


def _accumulate(R, t, x, y, w, X=None, pixels=None):
    """Normal-equation terms of the linear (``X is None``) or Gauss–Newton problem.

    ``R (C,3,3)``, ``t (C,3)``; ``x, y`` are ``(C, N)``; ``w`` is ``(C, N)`` (one weight
    for both rows) or a triple ``(w_xx, w_xy, w_yy)`` of ``(C, N)`` (a 2×2 weight per
    observation); ``X`` a triple of ``(N,)`` arrays. ``pixels = (K, dist, undistort)``:
    Gauss–Newton on the residuals in pixels (``x, y`` the observed pixels). Returns the
    six unique entries of the normal matrix and the three of the right side.
    """
    m = [0.0] * 6
    b = [0.0] * 3
    full = isinstance(w, tuple)
    for c in range(R.shape[0]):
        r1, r2, r3 = R[c, 0], R[c, 1], R[c, 2]
        xc, yc = x[c], y[c]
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
            gx, gy = [(r1[i] - px * r3[i]) * iz for i in range(3)], [(r2[i] - py * r3[i]) * iz for i in range(3)]
            if pixels is None:
                rows = [(gx, xc - px), (gy, yc - py)]
            else:
                K, dist, undistort = pixels
                u, v, (gu, gv) = _to_pixels(K[c], dist[c], undistort, px, py, (gx, gy))
                rows = [(gu, xc - u), (gv, yc - v)]
        pairs = ([(0, 0, w[0][c]), (0, 1, w[1][c]), (1, 0, w[1][c]), (1, 1, w[2][c])] if full
                 else [(0, 0, w[c]), (1, 1, w[c])])
        for i, j, wc in pairs:  # rows i and j of the two equations, weight w_ij
            (a, _), (e, rhs) = rows[i], rows[j]
            m[0] += wc * a[0] * e[0]
            m[1] += wc * a[0] * e[1]
            m[2] += wc * a[0] * e[2]
            m[3] += wc * a[1] * e[1]
            m[4] += wc * a[1] * e[2]
            m[5] += wc * a[2] * e[2]
            b[0] += wc * a[0] * rhs
            b[1] += wc * a[1] * rhs
            b[2] += wc * a[2] * rhs
    return m, b


def _pixel_information(sqrt_info, seen):
    """``(w_uu, w_uv, w_vv)`` ``(C, N)`` = ``Lᵀ L`` of ``sqrt_info (C, N, 2, 2)``, 0 where not ``seen``."""
    L = sqrt_info
    w00 = L[..., 0, 0] ** 2 + L[..., 1, 0] ** 2
    w01 = L[..., 0, 0] * L[..., 0, 1] + L[..., 1, 0] * L[..., 1, 1]
    w11 = L[..., 0, 1] ** 2 + L[..., 1, 1] ** 2
    return tuple(jnp.where(seen, a, 0.0) for a in (w00, w01, w11))


def _normalised_information(K, dist, x, y, w_px, undistort: bool):
    """Per-observation weights ``(w_xx, w_xy, w_yy)`` ``(C, N)`` in undistorted normalised
    coordinates ``x, y (C, N)`` from the pixel information ``w_px``: ``Aᵀ W A`` with
    ``A = K₂ J`` the pixels' Jacobian (``K₂`` the upper 2×2 of ``K``, ``J`` the
    distortion's at each point)."""
    w00, w01, w11 = w_px

    def jacobian(Kc, dc, xc, yc):  # A's rows: d(u, v) / d(x, y)
        one, zero = jnp.ones_like(xc), jnp.zeros_like(xc)
        (a00, a01, _), (a10, a11, _) = _to_pixels(Kc, dc, undistort, xc, yc, ([one, zero, zero], [zero, one, zero]))[2]
        return a00, a01, a10, a11

    a00, a01, a10, a11 = jax.vmap(jacobian)(K, dist, x, y)
    wa00, wa01 = w00 * a00 + w01 * a10, w00 * a01 + w01 * a11  # W A
    wa10, wa11 = w01 * a00 + w11 * a10, w01 * a01 + w11 * a11
    return a00 * wa00 + a10 * wa10, a00 * wa01 + a10 * wa11, a01 * wa01 + a11 * wa11


def _ridged_solve(m, b, X_prior):
    """Solve ``(m + r I) X = b + r X_prior`` (``r`` = :data:`_RIDGE` × the mean eigenvalue):
    where ``m`` leaves a direction unconstrained, ``X`` keeps ``X_prior``'s component along it."""
    r = _RIDGE * (m[0] + m[3] + m[5]) / 3.0
    return _solve_sym3(m[0] + r, m[1], m[2], m[3] + r, m[4], m[5] + r,
                       *(b[i] + r * X_prior[i] for i in range(3)))[:3]


@functools.partial(jax.jit, static_argnames=("undistort", "refine_steps", "complete"))
def _triangulate_kernel(K, dist, rvec, tvec, uv, sqrt_info=None, *, undistort: bool, refine_steps: int,
                        complete: bool = False):
    """``K (C,3,3)``, ``dist (C,5)``, ``rvec, tvec (C,3)``; ``uv (C, ..., 2)`` pixels (NaN = missing);
    optional ``sqrt_info (C, ..., 2, 2)`` per observation, 1/px (:func:`pixel_sqrt_information`).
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
    if sqrt_info is not None:
        w_px = _pixel_information(jnp.reshape(sqrt_info, (*u.shape, 2, 2)), seen)
        return _weighted_solution(R, tvec, x, y, (X0, X1, X2), batch,
                                  _normalised_information(K, dist, x, y, w_px, undistort), refine_steps,
                                  (K, dist, undistort, u, v, w_px))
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


def _weighted_solution(R, tvec, x, y, X_plain, batch, wn, refine_steps: int, pixels):
    """The weighted linear solution (weights ``wn``, normalised coordinates ``x, y``) and
    Gauss–Newton steps on the pixel residuals (``pixels = (K, dist, undistort, u, v, w_px)``),
    each ridged towards the unweighted solution ``X_plain``; NaN in the coordinates the
    weighted equations leave undetermined."""
    K, dist, undistort, u, v, w_px = pixels
    prior = tuple(jnp.nan_to_num(a) for a in X_plain)
    m, b = _accumulate(R, tvec, x, y, wn)
    X = _ridged_solve(m, b, prior)

    def step(_, X):
        mm, bb = _accumulate(R, tvec, u, v, w_px, X, pixels=(K, dist, undistort))
        d = _ridged_solve(mm, bb, (0.0, 0.0, 0.0))
        return tuple(X[i] + d[i] for i in range(3))

    X = jax.lax.fori_loop(0, refine_steps, step, X)
    m_final = _accumulate(R, tvec, u, v, w_px, X, pixels=(K, dist, undistort))[0] if refine_steps else m
    X = tuple(jnp.where(und, jnp.nan, a) for und, a in zip(_undetermined(m_final), X))
    return jnp.reshape(jnp.stack(X, axis=-1), (*batch, 3))


def _stack_cameras(cameras):
    return (jnp.stack([c.K for c in cameras]), jnp.stack([c.dist for c in cameras]),
            jnp.stack([c.rvec for c in cameras]), jnp.stack([c.tvec for c in cameras]))


@few_blas_threads
def triangulate(cameras: list[Camera], uv: Float[Array, "C ... 2"], *, refine_steps: int = 0, uv_std=None,
                directions=None) -> Float[Array, "... 3"]:
    """Triangulate points seen by two or more cameras.

    With ``uv_std`` each observation is weighted by its own uncertainty: camera ``c``'s
    two equations are weighted by ``Aᵀ Lᵀ L A`` (``L`` from :func:`pixel_sqrt_information`,
    ``A`` the Jacobian of the pixels in the normalised coordinates, lens distortion included),
    and the Gauss–Newton steps minimise ``Σ |L (uv - project(X))|²`` to first order.
    A point tracked in the 1-D mode (``directions``, ``inf`` across) gives one equation per
    camera, not two: two such cameras leave a direction in space unconstrained (motion
    along stripes), and the coordinates that it moves are NaN
    (:func:`undetermined_coordinates`) rather than the frozen across-component's
    "no motion" — the rest of the point is solved.

    Args:
        cameras: ``C >= 2`` calibrated cameras.
        uv: ``(C, ..., 2)`` observed pixel coordinates (distorted, as in the images; the
            distortion is removed inside). NaN marks a missing observation.
        refine_steps: Gauss–Newton steps on the reprojection error after the linear
            solution (0: the linear DLT solution only; 2–3 reach the optimum in practice).
        uv_std: optional ``(C, ..., 2)`` standard uncertainty of each observation, px
            (:attr:`vgjax.tracking.Tracks.std`): along the image axes, or along and across
            ``directions`` where given; ``inf`` where a component is not measured.
        directions: optional ``(C, P, 2)`` (for ``uv (C, T, P, 2)``) or ``(C, ..., 2)``
            unit vectors of the 1-D mode, zeros for 2-D points
            (:attr:`vgjax.tracking.Tracks.directions`); only with ``uv_std``.

    Returns:
        ``(..., 3)`` world points in mm; NaN where fewer than two cameras see the point or
        the rays are degenerate (with ``uv_std``: NaN in each coordinate the weighted
        observations do not determine).

    Reference: Xu et al. 2014, Sec. 1.1; Hartley & Zisserman 12.2 (linear triangulation)
    and 4.2.1 (weighted least squares).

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
    cameras = validation.cameras("cameras", cameras, min_count=2)
    uv, complete = validation.with_missing("uv", uv, min_ndim=2, last=2)
    if uv.shape[0] != len(cameras):
        raise InputError(f"uv must have shape (C, ..., 2) with C = {len(cameras)} cameras on axis 0, "
                         f"got shape {tuple(uv.shape)}")
    refine_steps = int(validation.nonnegative("refine_steps", refine_steps))
    if uv_std is None and directions is not None:
        raise InputError("directions needs uv_std (the uncertainty along and across each direction)")
    sqrt_info = None if uv_std is None else jnp.asarray(pixel_sqrt_information(uv_std, directions, shape=uv.shape))
    K, dist, rvec, tvec = _stack_cameras(cameras)
    undistort = validation.is_traced(dist) or bool(np.any(np.asarray(dist) != 0))
    if isinstance(uv, np.ndarray):
        uv = to_device(uv)  # explicitly: several times faster than jit's conversion of a NumPy argument
    return _triangulate_kernel(K, dist, rvec, tvec, uv, sqrt_info, undistort=undistort, refine_steps=refine_steps,
                               complete=complete)


def triangulation_angle(cameras: list[Camera], X: Float[Array, "... 3"]) -> Float[Array, "..."]:
    """Largest angle (degrees) between the rays from any two camera centres to each point.

    Small angles (a few degrees) mean poor depth resolution.
    """
    cameras = validation.cameras("cameras", cameras, min_count=2)
    X = jnp.asarray(validation.array("X", X, last=3, allow_nan=True))
    rays = [X - c.center for c in cameras]
    rays = [r / jnp.linalg.norm(r, axis=-1, keepdims=True) for r in rays]
    best = jnp.zeros(X.shape[:-1])
    for i in range(len(rays)):
        for j in range(i + 1, len(rays)):
            cosang = jnp.clip(jnp.sum(rays[i] * rays[j], axis=-1), -1.0, 1.0)
            best = jnp.maximum(best, jnp.degrees(jnp.arccos(cosang)))
    return best
