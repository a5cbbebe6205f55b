"""Target detection and subpixel localisation, in JAX, vectorised over frames.

* :func:`harris`: the seed paper's corner response (gradients by the ``(-1, 0, 1)``
  kernel, Gaussian window, ``det - k trace²``), for any batch of frames.
* :func:`find_corners`: local maxima of the response: pixel-accurate corner positions.
* :func:`refine_corners`: subpixel corners by gradient orthogonality (Förstner 1987; the
  method of OpenCV's ``cornerSubPix``): the corner ``q`` is where every image gradient
  ``g_i`` in a window is orthogonal to ``p_i - q``, solved by weighted least squares and
  iterated on bilinearly resampled windows.
* :func:`refine_dots`: subpixel centres of circular dot targets by the background-
  subtracted grey-value centroid, iterated on resampled windows.

Pixel convention as everywhere in vgjax: ``(u, v)`` = (column, row), pixel ``(0, 0)`` the
centre of the top-left pixel.

References: Harris & Stephens 1988; Xu et al. 2014, Sec. 2 (Harris detection of the
targets); Förstner & Gülch 1987 (gradient-orthogonality corner estimate).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from vgjax import validation
from vgjax.errors import InputError

__all__ = ["harris", "find_corners", "refine_corners", "refine_dots", "corner_shapes", "fit_corner_windows"]


def gaussian_kernel(sigma: float) -> np.ndarray:
    radius = max(1, int(np.ceil(3.0 * sigma)))
    x = np.arange(-radius, radius + 1, dtype=np.float64)
    g = np.exp(-0.5 * (x / sigma) ** 2)
    return g / g.sum()


def _filter_rows_cols(img, kx, ky):
    """Separable correlation of ``img (..., H, W)`` with ``kx`` along W and ``ky`` along H
    (edge-replicated borders)."""
    rx, ry = len(kx) // 2, len(ky) // 2
    pad = [(0, 0)] * (img.ndim - 2) + [(ry, ry), (rx, rx)]
    p = jnp.pad(img, pad, mode="edge")
    H, W = img.shape[-2:]
    out = sum(float(kx[i]) * p[..., :, i:i + W] for i in range(len(kx)) if kx[i] != 0)
    return sum(float(ky[j]) * out[..., j:j + H, :] for j in range(len(ky)) if ky[j] != 0)


@functools.partial(jax.jit, static_argnames=("sigma", "k"))
def _harris(images, sigma: float, k: float):
    d = np.array([-0.5, 0.0, 0.5])  # the (-1, 0, 1) kernel, scaled to a derivative
    one = np.array([1.0])
    Ix = _filter_rows_cols(images, d, one)
    Iy = _filter_rows_cols(images, one, d)
    g = gaussian_kernel(sigma)
    Sxx = _filter_rows_cols(Ix * Ix, g, g)
    Syy = _filter_rows_cols(Iy * Iy, g, g)
    Sxy = _filter_rows_cols(Ix * Iy, g, g)
    return Sxx * Syy - Sxy**2 - k * (Sxx + Syy) ** 2


def harris(images: Float[Array, "... H W"], *, sigma: float = 1.5, k: float = 0.04) -> Float[Array, "... H W"]:
    """Harris corner response ``det(M) - k trace(M)²`` of every frame.

    Args:
        images: ``(..., H, W)`` grey values (any real dtype; computed in float64).
        sigma: standard deviation of the Gaussian window, px.
        k: Harris' trace weight (0.04–0.06 usual).

    Returns:
        ``(..., H, W)`` response; large positive at corners, negative along edges.

    Reference: Harris & Stephens 1988; Xu et al. 2014, Eqs. (6)–(7).
    """
    images = _images("images", images)
    return _harris(images, float(validation.positive("sigma", sigma)), float(k))


def find_corners(image: Float[Array, "H W"], *, max_corners: int = 100, min_distance: int = 5,
                 threshold_rel: float = 0.05, sigma: float = 1.5, k: float = 0.04) -> np.ndarray:
    """Pixel-accurate corners of one frame: local maxima of :func:`harris`.

    Args:
        image: ``(H, W)`` grey values.
        max_corners: keep at most this many, strongest first.
        min_distance: a maximum must be the largest response within this radius, px.
        threshold_rel: and at least this fraction of the frame's strongest response.
        sigma: as in :func:`harris`.
        k: as in :func:`harris`.

    Returns:
        ``(N, 2)`` NumPy array of ``(u, v)`` pixel positions, strongest first.
    """
    image = _images("image", image)
    if image.ndim != 2:
        raise InputError(f"image must be one (H, W) frame, got shape {tuple(image.shape)}")
    R = np.asarray(_harris(image, float(validation.positive("sigma", sigma)), float(k)))
    r = int(min_distance)
    size = 2 * r + 1
    padded = np.pad(R, r, mode="constant", constant_values=-np.inf)
    windows = np.lib.stride_tricks.sliding_window_view(padded, (size, size))
    is_max = (R >= windows.max(axis=(-1, -2))) & (R > threshold_rel * R.max()) & (R > 0)
    v, u = np.nonzero(is_max)
    order = np.argsort(-R[v, u])[: int(max_corners)]
    return np.stack([u[order], v[order]], axis=1).astype(np.float64)


def _bilinear(images, u, v):
    """Sample ``images (H, W)`` at ``u, v`` (any shape), edge-clamped."""
    H, W = images.shape[-2:]
    u = jnp.clip(u, 0.0, W - 1.0)
    v = jnp.clip(v, 0.0, H - 1.0)
    u0 = jnp.clip(jnp.floor(u), 0, W - 2).astype(jnp.int32)
    v0 = jnp.clip(jnp.floor(v), 0, H - 2).astype(jnp.int32)
    a, b = u - u0, v - v0
    f00 = images[v0, u0].astype(u.dtype)
    f01 = images[v0, u0 + 1].astype(u.dtype)
    f10 = images[v0 + 1, u0].astype(u.dtype)
    f11 = images[v0 + 1, u0 + 1].astype(u.dtype)
    return (1 - b) * ((1 - a) * f00 + a * f01) + b * ((1 - a) * f10 + a * f11)


@functools.partial(jax.jit, static_argnames=("half_window", "iterations"))
def _refine_corners(images, uv, half_window: int, iterations: int):
    """``images (F, H, W)``, ``uv (F, N, 2)``."""
    h = half_window
    offs = jnp.arange(-h - 1, h + 2, dtype=jnp.float64)  # one extra ring for the gradients
    dv, du = jnp.meshgrid(offs, offs, indexing="ij")
    inner = (slice(1, -1), slice(1, -1))
    # Gaussian weights over the window (as cornerSubPix), no weight at the very centre
    # where the gradient direction is undefined
    w = jnp.exp(-(du[inner] ** 2 + dv[inner] ** 2) / (2.0 * (0.5 * h) ** 2))

    def one_point(img, q):
        def step(_, q):
            patch = _bilinear(img, q[0] + du, q[1] + dv)  # (2h+3, 2h+3)
            gx = 0.5 * (patch[1:-1, 2:] - patch[1:-1, :-2])
            gy = 0.5 * (patch[2:, 1:-1] - patch[:-2, 1:-1])
            px, py = du[inner], dv[inner]  # window positions relative to q
            a = jnp.sum(w * gx * gx)
            b = jnp.sum(w * gx * gy)
            c = jnp.sum(w * gy * gy)
            bx = jnp.sum(w * (gx * gx * px + gx * gy * py))
            by = jnp.sum(w * (gx * gy * px + gy * gy * py))
            det = a * c - b * b
            ok = det > 1e-12 * (a + c) ** 2
            sx = jnp.where(ok, (c * bx - b * by) / jnp.where(ok, det, 1.0), 0.0)
            sy = jnp.where(ok, (a * by - b * bx) / jnp.where(ok, det, 1.0), 0.0)
            shift = jnp.stack([sx, sy])
            norm = jnp.linalg.norm(shift)
            shift = jnp.where(norm > h, shift * h / norm, shift)  # stay in the window
            return q + shift

        return jax.lax.fori_loop(0, iterations, step, q)

    return jax.vmap(jax.vmap(one_point, in_axes=(None, 0)))(images, uv)


@functools.partial(jax.jit, static_argnames=("half_window", "iterations"))
def _fit_corners(images, uv, half_window: int, iterations: int):
    """Gauss–Newton fit of the blurred X-junction model to each window (see refine_corners)."""
    h = half_window
    offs = jnp.arange(-h, h + 1, dtype=jnp.float64)
    dv, du = jnp.meshgrid(offs, offs, indexing="ij")
    w = jnp.exp(-(du**2 + dv**2) / (2.0 * (0.6 * h) ** 2)).ravel()

    def one_point(img, q_start):
        # raw pixels (no resampling, which would blur the pattern and bias the fit) of the
        # window around the nearest pixel centre
        q0 = jnp.round(q_start)
        patch = _bilinear(img, q0[0] + du, q0[1] + dv).ravel()
        p = jnp.stack([du.ravel(), dv.ravel()], axis=1)
        # initial edge normals: the dominant orientation of the gradients in the 4-fold
        # angle representation (the two normals of an X-junction are about 90° apart)
        P2 = patch.reshape(du.shape)
        gx = jnp.pad(0.5 * (P2[:, 2:] - P2[:, :-2]), ((0, 0), (1, 1))).ravel()
        gy = jnp.pad(0.5 * (P2[2:, :] - P2[:-2, :]), ((1, 1), (0, 0))).ravel()
        phi = jnp.angle(jnp.sum(w * (gx + 1j * gy) ** 4)) / 4.0

        def model(theta):
            x, y, a1, a2, log_s, amp, base = theta
            n1 = jnp.stack([jnp.cos(a1), jnp.sin(a1)])
            n2 = jnp.stack([jnp.cos(a2), jnp.sin(a2)])
            d = p - jnp.stack([x, y])
            k = jnp.exp(-log_s) / jnp.sqrt(2.0)
            return base + amp * jax.scipy.special.erf(k * (d @ n1)) * jax.scipy.special.erf(k * (d @ n2))

        def residual(theta):
            return jnp.sqrt(w) * (model(theta) - patch)

        # amplitude and base level by linear least squares for the initial geometry
        theta = jnp.array([0.0, 0.0, phi, phi + jnp.pi / 2, jnp.log(1.0), 0.0, 0.0]).at[:2].set(q_start - q0)
        basis = jnp.stack([(model(theta.at[5].set(1.0)) - 0.0), jnp.ones_like(patch)], axis=1)
        coef = jnp.linalg.lstsq(basis * jnp.sqrt(w)[:, None], patch * jnp.sqrt(w))[0]
        theta = theta.at[5].set(coef[0]).at[6].set(coef[1])

        def step(_, th):
            r = residual(th)
            J = jax.jacfwd(residual)(th)
            N = J.T @ J
            dth = jnp.linalg.solve(N + 1e-6 * jnp.diag(jnp.diag(N)) + 1e-12 * jnp.eye(7), -J.T @ r)
            move = jnp.linalg.norm(dth[:2])
            dth = jnp.where(move > 1.0, dth / move, dth)  # at most 1 px per step
            return th + dth

        th = jax.lax.fori_loop(0, iterations, step, theta)
        rms = jnp.sqrt(jnp.sum(w * (model(th) - patch) ** 2) / jnp.sum(w))
        # contrast-to-noise of the fitted corner: the tracker's quality score
        quality = 2.0 * jnp.abs(th[5]) / jnp.maximum(rms, 1e-12 * (1.0 + jnp.abs(th[5])))
        return q0 + th[:2], quality, th[2:5]

    return jax.vmap(jax.vmap(one_point, in_axes=(None, 0)))(images, uv)


def _fit_from_orthogonality(frames, uv, h: int, iterations: int):
    """The X-junction fit started from five orthogonality iterations: ``(position, quality, shape)``."""
    start = _refine_corners(frames, jnp.nan_to_num(uv, nan=0.0), h, 5)
    return _fit_corners(frames, start, h, iterations)


def corner_shapes(image, uv, *, half_window: int = 5):
    """The fitted shape of each corner in one frame, for :func:`fit_corner_windows`.

    Returns:
        ``(N, 3)`` edge-normal angles (rad) and log blur (log px) of the X-junction model
        of :func:`refine_corners`, and the ``(N,)`` quality of those fits.
    """
    frames, uv, _ = _frames_and_points(image, uv)
    h = int(validation.positive("half_window", half_window, integer=True))
    _, quality, shape = _fit_from_orthogonality(frames, uv, h, 10)
    return np.asarray(shape[0]), np.asarray(quality[0])


@functools.partial(jax.jit, static_argnames=("iterations",))
def _fit_windows(patches, start, shapes, iterations: int):
    """Gauss–Newton on position, amplitude and level of the X-junction model with the
    edge normals and blur held at ``shapes``; analytic Jacobian. ``patches (F, N, S, S)``,
    ``start (F, N, 2)`` offsets from the window centres, ``shapes (N, 3)``."""
    S = patches.shape[-1]
    h = S // 2
    offs = jnp.arange(-h, h + 1, dtype=jnp.float64)
    dv, du = jnp.meshgrid(offs, offs, indexing="ij")
    px, py = du.ravel(), dv.ravel()
    w = jnp.exp(-(px**2 + py**2) / (2.0 * (0.6 * h) ** 2))
    c = 2.0 / jnp.sqrt(jnp.pi)

    def one(patch, q, shape):
        a1, a2, log_s = shape
        k = jnp.exp(-log_s) / jnp.sqrt(2.0)
        n1x, n1y, n2x, n2y = jnp.cos(a1), jnp.sin(a1), jnp.cos(a2), jnp.sin(a2)
        y = patch.ravel()

        def parts(q):
            z1 = k * ((px - q[0]) * n1x + (py - q[1]) * n1y)
            z2 = k * ((px - q[0]) * n2x + (py - q[1]) * n2y)
            e1, e2 = jax.scipy.special.erf(z1), jax.scipy.special.erf(z2)
            g1, g2 = c * jnp.exp(-z1**2), c * jnp.exp(-z2**2)
            return e1 * e2, -k * (g1 * e2 * n1x + e1 * g2 * n2x), -k * (g1 * e2 * n1y + e1 * g2 * n2y)

        def linear(E):  # amplitude and level by weighted least squares for the current position
            sw, se, see = jnp.sum(w), jnp.sum(w * E), jnp.sum(w * E * E)
            sy, sey = jnp.sum(w * y), jnp.sum(w * E * y)
            det = sw * see - se * se
            amp = (sw * sey - se * sy) / jnp.where(det > 0, det, 1.0)
            return amp, (sy - amp * se) / sw

        def step(_, q):
            E, dEx, dEy = parts(q)
            amp, base = linear(E)
            r = y - (base + amp * E)
            J = jnp.stack([amp * dEx, amp * dEy, E, jnp.ones_like(E)], axis=1)  # d model / (x, y, amp, base)
            N = (J * w[:, None]).T @ J
            g = (J * w[:, None]).T @ r
            d = jnp.linalg.solve(N + 1e-9 * jnp.diag(jnp.diag(N)) + 1e-12 * jnp.eye(4), g)
            move = jnp.linalg.norm(d[:2])
            return q + jnp.where(move > 1.0, d[:2] / move, d[:2])

        q = jax.lax.fori_loop(0, iterations, step, q)
        E = parts(q)[0]
        amp, base = linear(E)
        rms = jnp.sqrt(jnp.sum(w * (y - base - amp * E) ** 2) / jnp.sum(w))
        return q, 2.0 * jnp.abs(amp) / jnp.maximum(rms, 1e-12 * (1.0 + jnp.abs(amp)))

    return jax.vmap(jax.vmap(one, in_axes=(0, 0, 0)), in_axes=(0, 0, None))(patches, start, shapes)


def fit_corner_windows(frames, uv, shapes, *, half_window: int = 5, iterations: int = 4):
    """Subpixel corners of known shape, fast: the tracking step of :func:`vgjax.tracking.track`.

    Fits position, amplitude and level of the blurred X-junction model of
    :func:`refine_corners` with each corner's edge normals and blur held at ``shapes``
    (from :func:`corner_shapes`), by Gauss–Newton with an analytic Jacobian, on the raw
    ``(2h+1)²`` windows cut on the host around the rounded starts (only those go to the
    device). Starts within about a pixel of the corner (e.g. from template matching).

    Args:
        frames: ``(F, H, W)`` frames (any numeric dtype). uv: ``(F, N, 2)`` starting positions, px.
        shapes: ``(N, 3)`` from :func:`corner_shapes`.

    Returns:
        ``(F, N, 2)`` positions (px) and ``(F, N)`` quality scores (as :func:`refine_corners`).
    """
    frames = np.asarray(frames)
    uv = np.asarray(uv, dtype=np.float64)
    h = int(validation.positive("half_window", half_window, integer=True))
    F, H, W = frames.shape
    centre = np.round(uv).astype(np.int64)
    centre[..., 0] = np.clip(centre[..., 0], h, W - 1 - h)
    centre[..., 1] = np.clip(centre[..., 1], h, H - 1 - h)
    offs = np.arange(-h, h + 1)
    rows = centre[..., 1, None, None] + offs[:, None]  # (F, N, S, 1)
    cols = centre[..., 0, None, None] + offs[None, :]  # (F, N, 1, S)
    patches = frames[np.arange(F)[:, None, None, None], rows, cols].astype(np.float64)  # (F, N, S, S)
    q, quality = _fit_windows(jnp.asarray(patches), jnp.asarray(uv - centre), jnp.asarray(shapes, jnp.float64),
                              int(iterations))
    return centre + np.asarray(q), np.asarray(quality)


def refine_corners(images: Float[Array, "... H W"], uv: Float[Array, "... N 2"], *, half_window: int = 5,
                   iterations: int = 10, method: str = "fit", return_quality: bool = False):
    """Subpixel checkerboard-corner (X-junction) positions, for every frame and corner.

    ``method="fit"`` (default) fits the blurred X-junction model
    ``I = base + amp erf(n1·(p-q)/√2s) erf(n2·(p-q)/√2s)`` (position ``q``, the two edge
    normals, blur ``s``, amplitude and base level) to the Gaussian-weighted window by
    Gauss–Newton, started from five gradient-orthogonality iterations: the least-squares
    (maximum-likelihood under white image noise) estimate. ``method="orthogonality"`` is
    OpenCV's ``cornerSubPix`` estimator alone.

    Args:
        images: ``(H, W)`` or ``(F, H, W)`` frames.
        uv: ``(N, 2)`` starting positions (px; the same for every frame) or ``(F, N, 2)``
            per frame. NaN positions stay NaN.
        half_window: the window is ``(2 h + 1)²`` px around the estimate (keep it inside
            one checker square).
        iterations: Gauss–Newton iterations of the fit, or fixed-point iterations of the
            orthogonality method (each resamples the window at the new estimate).
        method: ``"fit"`` or ``"orthogonality"``.
        return_quality: also return each corner's quality score ``(N,)`` or ``(F, N)``
            (``"fit"`` only): fitted contrast over the RMS fit residual in the window, a
            contrast-to-noise ratio (about 100 for a crisp corner at 1 % image noise; near
            or below 5 the window holds no corner).

    Returns:
        ``(N, 2)`` or ``(F, N, 2)`` refined ``(u, v)``, px (and the quality).

    Reference: Förstner & Gülch 1987 (orthogonality, as ``cornerSubPix``); model fit of a
    blurred corner: e.g. Duda & Frese 2018 (about 0.01 px on crisp corners).
    """
    frames, uv, squeeze = _frames_and_points(images, uv)
    h = int(validation.positive("half_window", half_window, integer=True))
    if method not in ("fit", "orthogonality"):
        raise InputError(f"method must be 'fit' or 'orthogonality', got {method!r}")
    if return_quality and method != "fit":
        raise InputError("return_quality needs method='fit'")
    if method == "fit":
        out, quality, _ = _fit_from_orthogonality(frames, uv, h, int(iterations))
    else:
        out, quality = _refine_corners(frames, jnp.nan_to_num(uv, nan=0.0), h, int(iterations)), None
    out = jnp.where(jnp.isnan(uv), jnp.nan, out)
    if not return_quality:
        return out[0] if squeeze else out
    quality = jnp.where(jnp.isnan(uv[..., 0]), jnp.nan, quality)
    return (out[0], quality[0]) if squeeze else (out, quality)


@functools.partial(jax.jit, static_argnames=("radius", "iterations", "dark"))
def _refine_dots(images, uv, radius: int, iterations: int, dark: bool):
    offs = jnp.arange(-radius, radius + 1, dtype=jnp.float64)
    dv, du = jnp.meshgrid(offs, offs, indexing="ij")
    rr = jnp.sqrt(du**2 + dv**2)
    disc = rr <= radius

    def one_point(img, q):
        def step(_, q):
            patch = _bilinear(img, q[0] + du, q[1] + dv)
            patch = -patch if dark else patch
            ring = rr > radius - 1.0  # the window's outer ring: background level
            background = jnp.sum(jnp.where(disc & ring, patch, 0.0)) / jnp.sum(disc & ring)
            m = jnp.where(disc, jnp.maximum(patch - background, 0.0), 0.0)
            total = jnp.sum(m)
            shift = jnp.where(total > 0, jnp.stack([jnp.sum(m * du), jnp.sum(m * dv)]) / jnp.where(total > 0, total, 1.0), 0.0)
            return q + shift

        return jax.lax.fori_loop(0, iterations, step, q)

    return jax.vmap(jax.vmap(one_point, in_axes=(None, 0)))(images, uv)


def refine_dots(images: Float[Array, "... H W"], uv: Float[Array, "... N 2"], *, radius: int = 6,
                iterations: int = 5, dark: bool = False) -> Float[Array, "... N 2"]:
    """Subpixel centres of circular dot targets: background-subtracted grey centroid.

    Args:
        images: as in :func:`refine_corners`.
        uv: as in :func:`refine_corners`.
        radius: window radius, px: a little larger than the dot's radius.
        iterations: re-centre the window on the estimate this many times.
        dark: dark dots on a bright background (default: bright dots).

    Returns:
        ``(N, 2)`` or ``(F, N, 2)`` refined ``(u, v)``, px.

    Reference: weighted grey-value centroid (e.g. Shortis, Clarke & Short 1994).
    """
    frames, uv, squeeze = _frames_and_points(images, uv)
    r = int(validation.positive("radius", radius, integer=True))
    out = _refine_dots(frames, jnp.nan_to_num(uv, nan=0.0), r, int(iterations), bool(dark))
    out = jnp.where(jnp.isnan(uv), jnp.nan, out)
    return out[0] if squeeze else out


def _images(name, images, *, keep_integers: bool = False):
    """Frames as a JAX array: float64, or (``keep_integers``) 8/16-bit integer frames as
    they are, so that only the sampled windows are converted (a chunk of float64 frames
    is 4-8 times the memory and bandwidth)."""
    if keep_integers and np.asarray(images).dtype.kind in "ui":
        arr = jnp.asarray(images)
        if arr.ndim < 2:
            raise InputError(f"{name} must have at least 2 dimensions (H, W), got shape {tuple(arr.shape)}")
        return arr
    arr = validation.array(name, images, min_ndim=2)
    return jnp.asarray(arr, dtype=jnp.float64)


def _frames_and_points(images, uv):
    frames = _images("images", images, keep_integers=True)
    if frames.ndim == 2:
        frames = frames[None]
    elif frames.ndim != 3:
        raise InputError(f"images must be (H, W) or (F, H, W), got shape {tuple(frames.shape)}")
    uv = jnp.asarray(validation.array("uv", uv, last=2, allow_nan=True))
    squeeze = np.ndim(images) == 2
    if uv.ndim == 2:
        uv = jnp.broadcast_to(uv, (frames.shape[0], *uv.shape))
    if uv.ndim != 3 or uv.shape[0] != frames.shape[0]:
        raise InputError(f"uv must be (N, 2) or (F, N, 2) with F = {frames.shape[0]} frames, got shape "
                         f"{tuple(uv.shape)}")
    return frames, uv, squeeze
