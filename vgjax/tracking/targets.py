"""Targets through the frames of one or more synchronised videos.

:func:`track` follows checkerboard-corner targets (or dots) from given starting pixels
through every frame, streaming the video in chunks (never the whole recording in memory).
Two steps per frame: a coarse step follows each target frame by frame with normalised
cross-correlation (``cv2.matchTemplate``, ``TM_CCOEFF_NORMED``) of its first-frame
template in a search region of ``max_jump_px`` around its previous position, with a
parabolic peak fit; then each chunk's frames are refined to subpixel in one vectorised
call started at the coarse positions: for corners, the X-junction model fit with each
target's edge normals and blur held at their values in the chunk's first frame
(:func:`vgjax.tracking.detect.corner_shapes`, :func:`~vgjax.tracking.detect.fit_corner_windows`: position,
amplitude and level only, analytic Jacobian, on windows cut on the host); for dots,
:func:`~vgjax.tracking.detect.refine_dots`. A target is marked NaN in a frame where the correlation peak is
below ``min_correlation``, its quality score drops below ``min_quality``, or it is further
than ``max_jump_px`` from its last good position (occluded, out of view, or a
mis-track); it is re-acquired near its last good position in later frames. The output
``uv (C, T, P, 2)`` goes straight into :func:`vgjax.two_stage` and :func:`vgjax.refine`.
"""

from __future__ import annotations

import json
import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from vgjax import _checks
from vgjax._files import atomic_savez
from vgjax.errors import FileFormatError, InputError
from vgjax.io import Video
from vgjax.tracking import detect, subsets
from vgjax.tracking.tracks import Tracks

__all__ = ["track", "detect_targets"]


def target_templates(frame, uv, h: int):
    """``(P, 2h+1, 2h+1)`` float32 patches of ``frame`` centred on the rounded ``uv``."""
    pad = np.pad(frame.astype(np.float32), h + 1, mode="edge")
    centre = np.round(uv).astype(int) + h + 1
    return np.stack([pad[v - h:v + h + 1, u - h:u + h + 1] for u, v in centre])


_MAX_SEARCH_STEPS = 6


def _parabolic_peak(a: float, b: float, c: float) -> float:
    """Offset (-0.5..0.5) of the vertex of the parabola through ``(-1, a), (0, b), (1, c)``
    when ``b`` is a maximum, else 0."""
    curvature = a - 2 * b + c
    return 0.5 * (a - c) / curvature if curvature < 0 else 0.0


def coarse_search(frames, templates, seeds, search: int, min_correlation: float, lost_for):
    """Frame-by-frame template matching: ``(n, P, 2)`` positions and ``(n, P)`` found flags.

    Each target is searched within ``search`` px of its previous found position (of the
    previous frame, or ``seeds`` for the first); a peak below ``min_correlation`` leaves it
    not found there. While a target stays lost, its search region around the last found
    position grows by ``search`` px per frame, up to ``_MAX_SEARCH_STEPS`` times, so that
    it is re-acquired where it has moved to meanwhile. ``lost_for`` ``(P,)`` carries the
    frames since each target was last found across chunks (updated in place).
    """
    import cv2

    n, (H, W) = len(frames), frames.shape[1:]
    P, S = templates.shape[:2]
    h = S // 2
    r_max = h + search * _MAX_SEARCH_STEPS
    out = np.full((n, P, 2), np.nan)
    found = np.zeros((n, P), bool)
    pos = np.array(seeds, dtype=float)
    for t in range(n):
        pad = np.pad(frames[t].astype(np.float32), r_max + 1, mode="edge")
        for p in range(P):
            reach = search * min(1 + int(lost_for[p]), _MAX_SEARCH_STEPS)
            r = h + reach
            cu, cv = np.round(pos[p]).astype(int) + r_max + 1
            region = pad[cv - r:cv + r + 1, cu - r:cu + r + 1]
            score = cv2.matchTemplate(region, templates[p], cv2.TM_CCOEFF_NORMED)
            j, i = np.unravel_index(np.argmax(score), score.shape)
            if not score[j, i] >= min_correlation:
                lost_for[p] += 1
                continue
            # subpixel peak: a parabola through the maximum and its neighbours, per axis
            du = _parabolic_peak(*score[j, i - 1:i + 2]) if 0 < i < score.shape[1] - 1 else 0.0
            dv = _parabolic_peak(*score[j - 1:j + 2, i]) if 0 < j < score.shape[0] - 1 else 0.0
            est = np.round(pos[p]) + np.array([i - reach + du, j - reach + dv])
            if 0 <= est[0] <= W - 1 and 0 <= est[1] <= H - 1:
                out[t, p], found[t, p] = est, True
                pos[p], lost_for[p] = est, 0
            else:
                lost_for[p] += 1
    return out, found


