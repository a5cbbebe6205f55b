"""Targets through the frames of one or more synchronised videos.

:func:`track` follows checkerboard-corner targets (or dots) from given starting pixels
through every frame, streaming the video in chunks (never the whole recording in memory).
Two steps per frame: a coarse step follows each target frame by frame with normalised
cross-correlation (``cv2.matchTemplate``, ``TM_CCOEFF_NORMED``) of its first-frame
template in a search region of ``max_jump_px`` around its previous position, with a
parabolic peak fit; then each chunk's frames are refined to subpixel in one vectorised
call (:func:`vgjax.detect.refine_corners` or :func:`~vgjax.detect.refine_dots`) started
at the coarse positions. A target is marked NaN in a frame where the correlation peak is
below ``min_correlation``, its quality score drops below ``min_quality``, or it is further
than ``max_jump_px`` from its last good position (occluded, out of view, or a
mis-track); it is re-acquired near its last good position in later frames. The output
``uv (C, T, P, 2)`` goes straight into :func:`vgjax.two_stage` and :func:`vgjax.refine`.
"""

from __future__ import annotations

import dataclasses
import warnings
from collections.abc import Sequence

import numpy as np

from vgjax import _checks, detect
from vgjax.errors import InputError
from vgjax.io import Video


def _templates(frame, uv, h: int):
    """``(P, 2h+1, 2h+1)`` float32 patches of ``frame`` centred on the rounded ``uv``."""
    H, W = frame.shape
    pad = np.pad(frame.astype(np.float32), h + 1, mode="edge")
    centre = np.round(uv).astype(int) + h + 1
    return np.stack([pad[v - h:v + h + 1, u - h:u + h + 1] for u, v in centre])


_MAX_SEARCH_STEPS = 6


def _coarse(frames, templates, seeds, search: int, min_correlation: float, lost_for):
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
            du = dv = 0.0  # parabolic peak interpolation, one axis at a time
            if 0 < i < score.shape[1] - 1:
                a, b, c = score[j, i - 1], score[j, i], score[j, i + 1]
                du = 0.5 * (a - c) / (a - 2 * b + c) if a - 2 * b + c < 0 else 0.0
            if 0 < j < score.shape[0] - 1:
                a, b, c = score[j - 1, i], score[j, i], score[j + 1, i]
                dv = 0.5 * (a - c) / (a - 2 * b + c) if a - 2 * b + c < 0 else 0.0
            est = np.round(pos[p]) + np.array([i - reach + du, j - reach + dv])
            if 0 <= est[0] <= W - 1 and 0 <= est[1] <= H - 1:
                out[t, p], found[t, p] = est, True
                pos[p], lost_for[p] = est, 0
            else:
                lost_for[p] += 1
    return out, found

__all__ = ["Tracks", "track"]


@dataclasses.dataclass(frozen=True)
class Tracks:
    """Result of :func:`track`.

    Attributes:
        uv: ``(C, T, P, 2)`` pixel positions per camera, frame, target; NaN where lost.
        quality: ``(C, T, P)`` quality score of each observation (contrast-to-noise of the
            fitted target; NaN where lost).
        times: ``(T,)`` frame times, s, from the first frame (camera 0's time stamps where
            its file has them).
        fs: frame rate, Hz.
    """

    uv: np.ndarray
    quality: np.ndarray
    times: np.ndarray
    fs: float

    def save(self, path) -> None:
        """Write ``uv``, ``quality``, ``times`` and ``fs`` to an ``.npz`` file (atomically)."""
        from pathlib import Path

        from vgjax._files import temporary_path

        path = Path(path)
        tmp = temporary_path(path, suffix=".npz")
        try:
            np.savez(tmp, uv=self.uv, quality=self.quality, times=self.times, fs=self.fs)
            tmp.replace(path)
        finally:
            tmp.unlink(missing_ok=True)

    @classmethod
    def load(cls, path) -> "Tracks":
        from vgjax.errors import FileFormatError

        try:
            with np.load(path) as z:
                return cls(uv=z["uv"], quality=z["quality"], times=z["times"], fs=float(z["fs"]))
        except (OSError, KeyError, ValueError) as exc:
            raise FileFormatError(f"{path}: not a vgjax tracks file ({exc})") from None


