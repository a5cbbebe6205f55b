"""Seeing a mode: magnified videos and mode-shape images from :class:`FieldModes`.

Magnification is driven by the fitted modal response, not by a band-pass of the video:
the frame at time ``t`` is re-sampled so that each pixel moves by ``(factor - 1) u_r(x, t)``
more, with ``u_r(x, t) = Re(Psi_r(x) q_r(t))`` the mode's identified 2-D motion: each pixel's
map measures it along the pixel's own direction (:meth:`FieldModes.mode_displacement`), and
a local least-squares fit over two wavelengths (:func:`vgjax.fullfield.phase.local_vectors`,
inverse-variance weights) gives the vector (only its component across stripes, where the
texture has one orientation). That fit is a Gaussian of two wavelengths (16 px at the
default): the magnified motion is a smoothed one. Noise and the other modes are therefore not
amplified; where no pixel nearby is measured, and outside the region, the frame is left as
it is. The
re-sampling is Lagrangian (a warp of the recorded frame, cv2.remap with cubic
interpolation), the equivalent of the phase shift of the pyramid coefficients
(Wadhwa et al. 2013) for motions below the filters' wavelength.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from vgjax import validation
from vgjax.files import temporary_path
from vgjax.errors import InputError
from vgjax.fullfield.modes import FieldModes
from vgjax.fullfield.phase import local_vectors, video_frames

__all__ = ["magnify", "mode_shape_image"]


def magnify(video, result: FieldModes, mode: int, factor: float, path, *, frames=None,
            playback_fps: float | None = None) -> Path:
    """A video of the recording with one identified mode magnified.

    Args:
        video: the :class:`vgjax.io.Video` (or ``(T, H, W)`` frames) ``result`` came from.
        result: :class:`FieldModes` of :func:`vgjax.fullfield.modes`.
        mode: the mode, 1-based as the tables.
        factor: the magnification (> 1: the mode's motion times ``factor``).
        path: ``.mp4`` (MPEG-4, OpenCV's writer) or ``.gif`` (Pillow) output file.
        frames: the frames to write (default all, at most 600 for a GIF).
        playback_fps: frame rate of the file (default the recording's, at most 30: slow motion).

    Returns:
        The path written (atomically: a temporary file, then a rename).

    Reference: module docstring; Wadhwa et al. 2013 (ACM TOG 32(4)) for phase-based
    magnification.
    """
    import cv2

    if not isinstance(result, FieldModes):
        raise InputError(f"result must be a vgjax.fullfield.FieldModes, got {type(result).__name__}")
    r = result.mode_index(mode)
    factor = validation.positive("factor", factor)
    if not factor > 1:
        raise InputError(f"factor must be > 1 (the mode's motion times factor), got {factor:g}")
    path = Path(path)
    kind = path.suffix.lower()
    if kind not in (".mp4", ".gif"):
        raise InputError(f"path {str(path)!r}: the magnified video is written as .mp4 or .gif")
    if not path.parent.is_dir():
        raise InputError(f"path {str(path)!r}: folder {str(path.parent)!r} does not exist")
    source, n, _ = video_frames(video)
    x0, y0, w, h = result.roi
    first = np.asarray(source[0], np.float32)
    H, W = first.shape
    if n != len(result.coordinates) or x0 + w > W or y0 + h > H \
            or not np.array_equal(first[y0:y0 + h, x0:x0 + w], result.reference):
        raise InputError(f"video ({n} frames of {W}x{H} px) is not the recording the result came from "
                         f"({len(result.coordinates)} frames; its first frame differs in the region {result.roi})")
    if frames is None:
        index = np.arange(n if kind == ".mp4" else min(n, 600))
    else:
        index = np.asarray(list(frames) if not isinstance(frames, np.ndarray) else frames)
        if index.ndim != 1 or index.size == 0 or index.dtype.kind not in "iu" or index.min() < 0 or index.max() >= n:
            raise InputError(f"frames must be a non-empty 1-D sequence of integer frame indices in [0, {n})")
    fps = min(result.fs, 30.0) if playback_fps is None else validation.positive("playback_fps", playback_fps)
    # the mode's 2-D motion: each pixel measures its map along its own direction; the local fit
    # (inverse-variance weights, a Gaussian of two wavelengths) gives the vector a warp needs (moving
    # each pixel along its own direction would tear the texture where directions differ)
    psi, psi_std = result.maps[r], result.maps_std[r]
    valid = np.isfinite(psi) & np.isfinite(psi_std) & (psi_std > 0)
    weights = np.where(valid, 1.0 / np.where(valid, psi_std, 1.0) ** 2, 0.0)
    fit = local_vectors(weights, result.directions, 2.0 * float(result.settings.get("wavelength_px", 8.0)))
    re, im = fit(np.stack([np.real(psi), np.imag(psi)]).astype(np.float64)).astype(np.float32)  # (h, w, 2) each
    gx, gy = np.meshgrid(np.arange(W, dtype=np.float32), np.arange(H, dtype=np.float32))
    sample = np.stack([np.asarray(source[int(i)], np.float32) for i in index[:: max(1, len(index) // 8)]])
    lo, hi = np.percentile(sample, [0.5, 99.5])

    def magnified(i):  # one 8-bit frame: the recording warped by (factor - 1) times the mode's motion
        q = result.coordinates[int(i), r]
        d = (factor - 1.0) * (re * np.float32(q.real) - im * np.float32(q.imag))  # (h, w, 2) px
        mx, my = gx.copy(), gy.copy()
        mx[y0:y0 + h, x0:x0 + w] -= d[..., 0]
        my[y0:y0 + h, x0:x0 + w] -= d[..., 1]
        f = cv2.remap(np.asarray(source[int(i)], np.float32), mx, my, cv2.INTER_CUBIC, borderMode=cv2.BORDER_REPLICATE)
        return np.clip((f - lo) * (255.0 / max(hi - lo, 1e-9)), 0, 255).astype(np.uint8)

    tmp = temporary_path(path, suffix=kind)
    try:
        if kind == ".mp4":  # frame by frame: a long clip is never held whole
            writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), float(fps), (W, H), isColor=False)
            try:
                if not writer.isOpened():
                    raise InputError(f"path {str(path)!r}: OpenCV cannot write MPEG-4 here")
                for i in index:
                    writer.write(magnified(i))
            finally:
                writer.release()
        else:
            from PIL import Image

            images = [Image.fromarray(magnified(i)) for i in index]
            images[0].save(tmp, format="GIF", save_all=True, append_images=images[1:], loop=0,
                           duration=round(1000 / fps))
        if tmp.stat().st_size == 0:
            raise InputError(f"path {str(path)!r}: the video writer wrote nothing")
        tmp.replace(path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def mode_shape_image(result: FieldModes, mode: int, path=None, *, min_fraction: float = 0.05):
    """The mode's amplitude (px) and phase (deg) over the reference frame, with colour bars.

    Args:
        result: :class:`FieldModes`.
        mode: the mode, 1-based.
        path: a ``.png`` to write (default: return the figure).
        min_fraction: pixels whose amplitude is below this fraction of the map's 99th
            percentile are left uncoloured in the phase panel (their phase is noise).

    Returns:
        The matplotlib figure, or with ``path`` the path written (atomically; the figure is
        not attached to pyplot then).

    Reference: the maps of :func:`vgjax.fullfield.modes` (module docstring there).
    """
    if not isinstance(result, FieldModes):
        raise InputError(f"result must be a vgjax.fullfield.FieldModes, got {type(result).__name__}")
    if not 0 <= float(min_fraction) < 1:
        raise InputError(f"min_fraction must be in [0, 1), got {min_fraction!r}")
    if path is not None:
        path = Path(path)
        if path.suffix.lower() != ".png" or not path.parent.is_dir():
            raise InputError(f"path {str(path)!r}: a .png in an existing folder is expected")
        from matplotlib.figure import Figure  # no pyplot: the user's backend stays as it is

        make_figure = Figure
    else:
        import matplotlib.pyplot as plt

        make_figure = plt.figure
    r = result.mode_index(mode)
    psi = result.maps[r]
    amp = np.abs(psi)
    top = float(np.nanpercentile(amp, 99)) if np.isfinite(amp).any() else 1.0
    phase = np.degrees(np.angle(psi))
    phase = np.where(amp >= min_fraction * top, phase, np.nan)
    h, w = amp.shape
    wide = w > 3 * h  # a beam: colour bars below the maps
    panel = 10.0 * h / w if wide else 4.0
    fig = make_figure(figsize=(10.0 if wide else 4.0 * w / h + 1.5, 2 * panel + (2.4 if wide else 0.8)),
                      layout="constrained")
    axes = fig.subplots(2, 1)
    m = result.modes
    what = "RMS" if result.excitation == "ambient" else "at t = 0"
    for ax, data, label, cmap, lim in ((axes[0], amp, f"amplitude {what}, px", "inferno", (0, top)),
                                       (axes[1], phase, "phase, deg", "twilight", (-180, 180))):
        ax.imshow(result.reference, cmap="gray")
        im = ax.imshow(data, cmap=cmap, alpha=0.75, vmin=lim[0], vmax=lim[1])
        fig.colorbar(im, ax=ax, label=label, location="bottom" if wide else "right", shrink=0.6 if wide else 0.9,
                     aspect=40 if wide else 20)
        ax.set_axis_off()
    axes[0].set_title(f"mode {r + 1}: {float(m.frequency[r]):.4g} Hz, damping {100 * float(m.damping[r]):.3g} %"
                      f" (along each pixel's direction)")
    if path is None:
        return fig
    tmp = temporary_path(path, suffix=".png")
    try:
        fig.savefig(tmp, dpi=110)
        tmp.replace(path)
    finally:
        tmp.unlink(missing_ok=True)
    return path
