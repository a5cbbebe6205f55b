"""Target-less tracking: subsets of stripes, speckle or natural texture (a sparse DIC).

The engine behind :func:`vgjax.tracking.track` with ``method="lk"`` or ``"sof"``. Every point
is the centre of a ``subset = (h, w)`` window of the reference image (the first frame, or
the mean of the first ``reference_frames``). Frames are streamed from the
:mod:`vgjax.io` readers in chunks; inside a chunk the frames are a ``lax.scan`` and the
points one ``vmap``, so thousands of points cost one compiled call per chunk.

- ``"lk"``: Lucas–Kanade as inverse-compositional Gauss–Newton (Baker & Matthews 2004,
  IJCV 56:221, §3.2) on the zero-normalised SSD (Pan et al. 2013, Exp. Mech. 53:1277:
  robust to the light's offset and gain), with a translation or an affine warp, in two
  passes: all points frame by frame, each frame started from the previous displacement
  plus its velocity, with a few iterations; then the observations that pass lost, each on
  its own and all in parallel, with more iterations — or, where they no longer match, a
  coarse integer ZNCC search of ``search_px`` first (large jumps). The current frame is
  sampled by cubic B-spline interpolation (Unser 1999, IEEE SPM 16(6):22; prefiltered,
  4×4 taps) or Keys' bicubic convolution.
- ``"sof"``: the simplified optical flow of Javh, Slavič & Boltežar (2017), MSSP 88:89:
  one linearised step ``s = Σ g (I_ref − I) / Σ g²`` of the intensity change over the
  subset against the reference's gradient ``g``, at fixed pixels (no interpolation of the
  frames). ``g`` is the cubic B-spline's derivative, the exact one of a band-limited image
  (central differences, low at high spatial frequencies, overstated displacements by
  ~12 %). It assumes motion well below a pixel (for a texture of angular frequency ``ω``
  the step reads ``sin(ω u)/ω`` for ``u``): a point whose displacement since its reference
  exceeds ``rereference_px`` (default 0.25 px: a gain error below ~1.5 % for 5 px stripes)
  takes the first reference shifted there (B-spline interpolation) as its new reference,
  so no reference's error adds up.
- ``direction="gradient"``: the 1-D mode for stripe edges (and any edge): only the
  displacement along each subset's dominant gradient direction is solved for. It avoids
  the aperture problem — along a stripe the image does not change, and a 2-D solve drifts
  there. The other component stays at its start value and is not measured: its standard
  uncertainty is ``inf``.

Only the region of the frames that holds the subsets and a margin (:func:`tracked_region`)
is prefiltered and padded: a few points in a 1-Mpx frame no longer cost the whole frame's
B-spline prefilter per frame.

Each observation also carries its standard uncertainty from the image noise and the
subset's Hessian: ``std = sqrt(σ_e² diag(H⁻¹))`` with ``H = Σ ∇T ∇Tᵀ`` and ``σ_e²`` the
fit's residual variance (both images' noise), px — the Cramér–Rao bound of a subset's
translation in white noise; in the 1-D mode ``(σ_e / sqrt(nᵀ H n), inf)``: along the
direction ``n`` and across it. A reference frame (residual 0) gets ``1/sqrt 2`` of its
point's median (one image's noise).

:func:`select_points` puts a grid (or Shi–Tomasi corners) in a region of interest and
keeps the points whose predicted noise-limited precision is good enough;
:func:`match_subsets` finds the same material points in further calibrated views along
their epipolar curves (ZNCC, then an affine Lucas–Kanade refinement) for the stereo path.
"""

from __future__ import annotations

import functools
import warnings

import jax
import jax.numpy as jnp
import numpy as np

from vgjax import validation
from vgjax.camera import project_points
from vgjax.errors import InputError
from vgjax.host_transfer import aligned_empty
from vgjax.order_statistics import nanmedian
from vgjax.tracking.precision import (BSPLINE_FIR, interpolant_gradients, gradient_noise_floor,
                                      image_noise_std, noise_limited_std)

__all__ = ["select_points", "image_noise_std", "noise_limited_std", "gradient_noise_floor", "track_subsets",
           "tracked_region", "frame_pad", "METHODS", "WARPS", "INTERPOLATIONS"]

#: The target-less methods of :func:`vgjax.tracking.track`.
METHODS = ("lk", "sof")
#: Lucas–Kanade's warps.
WARPS = ("translation", "affine")
INTERPOLATIONS = ("bspline", "bicubic")
#: Gauss–Newton stops when a step moves the subset less than this, px (the translation
#: solver: when the next step, predicted from the last two, would, :func:`_next_step_size`).
TOL_PX = 1e-3


# ----------------------------------------------------------------------------- images


def subset_offsets(subset):
    h, w = subset
    return (h - 1) // 2, (w - 1) // 2


def inside_frame(uv, shape, subset) -> np.ndarray:
    """``(P,)`` True where the ``(h, w)`` subset centred on the rounded ``uv (P, 2)`` px lies
    inside an ``(H, W)`` frame with the one-pixel margin the interpolation and the
    gradients need (the one border test of the trackers, the point selection and the matching;
    NaN rows are False)."""
    hh, hw = subset_offsets(subset)
    H, W = shape
    uv = np.round(np.asarray(uv, float))
    u, v = uv[..., 0], uv[..., 1]
    with np.errstate(invalid="ignore"):
        return (u >= hw + 1) & (u <= W - hw - 2) & (v >= hh + 1) & (v <= H - hh - 2)


def subset_windows(image, centres, subset) -> np.ndarray:
    """``(P, h w)`` pixels of ``image`` in the subsets centred on the integer ``centres (P, 2)``."""
    hh, hw = subset_offsets(subset)
    rows = centres[:, 1, None] + np.arange(-hh, hh + 1)[None]
    cols = centres[:, 0, None] + np.arange(-hw, hw + 1)[None]
    return np.asarray(image)[rows[:, :, None], cols[:, None, :]].reshape(len(centres), -1)


def _subset_gradients(gx, gy, centres, subset) -> np.ndarray:
    """``(P, h w, 2)`` image gradients in each subset."""
    return np.stack([subset_windows(gx, centres, subset), subset_windows(gy, centres, subset)], axis=-1)


#: The 1-D mode's sign convention: a gradient direction ``n`` is taken with ``n_x + n_y >= 0``
#: (pointing right or down). Within this many degrees of its boundary (-45°, i.e. stripes
#: running down to the right) the sign may differ between recordings: :func:`track_subsets` warns.
SIGN_BOUNDARY_DEG = 2.0


def _directions(hessians):
    """``(P, 2)`` unit vectors of each Hessian's largest eigenvalue (the dominant gradient
    direction), signed by the 1-D convention (:data:`SIGN_BOUNDARY_DEG`), and ``(P,)``
    whether each lies within :data:`SIGN_BOUNDARY_DEG` of the convention's boundary."""
    _, vecs = np.linalg.eigh(hessians)
    n = vecs[..., :, -1]
    along = (n[:, 0] + n[:, 1]) / np.sqrt(2.0)  # cosine of the angle to (1, 1)/sqrt 2
    near = np.abs(along) < np.sin(np.radians(SIGN_BOUNDARY_DEG))
    return n * np.where(along < 0, -1.0, 1.0)[:, None], near


def resolve_direction(method: str, direction):
    """``direction="auto"`` as :func:`vgjax.tracking.track` reads it: ``"gradient"`` (the 1-D
    mode) for ``"sof"``, ``None`` (2-D) for ``"lk"``; any other value as given."""
    if isinstance(direction, str) and direction == "auto":
        return "gradient" if method == "sof" else None
    return direction


def check_subset(subset) -> tuple[int, int]:
    if isinstance(subset, (int, np.integer)):
        subset = (int(subset), int(subset))
    try:
        h, w = (int(s) for s in subset)
    except (TypeError, ValueError):
        raise InputError(f"subset must be (h, w) odd pixel sizes, got {subset!r}") from None
    if h < 3 or w < 3 or h % 2 == 0 or w % 2 == 0:
        raise InputError(f"subset must be (h, w) with odd sizes >= 3 px, got {(h, w)}")
    return h, w


def _check_roi(roi, shape):
    H, W = shape
    if roi is None:
        return 0, 0, W, H
    try:
        x, y, w, h = (int(round(float(r))) for r in roi)
    except (TypeError, ValueError):
        raise InputError(f"roi must be (x, y, width, height) px, got {roi!r}") from None
    if w < 1 or h < 1 or x < 0 or y < 0 or x + w > W or y + h > H:
        raise InputError(f"roi (x, y, width, height) = {(x, y, w, h)} must lie inside the {W}x{H} px frame")
    return x, y, w, h


