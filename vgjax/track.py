"""Targets through the frames of one or more synchronised videos.

:func:`track` follows checkerboard-corner targets (or dots) from given starting pixels
through every frame, streaming the video in chunks (never the whole recording in memory):
each chunk's frames are refined in one vectorised call (:func:`vgjax.detect.refine_corners`)
from the previous chunk's last good positions, so a target may move up to about half the
window within one chunk (use a smaller ``chunk`` for larger motions). A target is marked
NaN in a frame where its quality score drops below ``min_quality`` or it is further than
``max_jump_px`` from its last good position (occluded, out of view, or a mis-track); it
is re-acquired from the last good position in later frames. The output ``uv (C, T, P, 2)`` goes straight into :func:`vgjax.two_stage`
and :func:`vgjax.refine`.
"""

from __future__ import annotations

import dataclasses
import warnings
from collections.abc import Sequence

import numpy as np

from vgjax import _checks, detect
from vgjax.errors import InputError
from vgjax.io import Video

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
          chunk: int = 128, min_quality: float = 8.0, max_jump_px: float = 3.0, start: int = 0,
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
        max_jump_px: a position further than this from the target's last good position
            is marked lost.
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
    for c, video in enumerate(videos):
        last = uv0[c].copy()
        for a, frames in video.chunks(chunk, start, stop):
            n = len(frames)
            if n < chunk:  # pad the last chunk: one compiled shape for the whole video
                frames = np.concatenate([frames, np.repeat(frames[-1:], chunk - n, axis=0)])
            if kind == "corner":
                est, q = detect.refine_corners(frames, last, half_window=h, return_quality=True)
                est, q = np.array(est), np.array(q)
                good = q >= min_quality
            else:
                est = np.array(detect.refine_dots(frames, last, radius=h))
                q = np.ones(est.shape[:2])
                good = np.isfinite(est[..., 0])
            est, q, good = est[:n], q[:n], good[:n]
            ref = last.copy()  # each target's last good position, frame by frame
            for t in range(n):
                good[t] &= np.linalg.norm(est[t] - ref, axis=-1) <= max_jump_px
                ref = np.where(good[t][:, None], est[t], ref)
            est[~good] = np.nan
            uv[c, a - start:a - start + n] = est
            quality[c, a - start:a - start + n] = np.where(good, q, np.nan)
            last = ref  # the next chunk starts from there
            if progress is not None:
                progress(c * T + (a - start) + n, C * T)
    times = videos[0].times[start:stop] - videos[0].times[start]
    return Tracks(uv=uv, quality=quality, times=times, fs=float(videos[0].fs))
