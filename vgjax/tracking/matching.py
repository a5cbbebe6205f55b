"""The same points in several calibrated views: targets paired along epipolar lines
(:func:`match_targets`), subsets found along epipolar curves by ZNCC and an affine
Lucas–Kanade refinement (:func:`match_subsets`), the fundamental matrix and the epipolar
distance, and the one ambiguity test both matchers use (:func:`ambiguous_match`: a
point whose second-best candidate is nearly as good is not matched).

Reference: Hartley & Zisserman 2004, Ch. 9 (epipolar geometry).
"""

from __future__ import annotations

import functools
import warnings

import jax
import jax.numpy as jnp
import numpy as np

from vgjax import validation
from vgjax.camera import undistort
from vgjax.errors import InputError
from vgjax.tracking.subsets import (INTERPOLATIONS, TOL_PX, SubsetSetup, check_subset, inside_frame, lk_affine,
                                    padded_coefficients, project_kernel, subset_offsets, subset_windows)

__all__ = ["fundamental_matrix", "epipolar_distance", "ambiguous_match", "match_targets", "match_subsets",
           "TARGET_AMBIGUITY_MARGIN_PX", "ZNCC_AMBIGUITY_MARGIN", "MATCH_REASONS"]


def fundamental_matrix(cam_a, cam_b) -> np.ndarray:
    """Fundamental matrix ``F (3, 3)`` with ``u_b^T F u_a = 0`` for ideal (undistorted)
    pixels ``u_a`` of camera a and ``u_b`` of camera b (homogeneous, px).

    Reference: Hartley & Zisserman 2004, Sec. 9.2 (``F = K_b^-T [t]x R K_a^-1``).
    """
    Ra, Rb = np.asarray(cam_a.R), np.asarray(cam_b.R)
    R = Rb @ Ra.T
    t = np.asarray(cam_b.tvec) - R @ np.asarray(cam_a.tvec)
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    return np.linalg.inv(np.asarray(cam_b.K)).T @ tx @ R @ np.linalg.inv(np.asarray(cam_a.K))

def epipolar_distance(cam_a, cam_b, uv_a, uv_b) -> np.ndarray:
    """Symmetric epipolar distance (px) of every pair of pixels in two calibrated cameras.

    Args:
        cam_a: :class:`vgjax.Camera` of ``uv_a``.
        cam_b: :class:`vgjax.Camera` of ``uv_b``.
        uv_a: ``(Na, 2)`` distorted pixels of camera a (the distortion is removed first).
        uv_b: ``(Nb, 2)`` distorted pixels of camera b.

    Returns:
        ``(Na, Nb)``: mean distance of each point to the other's epipolar line, px.

    Reference: Hartley & Zisserman 2004, Sec. 9.2 and 11.4.3.
    """
    a = np.asarray(cam_a.undistort_pixels(np.asarray(uv_a, float)))
    b = np.asarray(cam_b.undistort_pixels(np.asarray(uv_b, float)))
    F = fundamental_matrix(cam_a, cam_b)
    ha, hb = np.c_[a, np.ones(len(a))], np.c_[b, np.ones(len(b))]
    lines_b = ha @ F.T  # (Na, 3): epipolar lines in camera b
    lines_a = hb @ F  # (Nb, 3): epipolar lines in camera a
    residual = np.abs(hb @ lines_b.T).T  # (Na, Nb) = |u_b^T F u_a|
    d_b = residual / np.hypot(lines_b[:, 0], lines_b[:, 1])[:, None]
    d_a = residual / np.hypot(lines_a[:, 0], lines_a[:, 1])[None, :]
    return 0.5 * (d_a + d_b)

#: A rival target within this many px (plus twice the best's epipolar distance) of the best is
#: as likely (:func:`ambiguous_match`).
TARGET_AMBIGUITY_MARGIN_PX = 0.2

