"""Targets through the frames of one or more synchronised videos.

:func:`track_targets` (behind :func:`vgjax.tracking.track`) follows checkerboard-corner
targets (or dots) from given starting pixels through every frame, streaming the video in
chunks (never the whole recording in memory). Two steps per frame: a coarse step follows
each target frame by frame with normalised cross-correlation (``cv2.matchTemplate``,
``TM_CCOEFF_NORMED``) of its first-frame template in a search region of ``max_jump_px``
around its previous position, with a parabolic peak fit; then each chunk's frames are
refined to subpixel in one vectorised call started at the coarse positions: for corners, the
X-junction model fit with each target's edge normals and blur held at their values in the
chunk's first frame (:func:`vgjax.tracking.detect.corner_shapes`,
:func:`~vgjax.tracking.detect.fit_corner_windows`: position, amplitude and level only,
analytic Jacobian, on windows cut on the host); for dots,
:func:`~vgjax.tracking.detect.refine_dots`. A target is marked NaN in a frame where the
correlation peak is below ``min_correlation``, its quality score drops below
``min_quality``, or it is further than ``max_jump_px`` from its last good position
(occluded, out of view, or a mis-track); it is re-acquired near its last good position in
later frames. The output ``uv (C, T, P, 2)`` goes straight into :func:`vgjax.two_stage` and
:func:`vgjax.refine`.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from vgjax import validation
from vgjax.files import atomic_savez
from vgjax.errors import FileFormatError, InputError
from vgjax.io import Video
from vgjax.tracking import detect
from vgjax.tracking.tracks import Tracks

__all__ = ["track_targets", "detect_targets"]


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


def track_targets(videos: Sequence[Video], uv0, options, *, chunk: int, start: int, stop: int, progress=None,
                  checkpoint=None) -> Tracks:
    """The engine of :func:`vgjax.tracking.track` for ``method="targets"`` (arguments checked there).

    Args:
        videos: ``C`` :class:`vgjax.io.Video`.
        uv0: ``(C, P, 2)`` start pixels in frame ``start``, px (NaN where a camera does not see a target).
        options: :class:`vgjax.tracking.TargetOptions`.
        chunk: frames per vectorised call (as :func:`vgjax.tracking.track`).
        start: first frame tracked.
        stop: frame after the last one tracked.
        progress: optional ``progress(frames_done, frames_total)``.
        checkpoint: optional resume file (as :func:`vgjax.tracking.track`).

    Returns:
        :class:`Tracks` (``quality``: the corner fit's contrast-to-noise, or the dots' score).
    """
    C = len(videos)
    seen0 = np.isfinite(uv0).all(axis=-1)  # (C, P)
    kind, h, min_quality, max_jump_px = options.kind, options.half_window, options.min_quality, options.max_jump_px
    min_correlation = options.min_correlation
    T, P = stop - start, uv0.shape[1]
    search = int(np.ceil(max_jump_px)) + 1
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
    """Checkerboard-corner targets in one frame, ready to start :func:`vgjax.tracking.track` from.

    Harris maxima (:func:`vgjax.tracking.detect.find_corners`) refined to subpixel by the
    X-junction fit; a maximum whose fitted quality is below ``min_quality`` (a target's
    edge, texture, noise) or that lies within ``min_separation_px`` (default ``2 half_window``)
    of a stronger accepted one is dropped.

    Args:
        frame: ``(H, W)`` grey values.
        max_targets: at most this many, strongest first.
        half_window: as in :class:`vgjax.tracking.TargetOptions`.
        min_quality: lowest fit quality (contrast-to-noise) accepted; stricter than
            the tracker's default, because spurious maxima at a target's rim score about 10.

    Returns:
        ``(P, 2)`` subpixel target positions, px.
    """
    frame = np.asarray(frame, dtype=float)
    h = int(validation.positive("half_window", half_window, integer=True))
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