#: How far (px) from the frame's edges :func:`select_points` keeps every subset (it was 1 px).
#: Nearer, the B-spline interpolant depends on what lies beyond the edge (the prefilter mirrors
#: the frame there; the taps and the motion reach past it), which the reported std leaves out:
#: on the showcase clip's default points with a 1-px margin, every observation that the first
#: pass lost (462 of 50 325) was an edge subset's (``benchmarks/results/lk_first_pass.md``), and
#: on its real frame moved by known sub-pixel shifts the same texture positions fell within
#: their std's 95 % interval 77.8 % of the time 1–3 px from an edge with the tape's dark edge
#: beyond it, 96.4 % 5–7 px in (87.0 % either way at an edge with little texture beyond:
#: ``benchmarks/results/lk_std_coverage.md``).
EDGE_MARGIN_PX = 4


def select_points(frame, *, roi=None, grid=None, subset=(11, 11), method: str = "grid",
                  direction=None, max_std_px: float = 0.05, max_points: int = 2000, interpolation: str = "bspline",
                  noise_std=None, return_std: bool = False, edge_margin_px: int = EDGE_MARGIN_PX) -> np.ndarray:
    """Points to track without targets: a grid (or Shi–Tomasi corners) in a region of interest,
    kept where the subset's texture promises a precise displacement.

    A point is kept when its predicted noise-limited standard uncertainty (the larger
    component; along its gradient direction with ``direction="gradient"``) is at most
    ``max_std_px``: :func:`noise_limited_std` of the subset's Hessian ``H`` of the
    Lucas–Kanade tracker's residual Jacobian (its own gradients, ``interpolation``, less
    their mean and their part along the template: the zero-normalised match estimates the
    subset's mean and gain too) with the residual variance ``2 σ²`` of a frame against its
    reference, ``σ`` the frame's noise (:func:`image_noise_std`) — the formula and the
    Jacobian with which :func:`vgjax.tracking.track` then reports ``std``.
    A flat subset (a saturated area) has no precision and is never kept. On stripes, a
    2-D solve has no precision along the stripes: use ``direction="gradient"``.

    Args:
        frame: ``(H, W)`` reference frame.
        roi: ``(x, y, width, height)`` px, default the whole frame. The grid starts at its
            corner (at least half a subset and 1 px inside the frame), and the points whose
            subsets come within ``edge_margin_px`` of the frame's edges are left out.
        grid: grid step, px (default: half the subset, so neighbouring subsets overlap by half).
        subset: ``(h, w)`` odd subset size, px.
        method: ``"grid"`` or ``"shi-tomasi"`` (``cv2.goodFeaturesToTrack``, at most
            ``max_points``, ``grid`` apart).
        direction: ``None`` (2-D) or ``"gradient"`` (the 1-D mode of :func:`vgjax.tracking.track`).
        max_std_px: the worst predicted precision kept, px.
        max_points: at most this many points (the most precise).
        interpolation: the tracker's: ``"bspline"`` (Lucas–Kanade's default) or
            ``"bicubic"`` (its Keys' kernel); the simplified optical flow's gradients are
            the B-spline's.
        noise_std: the frames' noise, grey levels (default: :func:`image_noise_std` of ``frame``).
        return_std: also return the predicted ``std``.
        edge_margin_px: how far (px, at least 1) every subset stays inside the frame's edges
            (default :data:`EDGE_MARGIN_PX`; nearer, the reported std leaves out the content
            that moves in from beyond the edge).

    Returns:
        ``(P, 2)`` pixel positions ``(u, v)``, px, on whole pixels, sorted by row then
        column; with ``return_std`` also their predicted ``(P, 2)`` std, px (of ``u`` and
        ``v``, or along and across the gradient, as :attr:`vgjax.tracking.Tracks.std`).

    Raises:
        InputError: bad arguments, or no point in the ROI reaches ``max_std_px`` (the message
            gives the best precision found).
    """
    import cv2

    img = np.asarray(frame, dtype=np.float64)
    if img.ndim != 2:
        raise InputError(f"frame must be an (H, W) image, got shape {img.shape}")
    h, w = check_subset(subset)
    hh, hw = subset_offsets((h, w))
    x, y, rw, rh = _check_roi(roi, img.shape)
    step = max(1, (min(h, w) + 1) // 2) if grid is None else int(validation.positive("grid", grid, integer=True))
    if method not in ("grid", "shi-tomasi"):
        raise InputError(f"method must be 'grid' or 'shi-tomasi', got {method!r}")
    if direction not in (None, "gradient"):
        raise InputError(f"direction must be None or 'gradient', got {direction!r}")
    max_std_px = validation.positive("max_std_px", max_std_px)
    max_points = int(validation.positive("max_points", max_points, integer=True))
    e = int(validation.positive("edge_margin_px", edge_margin_px, integer=True))
    if interpolation not in INTERPOLATIONS:
        raise InputError(f"interpolation must be one of {INTERPOLATIONS}, got {interpolation!r}")
    sigma = image_noise_std(img) if noise_std is None else validation.positive("noise_std", noise_std)
    H, W = img.shape
    # the grid from the roi's corner (default: the frame's, a subset's half and 1 px in); the
    # points whose subsets come within e px of the frame's edges are left out
    u_lo, v_lo = max(x, hw + 1), max(y, hh + 1)
    lo = np.array([max(u_lo, hw + e), max(v_lo, hh + e)])
    hi = np.array([min(x + rw - 1, W - 1 - hw - e), min(y + rh - 1, H - 1 - hh - e)])
    margin = f"edge_margin_px = {e} (default EDGE_MARGIN_PX = {EDGE_MARGIN_PX})"
    if np.any(lo > hi):
        raise InputError(f"roi {(x, y, rw, rh)} leaves no room for a {h}x{w} px subset {e} px inside the {W}x{H} "
                         f"frame's edges ({margin}); give a smaller edge_margin_px to track nearer the edges")
    if method == "grid":
        vv, uu = np.mgrid[v_lo:hi[1] + 1:step, u_lo:hi[0] + 1:step]
        centres = np.stack([uu.ravel(), vv.ravel()], axis=1)
        centres = centres[np.all(centres >= lo, axis=1)]
        if centres.size == 0:
            raise InputError(f"roi {(x, y, rw, rh)}: no point of its {step}-px grid lies {e} px inside the frame's "
                             f"edges ({margin}): use a smaller grid or move the roi")
    else:
        crop = img[lo[1]:hi[1] + 1, lo[0]:hi[0] + 1].astype(np.float32)
        found = cv2.goodFeaturesToTrack(crop, maxCorners=max_points, qualityLevel=0.01, minDistance=step,
                                        blockSize=min(h, w) | 1)
        if found is None:
            raise InputError("no Shi-Tomasi corners in the roi: the texture has no corners (stripes?): use "
                             "method='grid' with direction='gradient'")
        centres = np.round(found.reshape(-1, 2)).astype(int) + lo
    g = _subset_gradients(*interpolant_gradients(img, interpolation), centres, (h, w))
    n = _directions(np.einsum("pni,pnj->pij", g, g))[0] if direction == "gradient" else None
    templ_zm = subset_windows(np.asarray(img, dtype=np.float64), centres, (h, w))
    templ_zm -= templ_zm.mean(axis=1, keepdims=True)
    jac = np.asarray(_normalised_gradient(g, templ_zm, np.linalg.norm(templ_zm, axis=1)))  # the LK tracker's
    Hs = np.einsum("pni,pnj->pij", jac, jac)
    stds = np.asarray(noise_limited_std(Hs, 2.0 * sigma**2, n, gradient_noise_floor(h * w, sigma**2, interpolation)))
    std = stds[:, 0] if direction == "gradient" else stds.max(axis=1)
    keep = np.nonzero(std <= max_std_px)[0]
    if keep.size == 0:
        best = float(np.min(std)) if std.size else float("nan")
        hint = "" if direction == "gradient" else "; on stripes use direction='gradient'"
        raise InputError(f"no point of the roi reaches max_std_px = {max_std_px:g} px (the best predicted precision "
                         f"is {best:.3g} px at noise {sigma:.3g} grey levels): raise max_std_px, enlarge the "
                         f"subset or move the roi onto texture{hint}")
    keep = keep[np.argsort(std[keep], kind="stable")[:max_points]]
    keep = keep[np.lexsort((centres[keep, 0], centres[keep, 1]))]
    pts = centres[keep].astype(np.float64)
    return (pts, stds[keep]) if return_std else pts


# ----------------------------------------------------------------------------- interpolation

#: Lucas–Kanade's image arithmetic (the frames' interpolation coefficients, the templates and
#: their gradients, the residuals and the Gauss–Newton steps); the displacements accumulate in
#: float64, and each subset's Hessian, its inverse and its std come from its residual's
#: Jacobian in float64 (a singular Hessian stays singular: std ``inf``). How close to float64 it stays:
#: ``tests/test_subsets.py``; what it saves: ``benchmarks/results/lk_points.md``. The
#: simplified optical flow stays in float64.
LK_IMAGE_DTYPE = jnp.float32


def _kernel_weights(f, interpolation: str):
    """``(4,)`` weights of the taps at offsets -1, 0, 1, 2 for a sample at fraction ``f`` in [0, 1)."""
    if interpolation == "bspline":  # cubic B-spline basis (on prefiltered coefficients)
        return jnp.stack([(1 - f) ** 3 / 6, (3 * f**3 - 6 * f**2 + 4) / 6, (-3 * f**3 + 3 * f**2 + 3 * f + 1) / 6,
                          f**3 / 6])
    a = -0.5  # Keys (1981) cubic convolution

    def near(s):
        return (a + 2) * s**3 - (a + 3) * s**2 + 1

    def far(s):
        return a * s**3 - 5 * a * s**2 + 8 * a * s - 4 * a

    return jnp.stack([far(1 + f), near(f), near(1 - f), far(2 - f)])


def padded_coefficients(frames, interpolation, pad: int, dtype=np.float64) -> np.ndarray:
    """``(n, H + 2 pad, W + 2 pad)`` interpolation coefficients of ``(n, H, W)`` frames in
    ``dtype`` (float64 or float32: Lucas–Kanade's :data:`LK_IMAGE_DTYPE`), each edge repeated
    ``pad`` px outwards: the cubic B-spline prefilter (mirror boundaries, a separable FIR) for
    ``"bspline"``, the frames themselves for ``"bicubic"`` or ``None``. Filtered into the
    padded array in ``dtype``, straight from 8-bit, signed 16-bit or float32 samples (other
    types, unsigned 16-bit among them, are converted to ``dtype`` a frame at a time first:
    OpenCV filters unsigned 16-bit samples into floats more slowly than it converts them and
    filters floats), aligned so that ``jax.device_put`` on the CPU takes it without a copy
    (:mod:`vgjax.host_transfer`)."""
    import cv2

    frames = np.asarray(frames)
    dtype = np.dtype(dtype)
    if dtype not in (np.float32, np.float64):
        raise InputError(f"dtype must be float32 or float64, got {dtype}")
    n, H, W = frames.shape
    out = aligned_empty((n, H + 2 * pad, W + 2 * pad), dtype)  # jax.device_put aliases it on the CPU
    core = out[:, pad:pad + H, pad:pad + W]
    if interpolation == "bspline":
        # OpenCV filters these source types into either depth at its float speed
        direct = frames.dtype in (np.uint8, np.int16, np.float32) or frames.dtype == dtype
        kernel = BSPLINE_FIR.astype(dtype)
        depth = cv2.CV_32F if dtype == np.float32 else cv2.CV_64F
        for i, frame in enumerate(frames):
            cv2.sepFilter2D(frame if direct else np.asarray(frame, dtype), depth, kernel, kernel, dst=core[i],
                            borderType=cv2.BORDER_REFLECT_101)
    else:
        core[...] = frames
    out[:, :pad, pad:pad + W] = out[:, pad:pad + 1, pad:pad + W]
    out[:, pad + H:, pad:pad + W] = out[:, pad + H - 1:pad + H, pad:pad + W]
    out[:, :, :pad] = out[:, :, pad:pad + 1]
    out[:, :, pad + W:] = out[:, :, pad + W - 1:pad + W]
    return out


def _sample_shifted(coeffs, corner, shift, size, interpolation: str):
    """An ``size = (h, w)`` window of the image whose top-left pixel sits at ``corner + shift``
    (``corner`` integer ``(u, v)`` in the padded image, ``shift (2,)`` real), by separable
    4-tap interpolation: one integer slice and two 1-D filters."""
    h, w = size
    base = jnp.floor(shift)
    f = shift - base
    start = (corner + base).astype(jnp.int32) - 1
    patch = jax.lax.dynamic_slice(coeffs, (start[1], start[0]), (h + 3, w + 3))
    wx, wy = (_kernel_weights(f[i], interpolation).astype(coeffs.dtype) for i in (0, 1))
    rows = wy[0] * patch[0:h] + wy[1] * patch[1:h + 1] + wy[2] * patch[2:h + 2] + wy[3] * patch[3:h + 3]
    return wx[0] * rows[:, 0:w] + wx[1] * rows[:, 1:w + 1] + wx[2] * rows[:, 2:w + 2] + wx[3] * rows[:, 3:w + 3]


def _sample_points(coeffs, u, v, interpolation: str):
    """The image at real positions ``u, v`` (any equal shapes, padded-image px), 4×4 taps."""
    H, W = coeffs.shape
    bu, bv = jnp.floor(u), jnp.floor(v)
    wu = _kernel_weights(u - bu, interpolation)  # (4, ...)
    wv = _kernel_weights(v - bv, interpolation)
    iu = jnp.clip(bu.astype(jnp.int32)[None] + jnp.arange(-1, 3).reshape((4,) + (1,) * u.ndim), 0, W - 1)
    iv = jnp.clip(bv.astype(jnp.int32)[None] + jnp.arange(-1, 3).reshape((4,) + (1,) * v.ndim), 0, H - 1)
    taps = coeffs[iv[:, None], iu[None, :]]  # (4, 4, ...) rows x columns
    return jnp.einsum("ij...,i...,j...->...", taps, wv, wu)


# ----------------------------------------------------------------------------- per-point solvers


def _zero_mean(templ):
    """``(templ - mean, its norm)``: the template side of :func:`_znssd_residual`."""
    templ_zm = templ - jnp.mean(templ)
    return templ_zm, jnp.sqrt(jnp.sum(templ_zm**2))


def _znssd_residual(sample, templ_zm, templ_norm):
    """Zero-normalised residual ``e`` (template units) and ZNCC of a sampled window."""
    zm = sample - jnp.mean(sample)
    norm = jnp.sqrt(jnp.sum(zm**2))
    e = zm * (templ_norm / jnp.maximum(norm, 1e-12)) - templ_zm
    zncc = jnp.sum(zm * templ_zm) / jnp.maximum(norm * templ_norm, 1e-12)
    return e, zncc


def _normalised_gradient(grad, templ_zm, templ_norm):
    """The Jacobian of the zero-normalised residual (:func:`_znssd_residual`) with respect to
    a subset's warp parameters at the match: their steepest-descent images (for a
    translation, the gradients) less their mean and their projection on its zero-mean
    template (the mean and the gain that ZNSSD estimates with them). Its Hessian is the
    Fisher information of the parameters with those two nuisances (a Schur complement): at
    an edge, where the gradients have a mean, less than the gradients' own.

    Args:
        grad: ``(..., N, k)`` the steepest-descent images, ``N`` the subset's pixels, ``k``
            parameters (2 for a translation, grey levels/px).
        templ_zm: ``(..., N)`` the template less its mean (grey levels).
        templ_norm: ``(...)`` its norm.

    Returns:
        ``(..., N, k)``, in ``grad``'s units, float64 (in float32 a singular Hessian, a
        straight edge in 2-D, would keep a determinant of rounding and a finite std).

    Reference: Pan, Li & Tong 2013, Exp. Mech. 53:1277 (IC-GN with ZNSSD); Kay 1993,
    *Fundamentals of Statistical Signal Processing*, Ch. 3 (the bound of one parameter of a
    vector: its block of the inverse Fisher information).
    """
    grad, templ_zm, templ_norm = (jnp.asarray(x, dtype=jnp.float64) for x in (grad, templ_zm, templ_norm))
    grad = grad - jnp.mean(grad, axis=-2, keepdims=True)
    beta = jnp.einsum("...n,...nk->...k", templ_zm, grad) / jnp.maximum(templ_norm**2, 1e-24)[..., None]
    return grad - templ_zm[..., None] * beta[..., None, :]


def _coarse_search(coeffs, corner, d0, templ_zm, templ_norm, size, search: int):
    """Integer shift (-search..search)² around ``d0`` with the best ZNCC (whole-pixel samples)."""
    h, w = size
    base = jnp.round(d0)
    start = (corner + base).astype(jnp.int32) - search
    region = jax.lax.dynamic_slice(coeffs, (start[1], start[0]), (h + 2 * search, w + 2 * search))
    shifts = jnp.arange(-search, search + 1)

    def score(dv, du):
        win = jax.lax.dynamic_slice(region, (dv + search, du + search), (h, w))
        return _znssd_residual(win.ravel(), templ_zm, templ_norm)[1]

    scores = jax.vmap(lambda dv: jax.vmap(lambda du: score(dv, du))(shifts))(shifts)
    k = jnp.argmax(scores)
    dv, du = shifts[k // (2 * search + 1)], shifts[k % (2 * search + 1)]
    return d0 + jnp.array([du, dv], dtype=d0.dtype)


#: Steps after which the 1-D translation solver gives up a subset that still does not match
#: (:func:`_lk_translation`'s ``min_correlation``; the first pass's): a lost subset no longer
#: holds its frame's batch for all the first pass's iterations. On the showcase clip's
#: default points with ``select_points``' former 1-px edge margin (671; its edge subsets lose
#: their match) none of the 462 observations unmatched after three steps matched within 20
#: (``benchmarks/results/lk_first_pass.md``, with the first pass's
#: time); in whole track calls one of its 50 325 observations that the code before
#: recovered is lost instead (the second pass searches from its start and does not find
#: it), the displacements of the rest unchanged to 4e-4 px (a one-off check).
_STEPS_BEFORE_GIVING_UP = 3
#: The translation solver stops on the next step's predicted size (:func:`_next_step_size`)
#: only after a step within this many times its tolerance.
_PREDICTION_WITHIN_TOLERANCES = 10
#: The largest share of its residual's sum of squares that the 1-D mode's last step may take
#: off (its linear prediction, :func:`_lk_translation`) for the solver to stop on the next
#: step's predicted size; above it, one step more.
_LINEAR_REDUCTION_SHARE = 0.01


def _next_step_size(size, previous, tol):
    """What is left of a Gauss–Newton solve after its last step (px), predicted from the last
    two, ``size`` and ``previous`` (0 before the first), at their rate ``r = size /
    previous``: the geometric tail ``size r / (1 - r)`` of the steps to come, where that is
    below ``size``; a solver stopping once it is below ``tol`` saves the evaluation that
    would only confirm convergence. Where the rate is not yet known or above 1/2, or the
    last step was more than :data:`_PREDICTION_WITHIN_TOLERANCES` times ``tol``, it is
    ``size`` itself (the stop on the last step). On the showcase clip the displacements
    ended within ``tol`` of fully converged ones (``tests/test_subsets.py``)."""
    rate = jnp.where(previous > size, size / previous, 1.0)
    predicted = size * jnp.minimum(1.0, rate / (1.0 - rate))  # (rate 1: inf, so size)
    return jnp.where(size <= _PREDICTION_WITHIN_TOLERANCES * tol, predicted, size)


def _lk_translation(coeffs, corner, d_start, templ, grad, direction, size, interpolation, max_iterations, tol,
                    one_d_only: bool = False, window_axes: bool = False, min_correlation=None):
    """Inverse-compositional Gauss–Newton, translation warp, ZNSSD (per point).

    ``grad (N, 2)`` template gradients, ``direction (2,)`` zeros for 2-D, else the unit
    vector of the 1-D mode. The steps take the residual's Jacobian, the gradient less its
    mean and its part along the template (:func:`_normalised_gradient`; the gradient alone
    made the steps short wherever a subset's gradient has a mean, at an edge: linear
    convergence, at a rate of 0.6 seen on the real striped clip). ``one_d_only`` (static):
    every point is in the 1-D mode, whose step is rank one, ``n (g_n . e) / |g_n|^2`` with
    ``g_n`` that Jacobian along ``n`` (what ``H^-1 sd^T e`` is there; one reduction instead
    of a batched product); ``window_axes`` (static): the window's sums over its ``(h, w)``
    axes instead of its ``h w`` values in a row (:func:`uses_window_axes`);
    ``min_correlation`` (with ``one_d_only``): a subset whose ZNCC is still below it after
    :data:`_STEPS_BEFORE_GIVING_UP` steps stops there, unmatched (``last`` 0; a lost subset
    would otherwise hold its batch for ``max_iterations``; the trackers' second pass
    searches for it). Returns ``(d (2,), zncc, std (2,), converged, last)``, ``last`` the
    next step's predicted size, px (:func:`_next_step_size`; above ``tol``: the iterations
    ran out)."""
    window = size if window_axes else (-1,)
    templ_zm, templ_norm = _zero_mean(templ.reshape(window))
    one_d = jnp.any(direction != 0)
    # the subset's constants in float64 whatever the images' dtype (LK_IMAGE_DTYPE); the
    # residual's Jacobian: the gradient less its part along the normalisation's nuisances
    jac_wide = _normalised_gradient(grad, templ_zm.ravel(), templ_norm)
    direction = direction.astype(jnp.float64)
    jac_n = jac_wide @ direction  # (N,) along the 1-D mode's direction
    sd_wide = jnp.where(one_d, jac_n[:, None] * direction[None, :], jac_wide)  # (N, 2)
    sd = sd_wide.astype(grad.dtype)
    H = sd_wide.T @ sd_wide
    H = jnp.where(one_d, H + jnp.outer(direction[::-1] * jnp.array([1.0, -1.0]),
                                       direction[::-1] * jnp.array([1.0, -1.0])) * jnp.trace(H), H)
    Hinv = jnp.linalg.inv(H)

    if one_d_only:
        gn = jac_n.astype(grad.dtype).reshape(window)  # the 1-D mode's steepest descent
        gn_norm2 = jnp.sum(jac_n**2)
        if min_correlation is not None:
            lost_e2 = 2.0 * (1.0 - min_correlation) * templ_norm.astype(jnp.float64) ** 2

    def step(d):
        e, zncc = _znssd_residual(_sample_shifted(coeffs, corner, d, size, interpolation).reshape(window), templ_zm,
                                  templ_norm)
        delta = direction * (jnp.sum(gn * e) / gn_norm2) if one_d_only else Hinv @ (sd.T @ e.ravel())
        return delta, e, zncc

    def body(state):
        d, _, previous, it, e2 = state
        delta, e, _ = step(d)
        step_px = jnp.max(jnp.abs(delta))
        ahead = _next_step_size(step_px, previous, tol)
        if one_d_only:  # the sum of squares at d - delta: less the step's linear reduction, where small
            e2_start, reduction = jnp.sum(e * e).astype(jnp.float64), jnp.sum(delta**2) * gn_norm2
            small = reduction <= _LINEAR_REDUCTION_SHARE * e2_start
            # unmatched at d after the first steps (|e|^2 = 2 |t|^2 (1 - zncc)): lost, stop
            lost = ((it >= _STEPS_BEFORE_GIVING_UP) & (e2_start > lost_e2) if min_correlation is not None
                    else jnp.asarray(False))
            e2 = jnp.where(small & ~lost, jnp.maximum(e2_start - reduction, 0.0), e2_start)
            ahead = jnp.where(lost, 0.0, jnp.where(small, ahead, step_px))
        return d - delta, ahead, step_px, it + 1, e2

    # in the 1-D mode no evaluation follows at ``d`` (one of the typical 2-3 per frame): the
    # residual's sum of squares is its last start's less that step's linear reduction
    # ``|delta|^2 |g_n|^2`` where that is at most _LINEAR_REDUCTION_SHARE of it (else the
    # start's own, and no stop on the predicted step), and the ZNCC follows from it. On the
    # real clip the std stays within 2 % of a converged solve's (tests/test_subsets.py; its own sampling error
    # is about 8 %). In 2-D a step can be a tenth of a pixel along stripes: the residual is
    # taken at ``d``.
    d, last, _, _, e2 = jax.lax.while_loop(lambda s: (s[1] > tol) & (s[3] < max_iterations), body,
                                            (d_start, jnp.inf, 0.0, 0, 0.0))
    if one_d_only:  # |e|^2 = 2 |t|^2 (1 - zncc) for the zero-normalised residual
        zncc = (1.0 - e2 / jnp.maximum(2.0 * templ_norm.astype(jnp.float64) ** 2, 1e-24)).astype(templ.dtype)
    else:
        _, e, zncc = step(d)
        e2 = jnp.sum(e * e)
    n_params = jnp.where(one_d, 1.0, 2.0)
    # the mean and the gain are taken by the normalisation
    var_e = e2.astype(jnp.float64) / jnp.maximum(templ.size - n_params - 2, 1)
    # the Fisher information of d with the mean and the gain estimated too: the Jacobian's
    # Hessian (the gradient's alone promised up to several times too small a std at edges);
    # the template's noise: half the residual's (one of the two images)
    std = noise_limited_std(jac_wide.T @ jac_wide, var_e, direction,
                            gradient_noise_floor(templ.size, var_e / 2, interpolation))
    return d, zncc, std, _converged(last, std, tol), last


#: Subsets per operation below which Lucas–Kanade sums a window over its two axes
#: (:func:`uses_window_axes`).
_WINDOW_AXES_BELOW_LANES = 64


def uses_window_axes(lanes: int) -> bool:
    """Whether the translation solver of ``lanes`` subsets at a time (a static shape) sums
    each window over its ``(h, w)`` axes rather than its ``h w`` values in a row. XLA:CPU
    rewrites a sum along one axis of more than 32 values into partial sums and a sum of
    them, more kernels per iteration (seen in the optimised HLO); on this project's 2-core
    machine that made the first pass of a few tens of subsets several times slower, while
    from 64 on the sums in a row were as fast or a little faster (one-off timings, no
    benchmark row)."""
    return lanes < _WINDOW_AXES_BELOW_LANES


def _converged(last_step, std, tol):
    """A subset has converged when its last Gauss–Newton step (the translation solver's: the
    next one, predicted, :func:`_next_step_size`) was below ``tol`` px, or below a
    quarter of its own noise-limited uncertainty (where the template and the frame differ,
    e.g. in changing light, convergence is linear, and steps far inside the noise change
    nothing that matters; the 1-D mode's ``inf`` across is left out)."""
    return last_step <= jnp.maximum(tol, 0.25 * jnp.max(jnp.where(jnp.isfinite(std), std, 0.0)))


def _affine_matrix(p):
    """3×3 matrix of the affine warp ``x' = x + (p0 + p2 x + p3 y, p1 + p4 x + p5 y)``."""
    return jnp.array([[1 + p[2], p[3], p[0]], [p[4], 1 + p[5], p[1]], [0.0, 0.0, 1.0]])


def lk_affine(coeffs, corner, d_start, templ, grad, size, interpolation, max_iterations, tol):
    """Inverse-compositional Gauss–Newton, affine warp about the subset centre, ZNSSD (per point).
    Returns ``(d (2,) translation of the centre, zncc, std (2,), converged, A (2, 2), last)``,
    ``A`` the warp's linear part (a point at ``x`` from the centre moves by ``d + (A - I) x``),
    ``last`` the size of the last step, px (above ``tol``: the iterations ran out)."""
    hh, hw = subset_offsets(size)
    yy, xx = jnp.mgrid[-hh:hh + 1, -hw:hw + 1]
    x, y = xx.ravel().astype(coeffs.dtype), yy.ravel().astype(coeffs.dtype)
    gx, gy = grad[:, 0], grad[:, 1]
    sd = jnp.stack([gx, gy, gx * x, gx * y, gy * x, gy * y], axis=1)  # (N, 6): dT/dp at p = 0
    templ_zm, templ_norm = _zero_mean(templ)
    sd_wide = _normalised_gradient(sd, templ_zm, templ_norm)  # float64 (as in _lk_translation)
    sd = sd_wide.astype(sd.dtype)
    Hinv = jnp.linalg.inv(sd_wide.T @ sd_wide)
    centre = corner + jnp.array([hw, hh], dtype=coeffs.dtype)

    def step(M):
        u = centre[0] + M[0, 0] * x + M[0, 1] * y + M[0, 2]
        v = centre[1] + M[1, 0] * x + M[1, 1] * y + M[1, 2]
        e, zncc = _znssd_residual(_sample_points(coeffs, u, v, interpolation), templ_zm, templ_norm)
        return Hinv @ (sd.T @ e), e, zncc

    def body(state):
        M, _, it = state
        dp, _, _ = step(M)
        M = M @ jnp.linalg.inv(_affine_matrix(dp))
        return M, jnp.max(jnp.abs(dp[:2])) + jnp.max(jnp.abs(dp[2:])) * max(hh, hw), it + 1

    M0 = jnp.eye(3).at[0, 2].set(d_start[0]).at[1, 2].set(d_start[1])
    M, last, it = jax.lax.while_loop(lambda s: (s[1] > tol) & (s[2] < max_iterations), body, (M0, jnp.inf, 0))
    _, e, zncc = step(M)
    var_e = jnp.sum(e.astype(jnp.float64) ** 2) / jnp.maximum(e.size - 8, 1)
    std = jnp.sqrt(var_e * jnp.diag(Hinv)[:2])
    return M[:2, 2], zncc, std, _converged(last, std, tol), M[:2, :2], last


# ----------------------------------------------------------------------------- chunk engines


class SubsetSetup:
    """Per-camera templates, gradients and directions of the subsets (host arrays)."""

    def __init__(self, reference, uv0, subset, direction, pad, interpolation="bicubic"):
        self.subset = subset
        hh, hw = subset_offsets(subset)
        self.centres = np.round(uv0).astype(int)  # (P, 2) integer subset centres
        self.offset = uv0 - self.centres  # each point's sub-pixel place in its subset
        self.corners = self.centres - [hw, hh] + pad  # top-left pixel in the padded frame
        # the gradient of the interpolant at the pixels (consistent steps: quadratic convergence)
        self.templ = subset_windows(np.asarray(reference, dtype=np.float64), self.centres, subset)
        self.grad = _subset_gradients(*interpolant_gradients(reference, interpolation), self.centres, subset)
        hess = np.einsum("pni,pnj->pij", self.grad, self.grad)
        self.near_sign_boundary = np.zeros(len(uv0), bool)  # gradient directions whose sign may flip
        if direction is None:
            self.directions = np.zeros((len(uv0), 2))
        else:
            gradient = isinstance(direction, str)  # "gradient"; else given directions, (2,) or (P, 2)
            d = np.zeros((len(uv0), 2)) if gradient else np.broadcast_to(np.asarray(direction, float), (len(uv0), 2))
            norm = np.linalg.norm(d, axis=1, keepdims=True)
            grad_dir, near = _directions(hess)
            free = norm[:, 0] == 0  # "gradient", or a zero row of given directions: the gradient's
            self.directions = np.where(free[:, None], grad_dir, d / np.where(norm > 0, norm, 1.0))
            self.near_sign_boundary = free & near


@functools.partial(jax.jit, static_argnames=("size", "warp", "interpolation", "search", "max_iterations", "one_d",
                                             "frames_per_step", "give_up"))
def _lk_chunk(coeffs, corners, templ, grad, directions, offsets, state, min_correlation, tol, *, size, warp,
              interpolation, search, max_iterations, one_d=False, frames_per_step=1, give_up=False):
    """Lucas–Kanade over a chunk of frames ``coeffs (n, Hp, Wp)``: scan over frames, vmap over
    points (``offsets (P, 2)``: each point's place in its subset, px, from its centre).
    ``state = (d, v)``: each point's last good displacement and its velocity per
    frame, ``(P, 2)`` px; frame by frame, a frame starts at ``d + v`` (vibration is smooth
    at high frame rates). ``frames_per_step = K`` (static, dividing ``n``): the scan takes K
    frames at a time, all points of all K in parallel, every one of them started from ``d``
    (few points: K frames' subsets share each operation's fixed cost; K = 1 is the
    frame-by-frame scan; :func:`frames_per_step`). Where a subset of such a block matched
    more than :data:`BLOCK_REACH_PX` from its start, the block is solved again frame by
    frame (on fast motion a frame far from the block's start can fall in the basin of the
    next stripe: a whole period off); a kept block hands on each point's last good
    displacement in it and the step to it where the frame before is good too (else 0).
    ``one_d``: every point in the 1-D mode (:func:`_lk_translation`'s ``one_d_only``);
    ``give_up`` (static): :func:`_lk_point`'s, for a first pass that a second one follows.
    Returns per frame ``d (n, P, 2)``, ``zncc``, ``std``, ``good``, the start, and the last
    state."""
    K, (n, Hp, Wp), P = frames_per_step, coeffs.shape, corners.shape[0]

    def points(image, subset_corners, *arrays):  # all subsets of one image at once
        point = functools.partial(_lk_point, size=size, warp=warp, interpolation=interpolation, search=search,
                                  max_iterations=max_iterations, tol=tol, min_correlation=min_correlation, one_d=one_d,
                                  window_axes=uses_window_axes(subset_corners.shape[0]), give_up=give_up)
        return jax.vmap(point, in_axes=(None, 0, 0, 0, 0, 0, 0))(image, subset_corners, *arrays)

    # the frames one above the other, (n Hp, Wp) (a reshape, no copy), and each point's subset in
    # each frame of a block: K P subsets of one image, gathered straight from it (a scan over the
    # blocks' images would copy each; a subset more than the padding past its frame reads the
    # next frame's edge instead of a clamped window)
    image = coeffs.reshape(n * Hp, Wp)
    # the corners in the image's float type where it holds every row exactly (float32: 2**24)
    corner_dtype = coeffs.dtype if n * Hp < 2**24 else jnp.float64
    shifts = jnp.arange(K, dtype=corners.dtype)[:, None, None] * jnp.array([0, Hp], dtype=corners.dtype)
    corners_f = (corners[None] + shifts).reshape(K, P, 2).astype(corner_dtype)
    per_subset = tuple(jnp.tile(x, (K,) + (1,) * (x.ndim - 1)) for x in (templ, grad, directions, offsets))

    def frame_by_frame(corners_b, carry):
        def frame_step(carry, corners_k):
            d_last, v = carry
            d, zncc, std, good, _ = points(image, corners_k, templ, grad, directions, offsets, d_last + v)
            ok = good[:, None]  # a lost point restarts where it was last good, at rest
            return (jnp.where(ok, d, d_last), jnp.where(ok, d - d_last, 0.0)), (d, zncc, std, good, d_last + v)

        return jax.lax.scan(frame_step, carry, corners_b)

    def block_at_once(corners_b, carry):
        anchor, _ = carry
        start = jnp.broadcast_to(anchor, (K, P, 2))  # every frame of the block from the last good displacement
        out = points(image, corners_b.reshape(K * P, 2), *per_subset, start.reshape(K * P, 2))
        d, zncc, std, good, _ = (x.reshape(K, P, *x.shape[1:]) for x in out)
        return _last_good_state(d, good, anchor, jnp), (d, zncc, std, good, start)

    def block_step(carry, b):
        corners_b = corners_f + jnp.array([0, K * Hp], dtype=corner_dtype) * b.astype(corner_dtype)
        if K == 1:
            return frame_by_frame(corners_b, carry)
        block_carry, out = block_at_once(corners_b, carry)
        d, zncc, _, _, start = out
        # a subset matched far from its start (or at no finite place) may have slipped to the
        # next stripe; one not matched goes to the second pass's search from its start anyway
        far = (zncc >= min_correlation) & ~(jnp.max(jnp.abs(d - start), axis=-1) <= BLOCK_REACH_PX)
        return jax.lax.cond(jnp.any(far), frame_by_frame, lambda *_: (block_carry, out), corners_b, carry)

    state, out = jax.lax.scan(block_step, state, jnp.arange(n // K))
    return tuple(x.reshape(n, *x.shape[2:]) for x in out), state


def _lk_point(frame, corner, T, G, n, offset, d0, *, size, warp, interpolation, search, max_iterations, tol,
              min_correlation, one_d=False, window_axes=False, give_up=False):
    """One subset in one frame: coarse search (``search > 0``), then Gauss–Newton from there.
    Returns ``(d (2,), zncc, std (2,), good, running)`` of the point at ``offset`` from the
    subset's centre (the affine warp moves it by its linear part too; in the 1-D mode ``d``
    lies along ``n``), ``running`` True where Gauss–Newton stopped at ``max_iterations``
    before a step (translation: a predicted step) below ``tol`` (more iterations would go on
    from ``d``); ``window_axes``: :func:`_lk_translation`'s; ``give_up`` (the first pass,
    whose lost subsets the second pass searches for): the 1-D translation stops a subset
    that does not match after the first steps (:func:`_lk_translation`'s ``min_correlation``)."""
    start = d0 if search == 0 else _coarse_search(frame, corner, d0, *_zero_mean(T), size, search)
    if warp == "affine":
        d, zncc, std, conv, A, last = lk_affine(frame, corner, start, T, G, size, interpolation, max_iterations, tol)
        d = d + (A - jnp.eye(2)) @ offset
    else:
        d, zncc, std, conv, last = _lk_translation(frame, corner, start, T, G, n, size, interpolation,
                                                   max_iterations, tol, one_d, window_axes,
                                                   min_correlation if give_up else None)
    d = jnp.where(jnp.any(n != 0), jnp.dot(d, n) * n, d)
    return d, zncc, std, conv & (zncc >= min_correlation) & jnp.all(jnp.isfinite(d)), last > tol


#: Observations per call of the second pass (bounded memory; XLA on the CPU was seen to stall
#: on a single batch of about 30 000 of them).
_OBSERVATION_BLOCK = 8192
#: How far (px) the second pass's Gauss–Newton may move a subset from its start, beyond the search.
_SECOND_PASS_MARGIN = 4


@functools.partial(jax.jit, static_argnames=("size", "warp", "interpolation", "search", "one_d"))
def _lk_observations(coeffs, frame_index, point_index, corners, templ, grad, directions, offsets, starts,
                     min_correlation, tol, max_iterations, *, size, warp, interpolation, search, one_d=False):
    """Lucas–Kanade of single observations ``(frame_index[k], point_index[k])`` of a chunk
    (the points' arrays ``corners`` ... ``offsets`` whole, gathered here), all in parallel (no
    frame-to-frame dependence): each in a window cut around its start ``starts[k]``.
    Returns :func:`_lk_point`'s outputs, each with a leading axis of the observations."""
    h, w = size
    m = search + _SECOND_PASS_MARGIN
    point = functools.partial(_lk_point, size=size, warp=warp, interpolation=interpolation, search=search,
                              max_iterations=max_iterations, tol=tol, min_correlation=min_correlation, one_d=one_d,
                              window_axes=uses_window_axes(starts.shape[0]))

    def one(t, corner, T, G, n, offset, d0):
        origin = corner + jnp.round(d0).astype(corner.dtype) - m - 1  # the window's top-left in the frame
        shape = (h + 2 * m + 3, w + 2 * m + 3)
        window = jax.lax.dynamic_slice(coeffs, (t, origin[1], origin[0]), (1, *shape))[0]
        d, zncc, std, good, running = point(window, (corner - origin).astype(coeffs.dtype), T, G, n, offset, d0)
        inside = jnp.all(origin >= 0) & (origin[0] + shape[1] <= coeffs.shape[2]) & (origin[1] + shape[0] <= coeffs.shape[1])
        return d, zncc, std, good & inside, running & inside  # (a window that dynamic_slice would shift is no answer)

    return jax.vmap(one)(frame_index, *(a[point_index] for a in (corners, templ, grad, directions, offsets)), starts)


@functools.partial(jax.jit, static_argnames=("size", "one_d"))
def _sof_chunk(frames, reference, corners, templ, grad, directions, d_ref, rereference_px, *, size, one_d):
    """Simplified optical flow over a chunk: ``frames (n, Hp, Wp)`` (no interpolation).
    Carries each point's reference window ``templ``, its gradient and the displacement at
    its reference. A point whose displacement since its reference exceeds
    ``rereference_px`` takes the first reference shifted to its current displacement as its
    new one: ``reference = (coeffs, gx, gy)`` are the B-spline coefficients of the padded
    first reference and of its gradients, sampled there — the new reference carries no
    error of its own (taking the current frame instead let every reference's error add up).
    ``one_d``: every point in the 1-D mode (along ``directions``), else all in 2-D."""
    h, w = size
    ref_coeffs, ref_gx, ref_gy = reference

    def point(frame, corner, T, G, n, dref):
        I = jax.lax.dynamic_slice(frame, (corner[1], corner[0]), (h, w)).ravel()
        diff = T - I
        Hm = G.T @ G
        if one_d:
            gn = G @ n
            s = jnp.sum(gn * diff) / jnp.maximum(jnp.sum(gn**2), 1e-300) * n
            var_e = jnp.sum((diff - G @ s) ** 2) / max(I.size - 1, 1)
        else:
            s = jnp.linalg.solve(Hm + 1e-12 * jnp.trace(Hm) * jnp.eye(2), G.T @ diff)
            var_e = jnp.sum((diff - G @ s) ** 2) / max(I.size - 2, 1)
        std = noise_limited_std(Hm, var_e, n if one_d else None, gradient_noise_floor(I.size, var_e / 2, "bspline"))
        Tz, Iz = T - jnp.mean(T), I - jnp.mean(I)
        zncc = jnp.sum(Tz * Iz) / jnp.maximum(jnp.sqrt(jnp.sum(Tz**2) * jnp.sum(Iz**2)), 1e-12)
        return dref + s, std, zncc, jnp.max(jnp.abs(s))

    def shifted(corner, d):
        """The first reference's window and gradients where the material at the subset sits now."""
        def sample(image):
            return _sample_shifted(image, corner.astype(image.dtype), -d, size, "bspline").ravel()

        return sample(ref_coeffs), jnp.stack([sample(ref_gx), sample(ref_gy)], axis=1)

    def frame_step(carry, frame):
        T, G, dref = carry
        d, std, zncc, moved = jax.vmap(point, in_axes=(None, 0, 0, 0, 0, 0))(frame, corners, T, G, directions, dref)
        renew = moved > rereference_px  # (NaN: never)

        def renewed(_):
            T_new, G_new = jax.vmap(shifted)(corners, jnp.where(renew[:, None], d, 0.0))
            return jnp.where(renew[:, None], T_new, T), jnp.where(renew[:, None, None], G_new, G)

        T, G = jax.lax.cond(jnp.any(renew), renewed, lambda _: (T, G), None)  # (rare: only then sample)
        dref = jnp.where(renew[:, None], d, dref)
        return (T, G, dref), (d, zncc, std, jnp.all(jnp.isfinite(d), axis=1))

    carry, out = jax.lax.scan(frame_step, (templ, grad, d_ref), frames)
    return out, carry


#: Gauss–Newton iterations of the first pass over all points (most converge in 2–4 from the
#: previous frame's displacement); the points it loses get a second pass.
_FIRST_PASS_ITERATIONS = 5
#: Subsets per operation up to which the first pass takes several frames at a time
#: (:func:`frames_per_step`): each of XLA's operations has a fixed cost of microseconds,
#: which a few points' subsets of one frame do not cover.
_SUBSETS_PER_STEP = 1024
#: At most this many frames at a time (a block is solved again frame by frame where a subset
#: moved more than :data:`BLOCK_REACH_PX` from its start: the larger the block, the more often).
_MAX_FRAMES_PER_STEP = 8
#: How far (px) a subset matched in a block of frames solved at once (every frame from the
#: last good displacement before it) may end from that start before the block is solved again
#: frame by frame (:func:`_lk_chunk`): vibration about rest (the common case at high frame
#: rates) stays within it, a slip to the next stripe (a period, several px) does not.
BLOCK_REACH_PX = 1.0


def frames_per_step(n_points: int) -> int:
    """Frames that the first pass of :func:`_lk_chunk` takes at a time for ``n_points``
    points in the 1-D mode (:func:`track_subsets`; the 2-D mode goes frame by frame): the
    largest power of two up to :data:`_MAX_FRAMES_PER_STEP` whose blocks of subsets stay
    within :data:`_SUBSETS_PER_STEP`, at least 1 (from there on, one frame's subsets cover
    the operations' fixed cost, and a block solved again costs more than it saves)."""
    k = 1
    while 2 * k <= _MAX_FRAMES_PER_STEP and 2 * k * n_points <= _SUBSETS_PER_STEP:
        k *= 2
    return k


def _lk_chunk_two_pass(coeffs, corners, templ, grad, directions, offsets, state, min_correlation, size, warp,
                       interpolation, search, max_iterations, n_frames, one_d=False, frames_per_step=1,
                       while_running=None):
    """:func:`_lk_chunk` in two passes. First all points frame by frame (``frames_per_step``
    frames at a time) with few iterations and no coarse search; then the observations it
    lost (slow convergence, a fast jump, an occlusion), each on its own and all in parallel,
    with ``max_iterations`` and the coarse ``search``: from the first pass's estimate where
    it matched, else from its start. The common case pays for neither, and one slow subset
    does not hold up the others. Only the first ``n_frames`` frames are the video's (the rest
    pad the last chunk to the compiled shape): the outputs keep every frame, but the padding
    gets no second pass. ``one_d``: every point in the 1-D mode (its rank-one step,
    :func:`_lk_translation`). ``while_running``: called once the first pass is dispatched,
    before its results are awaited (host work that overlaps it: the next chunk's)."""
    kw = dict(size=size, warp=warp, interpolation=interpolation, one_d=one_d)
    first = min(_FIRST_PASS_ITERATIONS, max_iterations)
    single = search == 0 and first == max_iterations  # no second pass follows
    out, last = _lk_chunk(coeffs, corners, templ, grad, directions, offsets, state, min_correlation, TOL_PX,
                          search=0, max_iterations=first, frames_per_step=frames_per_step, give_up=not single, **kw)
    if while_running is not None:
        while_running()
    d, zncc, std, good, start = (np.array(x) for x in out)
    if single or good[:n_frames].all():
        return (d, zncc, std, good), last
    t_lost, p_lost = np.nonzero(~good[:n_frames])
    matched = zncc[t_lost, p_lost] >= min_correlation
    arrays = (coeffs, corners, templ, grad, directions, offsets)
    # matched but not yet converged: more iterations from there; not matched: the coarse search from the start
    for sel, search_here in ((matched, 0), (~matched, search)):
        if not sel.any():
            continue
        t_sel, p_sel = t_lost[sel], p_lost[sel]
        d0 = (d if search_here == 0 else start)[t_sel, p_sel]
        # a translation goes on in rounds, each from where the last one stopped, only with the
        # observations still running: the same iterations per observation, but a few slow
        # subsets no longer hold the whole batch for max_iterations (an affine warp's state is
        # more than its d, and a coarse search moves d off a 1-D mode's line: one round)
        in_rounds = warp == "translation" and search_here == 0 and max_iterations > first
        rounds = [first, max_iterations - first] if in_rounds else [max_iterations]
        for budget in rounds:
            running = _refit_observations(arrays, t_sel, p_sel, d0, (d, zncc, std, good), min_correlation,
                                          search_here, budget, kw)
            t_sel, p_sel = t_sel[running], p_sel[running]
            if t_sel.size == 0:
                break
            d0 = d[t_sel, p_sel]
    return (d, zncc, std, good), _last_good_state(d, good, np.asarray(last[0]), np)


def _last_good_state(d, good, fallback, xp):
    """Where the frames after ``d (T, P, 2)`` px, ``good (T, P)`` start: each point's last
    good displacement (else ``fallback (P, 2)``) and the step to it where that is the last
    frame's and the frame before is good too (else 0), ``((P, 2), (P, 2))``; ``xp``: NumPy
    (the host, after a second pass) or ``jax.numpy`` (a block of the first pass)."""
    T, P = good.shape
    last = T - 1 - xp.argmax(good[::-1], axis=0)
    d_last = xp.where(xp.any(good, axis=0)[:, None], d[last, xp.arange(P)], fallback)
    moving = (good[-1] & good[-2]) if T > 1 else xp.zeros(P, dtype=bool)
    return d_last, xp.where(moving[:, None], d[-1] - d[max(T - 2, 0)], 0.0)


def _refit_observations(arrays, t_sel, p_sel, d0, results, min_correlation, search, max_iterations, kw):
    """:func:`_lk_observations` of the observations ``(t_sel, p_sel)`` of a chunk from ``d0
    (n, 2)``, in blocks of :data:`_OBSERVATION_BLOCK` padded to powers of two (few compiled
    sizes); writes ``results = (d, zncc, std, good)`` in place and returns ``(n,)`` which of
    them are still running (:func:`_lk_point`)."""
    coeffs, corners, templ, grad, directions, offsets = arrays
    running = np.zeros(t_sel.size, bool)
    for a in range(0, t_sel.size, _OBSERVATION_BLOCK):
        t_blk, p_blk = t_sel[a:a + _OBSERVATION_BLOCK], p_sel[a:a + _OBSERVATION_BLOCK]
        n = t_blk.size
        pad = (1 << int(np.ceil(np.log2(n)))) - n
        t_pad, p_pad = np.r_[t_blk, np.full(pad, t_blk[0])], np.r_[p_blk, np.full(pad, p_blk[0])]
        d_pad = np.r_[d0[a:a + n], np.repeat(d0[a:a + 1], pad, axis=0)]
        *again, still = _lk_observations(coeffs, t_pad.astype(np.int32), p_pad.astype(np.int32), corners, templ, grad,
                                         directions, offsets, d_pad, min_correlation, TOL_PX,
                                         np.int32(max_iterations), search=search, **kw)
        for full, part in zip(results, again):
            full[t_blk, p_blk] = np.asarray(part)[:n]
        running[a:a + n] = np.asarray(still)[:n]
    return running


#: How far beyond its neighbours' subsets a point may move before it leaves the region of the
#: frames that is tracked (:func:`tracked_region`), px, at least.
REGION_REACH_PX = 48
#: The reach of the prefilter and of the gradients, px (the B-spline FIR's half-length, and
#: one more for the coefficients' central difference): within it a cut edge would change
#: the interpolant.
_FILTER_REACH_PX = len(BSPLINE_FIR) // 2 + 1


def frame_pad(subset, search_px: int) -> int:
    """The edge, px, that the trackers add around each frame (repeated edge pixels): room
    for a subset of ``(h, w)``, the coarse search of ``search_px`` and the 4 × 4 taps."""
    return max(subset) + int(search_px) + 4


def tracked_region(uv0, shape, subset, pad: int) -> tuple[slice, slice]:
    """``(rows, columns)`` slices of an ``(H, W)`` frame that hold every subset centred on
    ``uv0 (P, 2)`` px and a margin of ``max(REGION_REACH_PX, 2 pad)`` px around them, plus the
    filters' reach (the whole frame where the margin leaves no fifth of it out). The
    trackers prefilter and pad only this region of each frame: the same interpolant where
    the points can go (a point that moves beyond the margin is lost, as at the frame's
    edge), at a fraction of the cost for a few points in a large frame."""
    hh, hw = subset_offsets(subset)
    H, W = shape
    margin = max(REGION_REACH_PX, 2 * pad) + _FILTER_REACH_PX
    centres = np.round(uv0).astype(int)
    v0, v1 = max(0, centres[:, 1].min() - hh - margin), min(H, centres[:, 1].max() + hh + margin + 1)
    u0, u1 = max(0, centres[:, 0].min() - hw - margin), min(W, centres[:, 0].max() + hw + margin + 1)
    if (v1 - v0) * (u1 - u0) > 0.8 * H * W:
        return slice(0, H), slice(0, W)
    return slice(v0, v1), slice(u0, u1)


def track_subsets(videos, uv0, *, method: str, subset, warp: str, direction, search_px: int, interpolation: str,
                  min_correlation: float, max_iterations: int, reference_frames: int, rereference_px: float,
                  chunk: int, start: int, stop: int, progress=None):
    """The engine of :func:`vgjax.tracking.track` for ``method="lk" | "sof"`` (arguments checked
    there). Returns ``(uv (C, T, P, 2), quality (C, T, P) ZNCC, std (C, T, P, 2), directions (C, P, 2))``
    (directions zero for 2-D points)."""
    C, P = len(videos), uv0.shape[1]
    T = stop - start
    pad = frame_pad(subset, search_px)
    uv = np.full((C, T, P, 2), np.nan)
    quality = np.full((C, T, P), np.nan)
    std = np.full((C, T, P, 2), np.nan)
    directions_out = np.zeros((C, P, 2))
    chunk = min(chunk, T)
    for c, video in enumerate(videos):
        idx = np.nonzero(np.isfinite(uv0[c]).all(axis=1))[0]
        if idx.size == 0:
            continue
        rows, cols = tracked_region(uv0[c, idx], video.shape, subset, pad)
        origin = np.array([cols.start, rows.start])  # of the region, in the frame (u, v), px
        first_frames = video[start:start + reference_frames][:, rows, cols]
        reference = np.mean(np.asarray(first_frames, dtype=np.float64), axis=0)
        given = direction if direction is None or isinstance(direction, str) else direction[c, idx]
        # the simplified flow samples no frame, but its gradients are the B-spline's (the exact derivative)
        setup = SubsetSetup(reference, uv0[c, idx] - origin, subset, given, pad,
                            interpolation if method == "lk" else "bspline")
        directions_out[c, idx] = setup.directions
        if setup.near_sign_boundary.any():
            warnings.warn(f"track: camera {c}: points {idx[setup.near_sign_boundary].tolist()[:10]} have gradient "
                          f"directions within {SIGN_BOUNDARY_DEG:g} deg of -45 deg, where the 1-D mode's sign "
                          "convention (n_x + n_y >= 0) flips: the sign of their displacement may differ between "
                          "recordings; give direction= (e.g. an earlier recording's Tracks.directions) to keep it",
                          stacklevel=3)
        image_dtype = LK_IMAGE_DTYPE if method == "lk" else jnp.float64
        # the subsets' arrays on the device once, converted on the host (eager conversions are
        # each an XLA call)
        corners, templ, grad, directions, offsets = jax.device_put(
            (np.asarray(setup.corners, np.int32), np.asarray(setup.templ, image_dtype),
             np.asarray(setup.grad, image_dtype), np.asarray(setup.directions, image_dtype), setup.offset))
        state = (np.zeros((idx.size, 2)), np.zeros((idx.size, 2)))  # LK: displacement, velocity per frame
        # a few frames at a time in the 1-D mode only: a 2-D solve that drifts along stripes
        # (the aperture problem) would drift further from a block's start than frame by frame
        step = frames_per_step(idx.size) if method == "lk" and direction is not None else 1
        # chunks of whole steps, one compiled shape for every record at least a chunk long (even
        # chunks would pad less, but compile a shape per record length)
        chunk_frames = -(-chunk // step) * step
        d_ref = np.zeros((idx.size, 2))
        if method == "sof":  # the first reference and its gradients, to shift it where the motion has gone
            ref_images = np.stack([reference, *interpolant_gradients(reference, "bspline")])
            shifted_refs = tuple(jax.device_put(padded_coefficients(ref_images, "bspline", pad)))
        chunks = _device_chunks(video, chunk_frames, start, stop, (rows, cols), pad,
                                interpolation if method == "lk" else None, image_dtype)
        following = [next(chunks, None)]

        def read_next():  # the next chunk, read and filtered while this one is tracked
            following.append(next(chunks, None))

        while following[-1] is not None:
            a, n, coeffs = following.pop()
            if method == "lk":
                (d, zncc, s, good), state = _lk_chunk_two_pass(coeffs, corners, templ, grad, directions, offsets, state,
                                                                min_correlation, subset, warp, interpolation,
                                                                int(search_px), int(max_iterations), n,
                                                                one_d=direction is not None, frames_per_step=step,
                                                                while_running=read_next)
            else:
                (d, zncc, s, good), (templ, grad, d_ref) = _sof_chunk(coeffs, shifted_refs, corners, templ, grad,
                                                                      directions, d_ref, rereference_px,
                                                                      size=subset, one_d=direction is not None)
                read_next()
            d, zncc, s, good = (np.array(x[:n]) for x in (d, zncc, s, good))
            if method == "sof":
                good &= zncc >= min_correlation
            pos = uv0[c, idx][None] + d
            pos[~good] = np.nan
            uv[c, a - start:a - start + n, idx] = np.swapaxes(pos, 0, 1)
            quality[c, a - start:a - start + n, idx] = np.where(good, zncc, np.nan).T
            s = np.where(good[..., None], s, np.nan)
            std[c, a - start:a - start + n, idx] = np.swapaxes(s, 0, 1)
            if progress is not None:
                progress(c * T + (a - start) + n, C * T)
    return uv, quality, _floor_reference_std(std), directions_out


def _device_chunks(video, chunk_frames, start, stop, region, pad, interpolation, dtype):
    """Yield ``(first_index, n, coefficients)`` per chunk of ``chunk_frames`` frames of the
    ``region`` of ``video``'s frames ``start:stop``: :func:`padded_coefficients` on the device,
    the last chunk's ``n`` frames padded with its last to the compiled shape."""
    for a, frames in video.chunks(chunk_frames, start, stop, region=region):
        n = len(frames)
        if n < chunk_frames:  # one compiled shape for the whole video
            frames = np.concatenate([frames, np.repeat(frames[-1:], chunk_frames - n, axis=0)])
        coeffs = jax.device_put(padded_coefficients(frames, interpolation, pad, dtype))
        del frames  # (not held while the generator waits)
        yield a, n, coeffs


def _floor_reference_std(std):
    """``std (C, T, P, 2)`` with each observation at least ``1/sqrt 2`` of its point's median
    over the record: a reference frame matches its own template (residual 0, so a std of
    0) though its position carries one image's noise — half the variance of the others',
    whose residuals hold two images' noise. NaN (lost) stays NaN, inf stays inf."""
    typical = np.expand_dims(nanmedian(std, axis=1), 1)  # NaN for points lost in every frame
    return np.maximum(std, typical / np.sqrt(2.0))


# ----------------------------------------------------------------------------- stereo


project_kernel = jax.jit(project_points)