def ambiguous_match(best_cost, rival_cost, *, gate: float, margin: float):
    """Whether a rival candidate of a match is not clearly worse than the best one: it
    passes the acceptance ``gate`` itself (``rival_cost <= gate``) and its cost is below
    ``2 best_cost + margin``. Costs are lower-is-better: the epipolar distance (px) of
    :func:`match_targets`, ``1 - ZNCC`` of :func:`vgjax.tracking.match_subsets`. A match
    with such a rival cannot be told from it (points on one epipolar line; stripes or a
    repeated texture along an epipolar curve) and is left out rather than guessed.

    Args:
        best_cost: the best candidate's cost (scalar or array).
        rival_cost: the rival's cost (broadcasts with ``best_cost``).
        gate: the largest cost accepted as a match.
        margin: the absolute part of the closeness test, in the cost's unit.

    Returns:
        bool (array): the rival makes the match ambiguous.
    """
    rival_cost = np.asarray(rival_cost, dtype=float)
    return (rival_cost <= gate) & (rival_cost < 2.0 * np.asarray(best_cost, dtype=float) + margin)

def match_targets(cameras, detections, *, max_distance_px: float = 2.0, depth_range_mm=None):
    """Match targets detected in each camera into one target list (stable IDs across cameras).

    Camera 0's detections are paired with camera 1's along epipolar lines: a pair is a
    candidate when its symmetric epipolar distance is below ``max_distance_px`` and (with
    ``depth_range_mm``) its triangulated point lies at a depth in that range in camera 0;
    pairs are taken in order of distance, each detection once. A camera-0 target whose
    second-best candidate is not clearly worse (:func:`ambiguous_match`: distance below ``2 best + 0.2`` px: points
    on one epipolar line, e.g. a ring seen side on) is ambiguous: with a third camera, the
    one candidate whose triangulated point projects within ``max_distance_px`` of a
    detection in every further camera is taken; otherwise the target is left out with a
    warning. Cameras 2, 3, ... then take the detection nearest to the triangulated
    point's projection, within ``max_distance_px``.

    Args:
        cameras: ``C >= 2`` calibrated :class:`vgjax.Camera`.
        detections: per camera an ``(N_c, 2)`` array of pixel positions (e.g.
            :func:`vgjax.tracking.detect.find_corners` of the first frame), px.
        max_distance_px: gate on the epipolar distance and on the reprojection, px.
        depth_range_mm: optional ``(near, far)`` depth of the structure in camera 0, mm.

    Returns:
        ``(C, P, 2)`` pixel positions of the ``P`` matched targets (NaN where a camera
        beyond the second does not see one), in camera 0's detection order: ``uv0`` for
        :func:`track`.
    """
    from vgjax.triangulation import triangulate

    cameras = validation.cameras("cameras", cameras, min_count=2)
    if len(detections) != len(cameras):
        raise InputError(f"detections must hold one (N, 2) array per camera ({len(cameras)}), got {len(detections)}")
    dets = [np.asarray(validation.array(f"detections[{c}]", d, ndim=2, last=2)) for c, d in enumerate(detections)]
    gate = validation.positive("max_distance_px", max_distance_px)
    D = epipolar_distance(cameras[0], cameras[1], dets[0], dets[1])
    if depth_range_mm is not None:
        near, far = (float(v) for v in depth_range_mm)
        I, J = np.meshgrid(np.arange(len(dets[0])), np.arange(len(dets[1])), indexing="ij")
        uv = np.stack([dets[0][I.ravel()], dets[1][J.ravel()]])[:, None]
        X = np.asarray(triangulate(cameras[:2], uv, refine_steps=1))[0]
        depth = np.asarray(cameras[0].to_camera(X))[:, 2].reshape(D.shape)
        D = np.where((depth >= near) & (depth <= far), D, np.inf)
    def third_view_error(i, j):
        """Largest distance, over cameras 2, 3, ..., from the projection of the point the
        pair (i, j) triangulates to, to the nearest detection there (px)."""
        X = np.asarray(triangulate(cameras[:2], np.stack([dets[0][i], dets[1][j]])[:, None, None],
                                   refine_steps=1))[0, 0]
        worst = 0.0
        for c in range(2, len(cameras)):
            proj = np.asarray(cameras[c].project(X))
            worst = max(worst, float(np.min(np.linalg.norm(dets[c] - proj, axis=1))) if len(dets[c]) else np.inf)
        return worst

    ambiguous = []
    pairs = []
    used_b = set()
    for i in np.argsort(D.min(axis=1) if D.size else []):
        row = np.where([j not in used_b for j in range(D.shape[1])], D[i], np.inf)
        order = np.argsort(row)
        if not row[order[0]] <= gate:
            continue
        best, second = row[order[0]], row[order[1]] if len(order) > 1 else np.inf
        choice = int(order[0])
        if ambiguous_match(best, second, gate=gate, margin=TARGET_AMBIGUITY_MARGIN_PX):  # several on the line
            candidates = [int(j) for j in order if row[j] <= gate]
            if len(cameras) == 2:
                ambiguous.append(int(i))
                continue
            errors = [third_view_error(int(i), j) for j in candidates]
            k = int(np.argmin(errors))
            if not errors[k] <= gate or sum(e <= gate for e in errors) > 1:
                ambiguous.append(int(i))
                continue
            choice = candidates[k]
        pairs.append((int(i), choice))
        used_b.add(choice)
    if ambiguous:
        warnings.warn(f"match_targets: camera-0 detections {sorted(ambiguous)} have several candidates on their "
                      "epipolar lines and were left out; give depth_range_mm, a third camera or the pixel "
                      "positions yourself", stacklevel=2)
    pairs.sort()
    uv0 = np.full((len(cameras), len(pairs), 2), np.nan)
    for p, (i, j) in enumerate(pairs):
        uv0[0, p], uv0[1, p] = dets[0][i], dets[1][j]
    if len(cameras) > 2 and pairs:
        X = np.asarray(triangulate(cameras[:2], uv0[:2, None], refine_steps=1))[0]
        for c in range(2, len(cameras)):
            proj = np.asarray(cameras[c].project(X))
            dist = np.linalg.norm(proj[:, None] - dets[c][None], axis=-1)
            for p in range(len(pairs)):
                j = int(np.argmin(dist[p])) if dets[c].size else -1
                if j >= 0 and dist[p, j] <= gate:
                    uv0[c, p] = dets[c][j]
    return uv0