def track(videos: Video | Sequence[Video], uv0=None, *, method: str = "targets", kind: str = "corner",
          half_window: int = 5, subset=(11, 11), warp: str = "translation", direction="auto", search_px: int = 2,
          interpolation: str = "bspline", reference_frames: int = 1, rereference_px: float = 0.25,
          max_iterations: int = 20, chunk: int = 128, min_quality: float = 8.0, max_jump_px: float = 3.0,
          min_correlation: float | None = None, start: int = 0, stop: int | None = None, progress=None,
          checkpoint=None) -> Tracks:
    """Track targets, or texture without targets, through synchronised videos.

    ``method="targets"`` (default) follows checkerboard-corner targets or dots (this
    module's tracker). ``"lk"`` (Lucas–Kanade, inverse-compositional Gauss–Newton on the
    zero-normalised SSD, translation or affine warp, B-spline interpolation) and ``"sof"``
    (Javh, Slavič & Boltežar 2017's simplified optical flow) follow ``subset``-sized windows
    of any texture — stripes, speckle, natural surfaces (:mod:`vgjax.tracking.subsets`). With several
    cameras, each view is tracked on its own: give matched points (:func:`match_targets`,
    :func:`vgjax.tracking.match_subsets`), then triangulate as for targets.

    Args:
        videos: one :class:`vgjax.io.Video` per camera (or one video).
        uv0: ``(C, P, 2)`` (or ``(P, 2)`` for one camera) pixels in frame ``start``, px, in
            the same order for every camera (the point IDs). NaN where a camera does not see
            a point: that camera's track of it stays NaN. Subset methods with one camera:
            ``None`` takes :func:`vgjax.tracking.select_points`' grid of well-textured
            points (1-D precision for ``direction="gradient"``).
        method: ``"targets"``, ``"lk"`` or ``"sof"``.
        kind: targets: ``"corner"`` (checkerboard-corner targets, model fit) or ``"dot"``
            (bright circular dots, grey centroid).
        half_window: targets: corner window half-size, or dot window radius, px.
        subset: subset methods: ``(h, w)`` odd window size, px (an int for a square).
        warp: ``"lk"``: ``"translation"`` or ``"affine"`` (subsets that strain or rotate).
        direction: subset methods: ``None`` solves both components; ``"gradient"`` only the
            displacement along each subset's dominant gradient (the 1-D mode for stripes:
            no drift along them; the sign convention is ``n_x + n_y >= 0``, and points
            within 2° of its boundary warn); a ``(2,)`` unit vector fixes the direction;
            ``(P, 2)`` or ``(C, P, 2)`` fix it per point (an earlier recording's
            :attr:`Tracks.directions`: the same signs in every recording; a zero row takes
            that point's gradient). ``"auto"``: ``"gradient"`` for ``"sof"``, ``None`` for ``"lk"``.
        search_px: ``"lk"``: the coarse integer ZNCC search radius around the previous
            frame's displacement, px (0: none; motion between frames beyond this is lost).
        interpolation: ``"lk"``: ``"bspline"`` (cubic B-spline, prefiltered) or
            ``"bicubic"`` (Keys' convolution, faster, more interpolation bias).
        reference_frames: subset methods: the reference is the mean of this many frames
            from ``start`` (less template noise; displacements are then relative to the
            mean position over them).
        rereference_px: ``"sof"``: a point whose displacement since its reference exceeds
            this takes the first reference shifted to its displacement as its new
            reference, px (the flow is linearised: its gain error grows as ``(ω u)²/6``
            for a texture of angular frequency ``ω``, 26 % at 1 px on 5 px stripes; 1.4 %
            at the default 0.25 px).
        max_iterations: ``"lk"``: Gauss–Newton iterations per frame at most.
        chunk: frames per vectorised call (memory: chunk × frame size).
        min_quality: corners with a lower quality score are marked lost (NaN).
        max_jump_px: targets: the coarse search radius per frame, px; a position further
            than this from the target's last good position is marked lost.
        min_correlation: lowest normalised cross-correlation (-1..1) that counts as found:
            targets' coarse step (default 0.5), subsets' final match (default 0.8).
        start: first frame to track.
        stop: frame after the last one to track (default: the end).
        progress: optional callable ``progress(frames_done, frames_total)``.
        checkpoint: targets: optional ``.npz`` path: the state is saved there (atomically)
            after every chunk, and a later call with the same videos and settings resumes
            from the last completed chunk instead of starting over (interrupted runs). The
            file is removed when tracking completes; one from a different run is an error.

    Returns:
        :class:`Tracks` (with ``std`` for the subset methods).
    """
    videos = [videos] if isinstance(videos, Video) else list(videos)
    if not videos or not all(isinstance(v, Video) for v in videos):
        raise InputError("videos must be vgjax.io.Video objects (from vgjax.io.open_video), one per camera")
    C = len(videos)
    if method not in ("targets", *subsets.METHODS):
        raise InputError(f"method must be 'targets', 'lk' or 'sof', got {method!r}")
    if uv0 is None:
        if method == "targets" or C != 1:
            raise InputError("uv0 is needed (the start pixels) except for one camera with method 'lk' or 'sof', "
                             "where a grid of well-textured points is chosen")
        one_d = subsets.resolve_direction(method, direction) is not None
        uv0 = subsets.select_points(videos[0][start], subset=subset, direction="gradient" if one_d else None,
                                    interpolation=interpolation if method == "lk" else "bspline")
    uv0 = np.asarray(_checks.array("uv0", uv0, last=2, allow_nan=True))
    if uv0.ndim == 2:
        uv0 = uv0[None]
    if uv0.ndim != 3 or uv0.shape[0] != C:
        raise InputError(f"uv0 must be (C, P, 2) with C = {C} cameras (or (P, 2) for one), got shape "
                         f"{tuple(uv0.shape)}")
    if kind not in ("corner", "dot"):
        raise InputError(f"kind must be 'corner' or 'dot', got {kind!r}")
    seen0 = np.isfinite(uv0).all(axis=-1)  # (C, P)
    if np.any(np.isnan(uv0).any(-1) & ~np.isnan(uv0).all(-1)):
        raise InputError("uv0: a start position has one coordinate NaN; mark an unseen target with NaN in both")
    unseen = np.nonzero(~seen0.any(axis=0))[0]
    if unseen.size:
        raise InputError(f"uv0: targets {unseen.tolist()} have no start position in any camera")
    lengths = [len(v) for v in videos]
    n_frames = min(lengths)
    if len(set(lengths)) > 1:
        warnings.warn(f"videos have different lengths {lengths}; tracking the first {n_frames} frames of each",
                      stacklevel=2)
    stop = n_frames if stop is None else min(int(stop), n_frames)
    if not 0 <= start < stop:
        raise InputError(f"start must be in [0, {stop}), got {start}")
    for c, v in enumerate(videos):
        H, W = v.shape
        outside = (uv0[c, :, 0] < 0) | (uv0[c, :, 0] > W - 1) | (uv0[c, :, 1] < 0) | (uv0[c, :, 1] > H - 1)
        if np.any(outside):
            raise InputError(f"uv0[{c}]: targets {np.nonzero(outside)[0].tolist()} lie outside the "
                             f"{W}x{H} frames of {v.path}")
    T, P = stop - start, uv0.shape[1]
    if method != "targets":
        return _track_subsets(videos, uv0, method=method, subset=subset, warp=warp, direction=direction,
                              search_px=search_px, interpolation=interpolation, reference_frames=reference_frames,
                              rereference_px=rereference_px, max_iterations=max_iterations, chunk=chunk,
                              min_correlation=0.8 if min_correlation is None else min_correlation, start=start,
                              stop=stop, progress=progress, checkpoint=checkpoint)
    min_correlation = 0.5 if min_correlation is None else min_correlation
    h = int(_checks.positive("half_window", half_window, integer=True))
    chunk = int(_checks.positive("chunk", chunk, integer=True))
    search = int(np.ceil(_checks.positive("max_jump_px", max_jump_px))) + 1
    fingerprint = json.dumps({"videos": [[str(v.path), len(v), list(v.shape)] for v in videos],
                              "uv0": np.asarray(uv0).round(6).tolist(), "kind": kind, "half_window": h,
                              "chunk": chunk, "min_quality": min_quality, "max_jump_px": max_jump_px,
                              "min_correlation": min_correlation, "start": start, "stop": stop})
    state = _load_checkpoint(checkpoint, fingerprint) if checkpoint is not None else None
    if state is None:
        uv, quality = np.full((C, T, P, 2), np.nan), np.full((C, T, P), np.nan)
        resume_camera, resume_frame = 0, start
    else:
        uv, quality = state["uv"], state["quality"]
        resume_camera, resume_frame = int(state["camera"]), int(state["frame"])
    for c, video in enumerate(videos):
        idx = np.nonzero(seen0[c])[0]  # the targets this camera sees at the start
        if c < resume_camera or idx.size == 0:
            continue
        start_c = uv0[c, idx]
        first_frame = video[start]
        templates = target_templates(first_frame, start_c, h)
        shapes = detect.corner_shapes(first_frame, start_c, half_window=h)[0] if kind == "corner" else None
        if state is not None and c == resume_camera:
            last, coarse_pos = state["last"].copy(), state["coarse_pos"].copy()
            lost_for, gap = state["lost_for"].copy(), state["gap"].copy()
            first = resume_frame
        else:
            last, coarse_pos = start_c.copy(), start_c.copy()
            lost_for = np.zeros(idx.size, int)  # frames since the coarse step last found each target
            gap = np.zeros(idx.size, int)  # frames since each target's last good (refined) position
            first = start
        for a, frames in video.chunks(chunk, first, stop):
            n = len(frames)
            seeds, found = coarse_search(frames, templates, coarse_pos, search, min_correlation, lost_for)
            coarse_pos = np.where(np.isfinite(seeds[-1]), seeds[-1], coarse_pos) if n else coarse_pos
            for t in range(n):  # frames where a target was not found: start at its last found place
                seeds[t] = np.where(found[t][:, None], seeds[t], seeds[t - 1] if t else last)
            if n < chunk:  # pad the last chunk: one compiled shape for the whole video
                frames = np.concatenate([frames, np.repeat(frames[-1:], chunk - n, axis=0)])
                seeds = np.concatenate([seeds, np.repeat(seeds[-1:], chunk - n, axis=0)])
            if kind == "corner":  # refresh each target's shape (edge normals, blur) where it is seen well
                new_shapes, shape_quality = detect.corner_shapes(frames[0], seeds[0], half_window=h)
                shapes = np.where((shape_quality >= min_quality)[:, None], new_shapes, shapes)
                est, q = detect.fit_corner_windows(frames, seeds, shapes, half_window=h)
                good = q >= min_quality
            else:
                est = np.array(detect.refine_dots(frames, seeds, radius=h))
                q = np.ones(est.shape[:2])
                good = np.isfinite(est[..., 0])
            est, q, good = est[:n], q[:n], good[:n] & found
            ref = last.copy()  # each target's last good position, frame by frame
            for t in range(n):  # a target may have moved max_jump_px per frame since it was last good
                good[t] &= np.linalg.norm(est[t] - ref, axis=-1) <= max_jump_px * (1 + gap)
                ref = np.where(good[t][:, None], est[t], ref)
                gap = np.where(good[t], 0, gap + 1)
            est[~good] = np.nan
            uv[c][a - start:a - start + n, idx] = est
            quality[c][a - start:a - start + n, idx] = np.where(good, q, np.nan)
            last = ref  # the next chunk starts from there
            if checkpoint is not None:
                _save_checkpoint(checkpoint, fingerprint, uv=uv, quality=quality, camera=c, frame=a + n, last=last,
                                 coarse_pos=coarse_pos, lost_for=lost_for, gap=gap)
            if progress is not None:
                progress(c * T + (a - start) + n, C * T)
    if checkpoint is not None:
        Path(checkpoint).unlink(missing_ok=True)
    times = videos[0].times[start:stop] - videos[0].times[start]
    return Tracks(uv=uv, quality=quality, times=times, fs=float(videos[0].fs))


