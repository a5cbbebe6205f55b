"""The classic two-stage route: triangulate every frame, then identify by ERA."""

from __future__ import annotations

import warnings

import jax.numpy as jnp
import numpy as np

from vgjax import validation
from vgjax.eigensystem import Modes
from vgjax.errors import GeometryWarning, IllConditionedWarning, InputError, VgjaxWarning
from vgjax.linalg import few_blas_threads
from vgjax.order_statistics import nan_upper_quartile, nanmedian, running_nanmedian
from vgjax.stabilization_diagram import identify
from vgjax.triangulation import triangulate, triangulation_angle, undetermined_message

#: Triangulation angle (degrees) below which two_stage warns: depth is then resolved
#: roughly 1/sin(angle) times worse than the image-plane position.
MIN_TRIANGULATION_ANGLE_DEG = 2.0

__all__ = ["two_stage", "fill_gaps", "despike"]


def fill_gaps(X: np.ndarray, max_gap: int, min_fraction: float = 0.5):
    """Fill NaN gaps in target histories ``(T, P, k)`` (k = 3: positions) by linear interpolation in time.

    Gaps up to ``max_gap`` frames are interpolated (edges held at the nearest sample);
    a target with a longer gap, or with less than ``min_fraction`` of its frames, is
    dropped. Returns ``(X_filled, kept)`` with ``kept`` a boolean ``(P,)``.
    """
    X = np.array(X, dtype=float)
    T, P, _ = X.shape
    kept = np.ones(P, bool)
    t = np.arange(T)
    for p in range(P):
        ok = np.all(np.isfinite(X[:, p]), axis=1)
        if ok.all():
            continue
        if ok.mean() < min_fraction:
            kept[p] = False
            continue
        bad = ~ok
        edges = np.diff(np.concatenate([[0], bad.astype(int), [0]]))
        starts, ends = np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0]
        if np.max(ends - starts) > max_gap:
            kept[p] = False
            continue
        for a in range(X.shape[2]):
            X[bad, p, a] = np.interp(t[bad], t[ok], X[ok, p, a])
    return X, kept