#: The absolute part of the ambiguity test of subset matches (:func:`vgjax.tracking.ambiguous_match`
#: on the cost ``1 - ZNCC``): a second peak along the epipolar curve whose ZNCC is within
#: ``1 - 2 (1 - best) - margin`` of 1 makes the match ambiguous.
ZNCC_AMBIGUITY_MARGIN = 0.1

#: Why :func:`match_subsets` left a point NaN in a camera (its ``return_reasons``), and what to do.
MATCH_REASONS = {
    "border": "too near camera 0's border for the subset",
    "outside": "the epipolar curve (in depth_range_mm) does not cross the frame",
    "low correlation": "the best ZNCC along the epipolar curve is below min_correlation",
    "ambiguous": "a second ZNCC peak along the epipolar curve is nearly as high as the best (stripes or a "
                 "repeated texture along it): give depth_range_mm, a baseline across the stripes, or the pixels",
    "refinement": "the sub-pixel refinement did not converge or lost the correlation",
    "epipolar": "the refined match left the epipolar curve by over 1 px",
}

def _unique_peak(score, arc, *, gate: float, peak_px: float):
    """Index of the best of ZNCC ``score (N,)`` at arc positions ``arc (N,)`` (px) along an
    epipolar curve, or the reason it is no match: ``(index, "")`` or ``(-1, reason)``.

    The best peak is the contiguous run of candidates around the maximum (at most
    ``peak_px`` from it) that :func:`vgjax.tracking.ambiguous_match` finds as good as the
    best; any other candidate that good is a second peak (or the run is a ridge longer than
    a peak): ambiguous."""

    cost = 1.0 - score
    j = int(np.argmax(score))
    if not cost[j] <= gate:
        return -1, "low correlation"
    close = ambiguous_match(cost[j], cost, gate=gate, margin=ZNCC_AMBIGUITY_MARGIN)
    lo = hi = j
    while lo > 0 and close[lo - 1] and arc[j] - arc[lo - 1] <= peak_px:
        lo -= 1
    while hi < len(cost) - 1 and close[hi + 1] and arc[hi + 1] - arc[j] <= peak_px:
        hi += 1
    close[lo:hi + 1] = False
    return (-1, "ambiguous") if close.any() else (j, "")