def _track_subsets(videos, uv0, *, method, subset, warp, direction, search_px, interpolation, reference_frames,
                   rereference_px, max_iterations, chunk, min_correlation, start, stop, progress, checkpoint) -> Tracks:
    """:func:`track`'s subset methods: check their arguments, run :func:`vgjax.tracking.subsets.track_subsets`."""
    if checkpoint is not None:
        raise InputError(f"checkpoint is for method 'targets'; method {method!r} does not resume (give none)")
    h, w = subsets.check_subset(subset)
    if warp not in subsets.WARPS:
        raise InputError(f"warp must be one of {subsets.WARPS}, got {warp!r}")
    if method == "sof" and warp != "translation":
        raise InputError("warp='affine' is for method 'lk' (the simplified optical flow is a translation)")
    direction = subsets.resolve_direction(method, direction)
    if direction is not None and not (isinstance(direction, str) and direction == "gradient"):
        vec = np.asarray(_checks.array("direction", direction, last=2))
        C, P = uv0.shape[:2]
        if vec.ndim not in (1, 2, 3) or (vec.ndim > 1 and vec.shape[-2] != P) or (vec.ndim == 3 and len(vec) != C):
            raise InputError(f"direction must be None, 'gradient', a (2,) vector, or ({P}, 2) / ({C}, {P}, 2) per "
                             f"point (e.g. an earlier recording's Tracks.directions), got shape {vec.shape}")
        if vec.ndim == 1 and np.linalg.norm(vec) == 0:
            raise InputError("direction must be None, 'gradient' or a non-zero (2,) vector")
        direction = np.broadcast_to(vec, (C, P, 2))
    if direction is not None and warp == "affine":
        raise InputError("direction (the 1-D mode) works with warp='translation' only")
    if interpolation not in subsets.INTERPOLATIONS:
        raise InputError(f"interpolation must be one of {subsets.INTERPOLATIONS}, got {interpolation!r}")
    search_px = _checks.nonnegative("search_px", search_px)
    if search_px != int(search_px):
        raise InputError(f"search_px must be a whole number of pixels, got {search_px}")
    search_px = int(search_px)
    reference_frames = int(_checks.positive("reference_frames", reference_frames, integer=True))
    if start + reference_frames > stop:
        raise InputError(f"reference_frames = {reference_frames} is more than the {stop - start} frames tracked")
    max_iterations = int(_checks.positive("max_iterations", max_iterations, integer=True))
    rereference_px = float(_checks.positive("rereference_px", rereference_px))
    chunk = int(_checks.positive("chunk", chunk, integer=True))
    if not -1.0 <= float(min_correlation) <= 1.0:
        raise InputError(f"min_correlation must lie in [-1, 1], got {min_correlation}")
    for c, v in enumerate(videos):
        H, W = v.shape
        u, vv = uv0[c, :, 0], uv0[c, :, 1]
        near = np.isfinite(u) & ((np.round(u) < (w - 1) // 2 + 1) | (np.round(u) > W - (w - 1) // 2 - 2)
                                 | (np.round(vv) < (h - 1) // 2 + 1) | (np.round(vv) > H - (h - 1) // 2 - 2))
        if np.any(near):
            raise InputError(f"uv0[{c}]: points {np.nonzero(near)[0].tolist()[:10]} are too near the border of the "
                             f"{W}x{H} frames for a {h}x{w} px subset")
    uv, quality, std, directions = subsets.track_subsets(
        videos, uv0, method=method, subset=(h, w), warp=warp, direction=direction, search_px=search_px,
        interpolation=interpolation, min_correlation=float(min_correlation), max_iterations=max_iterations,
        reference_frames=reference_frames, rereference_px=rereference_px, chunk=chunk, start=start, stop=stop,
        progress=progress)
    times = videos[0].times[start:stop] - videos[0].times[start]
    return Tracks(uv=uv, quality=quality, times=times, fs=float(videos[0].fs), std=std, directions=directions)


def _save_checkpoint(path, fingerprint: str, **state) -> None:
    atomic_savez(path, fingerprint=np.array(fingerprint), **state)


def _load_checkpoint(path, fingerprint: str):
    """The saved state at ``path`` (None when there is no file yet)."""
    import zipfile

    path = Path(path)
    if not path.exists():
        return None
    try:
        with np.load(path) as z:
            state = {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, NotImplementedError) as exc:
        raise FileFormatError(f"checkpoint {path}: unreadable ({exc}); delete it to start over") from None
    if str(state.get("fingerprint")) != fingerprint:
        raise InputError(f"checkpoint {path} belongs to another tracking run (other videos or settings); "
                         "delete it or give another checkpoint path")
    return state


def detect_targets(frame, *, max_targets: int = 100, half_window: int = 5, min_quality: float = 20.0,
                   min_separation_px: float | None = None) -> np.ndarray:
    """Checkerboard-corner targets in one frame, ready to start :func:`track` from.

    Harris maxima (:func:`vgjax.tracking.detect.find_corners`) refined to subpixel by the
    X-junction fit; a maximum whose fitted quality is below ``min_quality`` (a target's
    edge, texture, noise) or that lies within ``min_separation_px`` (default ``2 half_window``)
    of a stronger accepted one is dropped.

    Args:
        frame: ``(H, W)`` grey values.
        max_targets: at most this many, strongest first.
        half_window: as in :func:`track`.
        min_quality: lowest fit quality (contrast-to-noise) accepted; stricter than
            :func:`track`'s default, because spurious maxima at a target's rim score about 10.

    Returns:
        ``(P, 2)`` subpixel target positions, px.
    """
    frame = np.asarray(frame, dtype=float)
    h = int(_checks.positive("half_window", half_window, integer=True))
    sep = 2.0 * h if min_separation_px is None else float(min_separation_px)
    candidates = detect.find_corners(frame, max_corners=4 * int(max_targets), min_distance=h)
    if not len(candidates):
        return np.zeros((0, 2))
    est, q = detect.refine_corners(frame, candidates, half_window=h, return_quality=True)
    est, q = np.asarray(est), np.asarray(q)
    keep = []
    for i in range(len(est)):  # candidates come strongest first
        if not (q[i] >= min_quality and np.linalg.norm(est[i] - candidates[i]) <= h):
            continue
        if all(np.linalg.norm(est[i] - est[k]) > sep for k in keep):
            keep.append(i)
        if len(keep) == max_targets:
            break
    return est[keep]