def despike(uv, *, window: int = 7, threshold: float = 5.0, min_px: float = 1.0, block: int = 16):
    """Drop mis-tracked observations: a Hampel filter on every pixel track.

    An observation is set to NaN where it deviates from the running median of its own
    track (``window`` frames, centred) by more than ``min_px`` and by more than
    ``threshold`` robust standard deviations. The standard deviation is the larger of the
    track's (1.4826 × the median absolute deviation from the running median, per camera,
    target and coordinate) and the local one (the 75th percentile of those deviations
    within ``block`` frames, ÷ 1.15, the largest of the block and its two neighbours): a
    vibration with few samples per period (a mode near the Nyquist frequency) departs from
    any running median by its own amplitude, and while it rings that amplitude sets the
    scale; a spike is measured against the noise where the track is quiet.

    Args:
        uv: ``(C, T, P, 2)`` pixel tracks, px (NaN = missing).
        window: frames of the running median (odd, >= 3).
        threshold: robust standard deviations a spike departs by.
        min_px: pixels a spike departs by at least.
        block: frames per block of the local scale (>= 4).

    Returns:
        ``(uv_clean, dropped)``: the tracks with the spikes set to NaN, and the ``(C, T, P)``
        mask of dropped observations.

    Reference: Hampel 1974; Pearson 2002 ("Outliers in process modeling and identification").
    """
    uv = np.array(validation.array("uv", uv, ndim=4, last=2, allow_nan=True))
    window = int(validation.positive("window", window, integer=True))
    if window < 3 or window % 2 == 0:
        raise InputError(f"window must be an odd number of frames >= 3, got {window}")
    block = int(validation.positive("block", block, integer=True))
    if block < 4:
        raise InputError(f"block must be at least 4 frames, got {block}")
    threshold = validation.positive("threshold", threshold)
    min_px = validation.nonnegative("min_px", min_px)
    C, T, P, _ = uv.shape
    half = window // 2
    # mirrored ends (not repeated ones): a spike in the first or last frame stays one sample of its window
    padded = np.pad(uv, ((0, 0), (half, half), (0, 0), (0, 0)), mode="reflect")
    n_blocks = -(-T // block)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN windows and blocks
        deviation = np.abs(uv - running_nanmedian(padded, window, axis=1))
        sigma = 1.4826 * np.expand_dims(nanmedian(deviation, axis=1), 1)
        blocks = np.pad(deviation, ((0, 0), (0, n_blocks * block - T), (0, 0), (0, 0)), constant_values=np.nan)
        local = nan_upper_quartile(blocks.reshape(C, n_blocks, block, P, 2), axis=2) / 1.1503
    edge = np.full_like(local[:, :1], np.nan)
    local = np.fmax(local, np.fmax(np.concatenate([edge, local[:, :-1]], 1), np.concatenate([local[:, 1:], edge], 1)))
    sigma = np.fmax(sigma, np.repeat(local, block, axis=1)[:, :T])
    spike = np.any((deviation > threshold * sigma) & (deviation > min_px), axis=-1)
    uv[spike] = np.nan
    return uv, spike


def despike_with_warning(uv, what: str):
    """:func:`despike` ``uv (C, T, P, 2)``; warn (naming ``what``) how many observations it dropped."""
    uv, spikes = despike(uv)
    if spikes.any():
        warnings.warn(f"{what}: {int(spikes.sum())} observations ({100 * spikes.mean():.2f} %) dropped as spikes "
                      "(mis-tracks; despike_tracks=False keeps them)", VgjaxWarning, stacklevel=3)
    return uv


@few_blas_threads
def two_stage(cameras, uv, fs: float, *, refine_steps: int = 2, max_gap: float = 0.5, return_diagram: bool = False,
              despike_tracks: bool = True, uv_std=None, directions=None, **identify_options):
    """Triangulate the tracks, remove the static positions, identify the modes by ERA.

    Args:
        cameras: ``C >= 2`` calibrated :class:`vgjax.Camera`.
        uv: ``(C, T, P, 2)`` pixel tracks (NaN = missing).
        fs: frame rate, Hz.
        refine_steps: Gauss–Newton steps of the triangulation (see :func:`vgjax.triangulate`).
        max_gap: longest gap (s) filled by interpolation; targets with longer gaps are
            dropped with a warning, and their shapes are NaN.
        return_diagram: also return the :class:`vgjax.Stabilization` behind the choice.
        despike_tracks: drop mis-tracked observations first (default; :func:`despike`, a
            Hampel filter on each pixel track: deviations above 5 robust standard
            deviations and 1 px), with a warning saying how many. Clean tracks lose nothing.
        uv_std: optional ``(C, T, P, 2)`` standard uncertainty of each observation, px, and
        directions: optional ``(C, P, 2)`` directions of the 1-D mode
            (:attr:`vgjax.tracking.Tracks.std`, :attr:`~vgjax.tracking.Tracks.directions`): the
            triangulation weighs each observation by them (:func:`vgjax.triangulate`). A
            coordinate of a target that they leave undetermined in every frame (1-D tracks
            in two cameras: motion along the stripes) is NaN in ``X`` and in the shapes,
            left out of ERA, with a warning.
        **identify_options: passed to :func:`vgjax.identify` (``decimate``: the ERA time
            horizon, ``"auto"`` by default; orders, block_rows, thresholds...).

    Returns:
        ``(modes, X)``: :class:`vgjax.Modes` with ``shapes`` ``(n, P, 3)`` (mm), and the
        triangulated positions ``X`` ``(T, P, 3)`` (mm, NaN where unseen); with
        ``return_diagram`` also the diagram (channels: the kept targets × 3 axes, less the
        undetermined coordinates).

    Reference: Xu, Wang, Gao & Zhang 2014 (the seed paper's pipeline).
    """
    cameras = validation.cameras("cameras", cameras, min_count=2)
    uv = validation.array("uv", uv, ndim=4, last=2, allow_nan=True)
    if uv.shape[0] != len(cameras):
        raise InputError(f"uv must have shape (C, T, P, 2) with C = {len(cameras)}, got {tuple(uv.shape)}")
    fs = validation.positive("fs", fs)
    if despike_tracks:
        uv = despike_with_warning(uv, "two_stage")
    X = np.asarray(triangulate(cameras, uv, refine_steps=refine_steps, uv_std=uv_std, directions=directions))
    # coordinates that no frame determines (the rest of the target placed): out of ERA, NaN in the shapes
    undetermined = np.isnan(X).all(axis=0) & np.isfinite(X).any(axis=(0, 2))[:, None]  # (P, 3)
    if undetermined.any():
        warnings.warn(undetermined_message("two_stage", undetermined), IllConditionedWarning, stacklevel=2)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # targets never seen
            rest = np.nanmedian(np.asarray(triangulate(cameras, uv, refine_steps=refine_steps)), axis=0)
        placed = (np.isfinite(X) | undetermined[None]).all(axis=2)  # (T, P): the determined coordinates are
        X = np.where(undetermined[None] & placed[..., None], rest[None], X)  # at rest, for the gap filling only
    Xf, kept = fill_gaps(X, max_gap=max(1, int(round(max_gap * fs))))
    if not kept.any():
        raise InputError("uv: no target is seen by two cameras in enough frames to identify modes")
    if not kept.all():
        warnings.warn(f"two_stage: targets {np.nonzero(~kept)[0].tolist()} dropped (too many or too long gaps)",
                      stacklevel=2)
    angle = np.asarray(triangulation_angle(cameras, Xf.mean(axis=0)))
    narrow = np.nonzero(kept & (angle < MIN_TRIANGULATION_ANGLE_DEG))[0]
    if narrow.size:
        warnings.warn(f"two_stage: near-parallel rays: triangulation angle {angle[narrow].min():.2f} deg (below "
                      f"{MIN_TRIANGULATION_ANGLE_DEG:g} deg) for targets {narrow.tolist()}; their depth motion is "
                      "poorly resolved (wider camera baseline?)", GeometryWarning, stacklevel=2)
    Y = Xf[:, kept] - Xf[:, kept].mean(axis=0)
    measured = ~undetermined[kept]  # (P_kept, 3)
    modes, diagram = identify(Y if measured.all() else Y[:, measured], fs, return_diagram=True, **identify_options)
    shapes = np.full((modes.n_modes, X.shape[1], 3), np.nan + 0j)
    if measured.all():
        shapes[:, kept] = np.asarray(modes.shapes)
    else:
        block = np.full((modes.n_modes, *measured.shape), np.nan + 0j)
        block[:, measured] = np.asarray(modes.shapes)
        shapes[:, kept] = block
        X = np.where(undetermined[None], np.nan, X)
    modes = Modes(frequency=modes.frequency, damping=modes.damping, shapes=jnp.asarray(shapes),
                  emac=modes.emac, mpc=modes.mpc)
    return (modes, X, diagram) if return_diagram else (modes, X)