def match_subsets(cameras, frames, uv, *, subset=(21, 21), depth_range_mm=None, min_correlation: float = 0.8,
                  interpolation: str = "bspline", return_reasons: bool = False):
    """Find camera 0's subsets in the other calibrated views along their epipolar curves.

    For each point of camera 0, candidate pixels of camera ``c`` are the projections of its
    viewing ray (lens distortion included) at depths in ``depth_range_mm`` (default: all
    depths in front of both cameras), 0.5 px apart along the curve; the best ZNCC of the
    subset there is refined to sub-pixel by an affine inverse-compositional Lucas–Kanade
    (the views see the surface under different angles). A point is NaN in camera ``c``,
    with a reason (:data:`MATCH_REASONS`; a warning per camera counts them), where the best
    ZNCC is below ``min_correlation``; where the match is not unique: a second peak along
    the curve (or a ridge along it) is not clearly worse than the best
    (:func:`vgjax.tracking.ambiguous_match` on ``1 - ZNCC``, the rule of
    :func:`vgjax.tracking.match_targets`): stripes along the curve, or repeating across it;
    or where the refined match failed or left the epipolar curve by over 1 px.

    Args:
        cameras: ``C >= 2`` calibrated :class:`vgjax.Camera`.
        frames: one ``(H, W)`` frame per camera, taken at the same instant.
        uv: ``(P, 2)`` points in camera 0 (e.g. :func:`select_points`), px.
        subset: ``(h, w)`` odd subset size, px (larger than for tracking: views differ more
            than frames).
        depth_range_mm: optional ``(near, far)`` depth of the surface in camera 0, mm (a
            range shorter than the texture's period along the curve makes stripes unique).
        min_correlation: lowest ZNCC accepted.
        interpolation: ``"bspline"`` or ``"bicubic"``.
        return_reasons: also return why each point is NaN.

    Returns:
        ``(C, P, 2)`` pixel positions: ``uv0`` for :func:`vgjax.tracking.track` (stereo path);
        with ``return_reasons`` also ``(C, P)`` strings, ``""`` where matched, else a key of
        :data:`MATCH_REASONS`.

    Reference: Sutton, Orteu & Schreier 2009, *Image Correlation for Shape, Motion and
    Deformation Measurements*, Sec. 6 (stereo matching along epipolar lines).
    """
    cameras = validation.cameras("cameras", cameras, min_count=2)
    if len(frames) != len(cameras):
        raise InputError(f"frames must hold one (H, W) frame per camera ({len(cameras)}), got {len(frames)}")
    imgs = [np.asarray(f, dtype=np.float64) for f in frames]
    if any(f.ndim != 2 for f in imgs):
        raise InputError("frames must be (H, W) images")
    uv = np.asarray(validation.array("uv", uv, ndim=2, last=2))
    h, w = check_subset(subset)
    hh, hw = subset_offsets((h, w))
    if interpolation not in INTERPOLATIONS:
        raise InputError(f"interpolation must be one of {INTERPOLATIONS}, got {interpolation!r}")
    if not -1.0 <= float(min_correlation) <= 1.0:
        raise InputError(f"min_correlation must lie in [-1, 1], got {min_correlation}")
    gate = 1.0 - float(min_correlation)
    peak_px = max(2.0, min(h, w) / 4)  # the widest ZNCC peak of one texture feature taken as one peak
    P = len(uv)
    out = np.full((len(cameras), P, 2), np.nan)
    out[0] = uv
    reasons = np.full((len(cameras), P), "", dtype=object)
    inside0 = inside_frame(uv, imgs[0].shape, (h, w))
    reasons[1:, ~inside0] = "border"
    cam0 = cameras[0]
    x_n = _ideal_pixels(cam0, uv)
    rays = np.linalg.solve(np.asarray(cam0.K), np.c_[x_n, np.ones(P)].T).T  # camera-0 frame, z = 1
    R0, t0 = np.asarray(cam0.R), np.asarray(cam0.tvec)
    centre0 = -R0.T @ t0
    if depth_range_mm is None:
        base = max(float(np.linalg.norm(centre0 - (-np.asarray(c.R).T @ np.asarray(c.tvec)))) for c in cameras[1:])
        depths = np.geomspace(0.05 * base, 200 * base, 4000)
    else:
        near, far = (float(v) for v in depth_range_mm)
        if not 0 < near < far:
            raise InputError(f"depth_range_mm must be (near, far) with 0 < near < far, got {depth_range_mm!r}")
        depths = np.linspace(near, far, 2000)
    setup = SubsetSetup(imgs[0], uv[inside0], (h, w), None, 0, interpolation)
    todo = np.nonzero(inside0)[0]
    for c in range(1, len(cameras)):
        cam = cameras[c]
        img = imgs[c]
        H, W = img.shape
        starts = np.full((P, 2), np.nan)
        X = centre0 + np.einsum("ij,pj,d->pdi", R0.T, rays[todo], depths)  # (P, D, 3) world points on the rays
        in_front = (X @ np.asarray(cam.R).T + np.asarray(cam.tvec))[..., 2] > 0
        curves = np.asarray(project_kernel(cam.K, cam.dist, cam.rvec, cam.tvec, jnp.asarray(X)))
        for k, p in enumerate(todo):
            cand = curves[k][in_front[k]]
            cand = cand[inside_frame(cand, (H, W), (h, w))]
            if len(cand) == 0:
                reasons[c, p] = "outside"
                continue
            seg = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(cand, axis=0), axis=1))]
            arc = np.arange(0, seg[-1] + 0.5, 0.5)
            cand = np.stack([np.interp(arc, seg, cand[:, i]) for i in range(2)], axis=1)
            pix = np.round(cand).astype(int)
            new = np.r_[True, np.any(pix[1:] != pix[:-1], axis=1)]  # each pixel once, in order along the curve
            pix, arc = pix[new], arc[new]
            wins = subset_windows(img, pix, (h, w))
            T = setup.templ[k] - setup.templ[k].mean()
            Wz = wins - wins.mean(axis=1, keepdims=True)
            score = Wz @ T / np.maximum(np.linalg.norm(Wz, axis=1) * np.linalg.norm(T), 1e-12)
            j, reasons[c, p] = _unique_peak(score, arc, gate=gate, peak_px=peak_px)
            if j >= 0:
                starts[p] = pix[j]
        found = np.nonzero(inside0 & np.isfinite(starts[:, 0]))[0]
        if found.size:
            pad = max(h, w) + 4
            coeffs = jax.device_put(padded_coefficients(img[None], interpolation, pad)[0])
            sel = np.searchsorted(todo, found)
            n_pad = -(-sel.size // _MATCH_BLOCK) * _MATCH_BLOCK
            padded = np.r_[sel, np.full(n_pad - sel.size, sel[0])]  # whole blocks: one compiled size
            corners = np.round(starts[todo[padded]]).astype(int) - [hw, hh] + pad
            parts = [_refine_affine(coeffs, jnp.asarray(corners[b:b + _MATCH_BLOCK], dtype=jnp.float64),
                                    jnp.asarray(setup.templ[padded[b:b + _MATCH_BLOCK]]),
                                    jnp.asarray(setup.grad[padded[b:b + _MATCH_BLOCK]]), size=(h, w),
                                    interpolation=interpolation) for b in range(0, n_pad, _MATCH_BLOCK)]
            d, zncc, _, conv, A = (np.concatenate([np.asarray(part[i]) for part in parts])[:sel.size]
                                   for i in range(5))
            match = np.round(starts[found]) + d + np.einsum("pij,pj->pi", A, setup.offset[sel])  # the warped offset
            refined = conv & (zncc >= min_correlation)
            on_curve = _epipolar_gap(cam0, cam, uv[found], match) <= 1.0
            reasons[c, found[~refined]] = "refinement"
            reasons[c, found[refined & ~on_curve]] = "epipolar"
            ok = refined & on_curve
            out[c, found[ok]] = match[ok]
        lost = {r: int(np.sum(reasons[c] == r)) for r in MATCH_REASONS if np.any(reasons[c] == r)}
        if lost:
            listed = "; ".join(f"{n} {r} ({MATCH_REASONS[r]})" for r, n in lost.items())
            warnings.warn(f"match_subsets: {sum(lost.values())} of {P} points have no match in camera {c} (NaN): "
                          f"{listed}", stacklevel=2)
    reasons = reasons.astype(str)
    return (out, reasons) if return_reasons else out

@functools.partial(jax.jit, static_argnames=("size", "interpolation"))
def _refine_affine(coeffs, corners, templ, grad, *, size, interpolation):
    """Affine Lucas–Kanade of every subset from its integer start (``corners (P, 2)``) in one image."""
    return jax.vmap(lambda cr, T, G: lk_affine(coeffs, cr, jnp.zeros(2), T, G, size, interpolation, 50, TOL_PX))(
        corners, templ, grad)

#: Subsets per call of the stereo refinement (one compiled size).
_MATCH_BLOCK = 64

@jax.jit
def _ideal_pixels_kernel(K, dist, uv):
    yd = (uv[:, 1] - K[1, 2]) / K[1, 1]
    xd = (uv[:, 0] - K[0, 2] - K[0, 1] * yd) / K[0, 0]
    x, y = undistort(dist, xd, yd)
    return jnp.stack([K[0, 0] * x + K[0, 1] * y + K[0, 2], K[1, 1] * y + K[1, 2]], axis=-1)

def _ideal_pixels(camera, uv) -> np.ndarray:
    """:meth:`vgjax.Camera.undistort_pixels` of ``uv (P, 2)``, compiled once per power-of-two size."""
    n = len(uv)
    if n == 0:
        return np.zeros((0, 2))
    padded = np.concatenate([uv, np.repeat(uv[:1], (1 << int(np.ceil(np.log2(n)))) - n, axis=0)])
    return np.asarray(_ideal_pixels_kernel(camera.K, camera.dist, jnp.asarray(padded, dtype=jnp.float64)))[:n]

def _epipolar_gap(cam_a, cam_b, uv_a, uv_b) -> np.ndarray:
    """``(P,)`` distances (px) of ``uv_b (P, 2)`` from the epipolar lines of ``uv_a (P, 2)`` in camera ``b``."""

    a = np.c_[_ideal_pixels(cam_a, uv_a), np.ones(len(uv_a))]
    b = np.c_[_ideal_pixels(cam_b, uv_b), np.ones(len(uv_b))]
    lines = a @ fundamental_matrix(cam_a, cam_b).T
    return np.abs(np.sum(b * lines, axis=1)) / np.hypot(lines[:, 0], lines[:, 1])