def track(videos: Video | Sequence[Video], uv0, *, kind: str = "corner", half_window: int = 5,
          chunk: int = 128, min_quality: float = 8.0, max_jump_px: float = 3.0, min_correlation: float = 0.5,
          start: int = 0,
          stop: int | None = None, progress=None) -> Tracks:
    """Track targets through synchronised videos.

    Args:
        videos: one :class:`vgjax.io.Video` per camera (or one video).
        uv0: ``(C, P, 2)`` (or ``(P, 2)`` for one camera) target pixels in frame ``start``,
            px, in the same target order for every camera (the target IDs).
        kind: ``"corner"`` (checkerboard-corner targets, model fit) or ``"dot"`` (bright
            circular dots, grey centroid).
        half_window: corner window half-size, or dot window radius, px.
        chunk: frames refined per vectorised call (memory: chunk × frame size).
        min_quality: corners with a lower quality score are marked lost (NaN).
        max_jump_px: the coarse search radius per frame, px; a position further than this
            from the target's last good position is marked lost.
        min_correlation: lowest normalised cross-correlation (-1..1) of the coarse step
            that counts as the target being found.
        start, stop: frame range to track.
        progress: optional callable ``progress(frames_done, frames_total)``.

    Returns:
        :class:`Tracks`.
    """
    videos = [videos] if isinstance(videos, Video) else list(videos)
    if not videos or not all(isinstance(v, Video) for v in videos):
        raise InputError("videos must be vgjax.io.Video objects (from vgjax.io.open_video), one per camera")
    C = len(videos)
    uv0 = np.asarray(_checks.array("uv0", uv0, last=2))
    if uv0.ndim == 2:
        uv0 = uv0[None]
    if uv0.ndim != 3 or uv0.shape[0] != C:
        raise InputError(f"uv0 must be (C, P, 2) with C = {C} cameras (or (P, 2) for one), got shape "
                         f"{tuple(uv0.shape)}")
    if kind not in ("corner", "dot"):
        raise InputError(f"kind must be 'corner' or 'dot', got {kind!r}")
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
    uv = np.full((C, T, P, 2), np.nan)
    quality = np.full((C, T, P), np.nan)
    h = int(_checks.positive("half_window", half_window, integer=True))
    chunk = int(_checks.positive("chunk", chunk, integer=True))
    search = int(np.ceil(_checks.positive("max_jump_px", max_jump_px))) + 1
    for c, video in enumerate(videos):
        last = uv0[c].copy()
        templates = _templates(video[start], uv0[c], h)
        coarse_pos = uv0[c].copy()
        lost_for = np.zeros(P, int)  # frames since the coarse step last found each target
        gap = np.zeros(P, int)  # frames since each target's last good (refined) position
        for a, frames in video.chunks(chunk, start, stop):
            n = len(frames)
            seeds, found = _coarse(frames, templates, coarse_pos, search, min_correlation, lost_for)
            coarse_pos = np.where(np.isfinite(seeds[-1]), seeds[-1], coarse_pos) if n else coarse_pos
            for t in range(n):  # frames where a target was not found: start at its last found place
                seeds[t] = np.where(found[t][:, None], seeds[t], seeds[t - 1] if t else last)
            if n < chunk:  # pad the last chunk: one compiled shape for the whole video
                frames = np.concatenate([frames, np.repeat(frames[-1:], chunk - n, axis=0)])
                seeds = np.concatenate([seeds, np.repeat(seeds[-1:], chunk - n, axis=0)])
            if kind == "corner":
                est, q = detect.refine_corners(frames, seeds, half_window=h, return_quality=True)
                est, q = np.array(est), np.array(q)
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
            uv[c, a - start:a - start + n] = est
            quality[c, a - start:a - start + n] = np.where(good, q, np.nan)
            last = ref  # the next chunk starts from there
            if progress is not None:
                progress(c * T + (a - start) + n, C * T)
    times = videos[0].times[start:stop] - videos[0].times[start]
    return Tracks(uv=uv, quality=quality, times=times, fs=float(videos[0].fs))
