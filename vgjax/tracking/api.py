"""The tracking entry point: :func:`track` and the settings of each method.

:func:`track` checks what every method shares (the videos, the start pixels, the frame
range), resolves the method's settings into one :class:`TargetOptions` or
:class:`SubsetOptions` (each checked when it is made), and hands them to the method's
engine: :func:`vgjax.tracking.targets.track_targets` or
:func:`vgjax.tracking.subsets.track_subsets`. A setting of another method is an error,
not silently ignored. Projects (``[tracking]``), the CLI (``vgjax track``) and campaigns
reach every field by the same name.
"""

from __future__ import annotations

import dataclasses
import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from vgjax import validation
from vgjax.errors import InputError
from vgjax.io import Video
from vgjax.linalg import few_blas_threads
from vgjax.tracking import subsets, targets
from vgjax.tracking.tracks import Tracks

__all__ = ["track", "TargetOptions", "SubsetOptions", "method_options", "METHODS"]

#: The tracking methods: targets, then the target-less subset methods.
METHODS = ("targets", *subsets.METHODS)


@dataclass(frozen=True, eq=False)
class TargetOptions:
    """Settings of ``method="targets"`` (:mod:`vgjax.tracking.targets`).

    Attributes:
        kind: ``"corner"`` (checkerboard-corner targets, X-junction model fit) or ``"dot"``
            (bright circular dots, grey centroid).
        half_window: corner window half-size, or dot window radius, px.
        max_jump_px: the coarse search radius per frame, px; a position further than this
            from the target's last good position is marked lost.
        min_quality: corners with a lower quality score (contrast-to-noise) are marked lost.
        min_correlation: lowest normalised cross-correlation (-1..1) of the coarse step that
            counts as found.
    """

    kind: str = "corner"
    half_window: int = 5
    max_jump_px: float = 3.0
    min_quality: float = 8.0
    min_correlation: float = 0.5

    def __post_init__(self):
        if self.kind not in ("corner", "dot"):
            raise InputError(f"kind must be 'corner' or 'dot', got {self.kind!r}")
        object.__setattr__(self, "half_window", int(validation.positive("half_window", self.half_window, integer=True)))
        object.__setattr__(self, "max_jump_px", float(validation.positive("max_jump_px", self.max_jump_px)))
        object.__setattr__(self, "min_quality", float(validation.nonnegative("min_quality", self.min_quality)))
        object.__setattr__(self, "min_correlation", _correlation(self.min_correlation))


@dataclass(frozen=True, eq=False)
class SubsetOptions:
    """Settings of the target-less methods ``"lk"`` and ``"sof"`` (:mod:`vgjax.tracking.subsets`).

    Attributes:
        subset: ``(h, w)`` odd window size, px (an int for a square).
        direction: ``None`` solves both components; ``"gradient"`` only the displacement
            along each subset's dominant gradient (the 1-D mode for stripes: no drift along
            them; the sign convention is ``n_x + n_y >= 0``, and points within 2° of its
            boundary warn); a ``(2,)`` unit vector fixes the direction; ``(P, 2)`` or
            ``(C, P, 2)`` fix it per point (an earlier recording's :attr:`Tracks.directions`:
            the same signs in every recording; a zero row takes that point's gradient).
            ``"auto"``: ``"gradient"`` for ``"sof"``, ``None`` for ``"lk"``.
        reference_frames: the reference is the mean of this many frames from ``start`` (less
            template noise; displacements are then relative to the mean position over them).
        min_correlation: lowest ZNCC (-1..1) of the final match that counts as found.
        warp: ``"lk"`` only: ``"translation"`` or ``"affine"`` (subsets that strain or rotate).
        search_px: ``"lk"`` only: the coarse integer ZNCC search radius around the previous
            frame's displacement, px (0: none; motion between frames beyond this is lost).
        interpolation: ``"lk"`` only: ``"bspline"`` (cubic B-spline, prefiltered) or
            ``"bicubic"`` (Keys' convolution, faster, more interpolation bias).
        max_iterations: ``"lk"`` only: Gauss–Newton iterations per frame at most.
        rereference_px: ``"sof"`` only: a point whose displacement since its reference
            exceeds this takes the first reference shifted to its displacement as its new
            reference, px (the flow is linearised: its gain error grows as ``(ω u)²/6`` for a
            texture of angular frequency ``ω``, 26 % at 1 px on 5 px stripes; 1.4 % at the
            default 0.25 px).
    """

    subset: tuple = (11, 11)
    direction: object = "auto"
    reference_frames: int = 1
    min_correlation: float = 0.8
    warp: str = "translation"
    search_px: int = 2
    interpolation: str = "bspline"
    max_iterations: int = 20
    rereference_px: float = 0.25

    def __post_init__(self):
        object.__setattr__(self, "subset", subsets.check_subset(self.subset))
        if self.warp not in subsets.WARPS:
            raise InputError(f"warp must be one of {subsets.WARPS}, got {self.warp!r}")
        if self.interpolation not in subsets.INTERPOLATIONS:
            raise InputError(f"interpolation must be one of {subsets.INTERPOLATIONS}, got {self.interpolation!r}")
        search_px = validation.nonnegative("search_px", self.search_px)
        if search_px != int(search_px):
            raise InputError(f"search_px must be a whole number of pixels, got {search_px}")
        object.__setattr__(self, "search_px", int(search_px))
        for name in ("reference_frames", "max_iterations"):
            object.__setattr__(self, name, int(validation.positive(name, getattr(self, name), integer=True)))
        object.__setattr__(self, "rereference_px", float(validation.positive("rereference_px", self.rereference_px)))
        object.__setattr__(self, "min_correlation", _correlation(self.min_correlation))
        d = self.direction
        if isinstance(d, str) and d not in ("auto", "gradient"):
            raise InputError(f"direction must be None, 'auto', 'gradient' or a unit vector (per point), got {d!r}")
        if d is not None and not isinstance(d, str):
            vec = np.asarray(validation.array("direction", d, last=2))
            if vec.ndim not in (1, 2, 3) or (vec.ndim == 1 and np.linalg.norm(vec) == 0):
                raise InputError("direction must be None, 'auto', 'gradient', a non-zero (2,) vector, or (P, 2) / "
                                 f"(C, P, 2) per point (e.g. an earlier recording's Tracks.directions), got {d!r}")
            object.__setattr__(self, "direction", vec)


#: The :class:`SubsetOptions` fields that only one subset method reads.
_ONLY = {"warp": "lk", "search_px": "lk", "interpolation": "lk", "max_iterations": "lk", "rereference_px": "sof"}


def _correlation(value) -> float:
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise InputError(f"min_correlation must be a number in [-1, 1], got {value!r}") from None
    if not -1.0 <= value <= 1.0:
        raise InputError(f"min_correlation must lie in [-1, 1], got {value}")
    return value


def _fields(cls) -> dict:
    return {f.name: f.default for f in dataclasses.fields(cls)}


def _differs(value, default) -> bool:
    if isinstance(value, str) or isinstance(default, str) or value is None or default is None:
        return not (isinstance(value, str) and isinstance(default, str) and value == default
                    or value is None and default is None)
    return not np.array_equal(np.asarray(value), np.asarray(default))


def method_options(method: str, options=None, *, explicit: bool = False, **settings) -> TargetOptions | SubsetOptions:
    """The settings of one tracking method: ``options`` (or the defaults) with ``settings``
    (field names of :class:`TargetOptions` / :class:`SubsetOptions`) replacing fields.

    Only settings away from their field's default count as given (so :func:`track`'s
    keywords at their defaults leave ``options`` as it is); ``min_correlation=None`` is not
    given (its default differs between the methods). A given setting of another method is
    an :class:`~vgjax.InputError` naming it; so is a :class:`SubsetOptions` field that only
    the other subset method reads (``warp`` for ``"sof"``, ``rereference_px`` for ``"lk"``)
    away from its default. With ``explicit=True`` every setting counts as given, whatever
    its value (what a user wrote: the CLI's flags, a project's keys).
    """
    if method not in METHODS:
        raise InputError(f"method must be one of {METHODS}, got {method!r}")
    cls = TargetOptions if method == "targets" else SubsetOptions
    other = SubsetOptions if cls is TargetOptions else TargetOptions
    if options is not None and not isinstance(options, cls):
        raise InputError(f"options must be a vgjax.tracking.{cls.__name__} for method {method!r}, "
                         f"got {type(options).__name__}")
    own, theirs = _fields(cls), _fields(other)
    given = {}
    for name, value in settings.items():
        if name not in own and name not in theirs:
            raise InputError(f"{name} is not a tracking setting (those of method {method!r}: {', '.join(own)})")
        if name == "min_correlation" and value is None or not (
                explicit or name == "min_correlation" or _differs(value, own.get(name, theirs.get(name)))):
            continue
        if name not in own:
            owner = "the target-less methods 'lk' and 'sof'" if cls is TargetOptions else "method 'targets'"
            raise InputError(f"{name} is a setting of {owner}, not of method {method!r} "
                             f"(vgjax.tracking.{cls.__name__}: {', '.join(own)})")
        given[name] = value
    opts = dataclasses.replace(options or cls(), **given)
    if cls is SubsetOptions:
        for name, only in _ONLY.items():
            if only != method and (name in given if explicit else _differs(getattr(opts, name), own[name])):
                raise InputError(f"{name} is a setting of method {only!r}, not of {method!r}")
        if opts.warp == "affine" and subsets.resolve_direction(method, opts.direction) is not None:
            raise InputError("direction (the 1-D mode) works with warp='translation' only")
    return opts


@few_blas_threads
def track(videos: Video | Sequence[Video], uv0=None, *, method: str = "targets", options=None, kind: str = "corner",
          half_window: int = 5, subset=(11, 11), warp: str = "translation", direction="auto", search_px: int = 2,
          interpolation: str = "bspline", reference_frames: int = 1, rereference_px: float = 0.25,
          max_iterations: int = 20, chunk: int = 128, min_quality: float = 8.0, max_jump_px: float = 3.0,
          min_correlation: float | None = None, start: int = 0, stop: int | None = None, progress=None,
          checkpoint=None) -> Tracks:
    """Track targets, or texture without targets, through synchronised videos.

    ``method="targets"`` (default) follows checkerboard-corner targets or dots
    (:mod:`vgjax.tracking.targets`). ``"lk"`` (Lucas–Kanade, inverse-compositional
    Gauss–Newton on the zero-normalised SSD, translation or affine warp, B-spline
    interpolation; Baker & Matthews 2004) and ``"sof"`` (Javh, Slavič & Boltežar 2017's
    simplified optical flow) follow ``subset``-sized windows of any texture — stripes,
    speckle, natural surfaces (:mod:`vgjax.tracking.subsets`). With several cameras, each
    view is tracked on its own: give matched points (:func:`vgjax.tracking.match_targets`,
    :func:`vgjax.tracking.match_subsets`), then triangulate as for targets. The subset
    methods interpolate only the region of the frames that holds the points' subsets and a
    margin of at least 48 px (:func:`vgjax.tracking.subsets.tracked_region`): a few points
    in a large frame cost what their region costs, and a point that moves farther than the
    margin beyond the others is lost there, as at a frame's edge.

    The method's settings are one :class:`TargetOptions` or :class:`SubsetOptions`
    (``options``), or the same fields as keywords here (they replace the fields of
    ``options``); a keyword of another method, set away from its default, is an error.

    Args:
        videos: one :class:`vgjax.io.Video` per camera (or one video).
        uv0: ``(C, P, 2)`` (or ``(P, 2)`` for one camera) pixels in frame ``start``, px, in
            the same order for every camera (the point IDs). NaN where a camera does not see
            a point: that camera's track of it stays NaN. Subset methods with one camera:
            ``None`` takes :func:`vgjax.tracking.select_points`' grid of well-textured
            points (1-D precision for ``direction="gradient"``).
        method: ``"targets"``, ``"lk"`` or ``"sof"``.
        options: the method's :class:`TargetOptions` / :class:`SubsetOptions` (default: their defaults).
        kind: targets: :attr:`TargetOptions.kind`.
        half_window: targets: :attr:`TargetOptions.half_window`, px.
        max_jump_px: targets: :attr:`TargetOptions.max_jump_px`, px.
        min_quality: targets: :attr:`TargetOptions.min_quality`.
        subset: subset methods: :attr:`SubsetOptions.subset`, px.
        direction: subset methods: :attr:`SubsetOptions.direction`.
        reference_frames: subset methods: :attr:`SubsetOptions.reference_frames`.
        warp: ``"lk"``: :attr:`SubsetOptions.warp`.
        search_px: ``"lk"``: :attr:`SubsetOptions.search_px`, px.
        interpolation: ``"lk"``: :attr:`SubsetOptions.interpolation`.
        max_iterations: ``"lk"``: :attr:`SubsetOptions.max_iterations`.
        rereference_px: ``"sof"``: :attr:`SubsetOptions.rereference_px`, px.
        min_correlation: lowest normalised cross-correlation (-1..1) that counts as found:
            targets' coarse step (default 0.5), subsets' final match (default 0.8).
        chunk: frames per vectorised call (memory: chunk × frame size; the target-less
            methods hold two chunks, the next read and filtered while one is tracked).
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
    opts = method_options(method, options, kind=kind, half_window=half_window, max_jump_px=max_jump_px,
                          min_quality=min_quality, subset=subset, direction=direction,
                          reference_frames=reference_frames, warp=warp, search_px=search_px,
                          interpolation=interpolation, max_iterations=max_iterations,
                          rereference_px=rereference_px, min_correlation=min_correlation)
    C = len(videos)
    direction = subsets.resolve_direction(method, opts.direction) if method != "targets" else None
    if uv0 is None:
        if method == "targets" or C != 1:
            raise InputError("uv0 is needed (the start pixels) except for one camera with method 'lk' or 'sof', "
                             "where a grid of well-textured points is chosen")
        uv0 = subsets.select_points(videos[0][start], subset=opts.subset,
                                    direction="gradient" if direction is not None else None,
                                    interpolation=opts.interpolation if method == "lk" else "bspline")
    uv0 = np.asarray(validation.array("uv0", uv0, last=2, allow_nan=True))
    if uv0.ndim == 2:
        uv0 = uv0[None]
    if uv0.ndim != 3 or uv0.shape[0] != C:
        raise InputError(f"uv0 must be (C, P, 2) with C = {C} cameras (or (P, 2) for one), got shape "
                         f"{tuple(uv0.shape)}")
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
    chunk = int(validation.positive("chunk", chunk, integer=True))
    if method == "targets":
        return targets.track_targets(videos, uv0, opts, chunk=chunk, start=start, stop=stop, progress=progress,
                                     checkpoint=checkpoint)
    if checkpoint is not None:
        raise InputError(f"checkpoint is for method 'targets'; method {method!r} does not resume (give none)")
    return _track_subsets(videos, uv0, method, opts, direction, chunk=chunk, start=start, stop=stop,
                          progress=progress)


def _track_subsets(videos, uv0, method: str, opts: SubsetOptions, direction, *, chunk, start, stop,
                   progress) -> Tracks:
    """:func:`track`'s subset methods: the checks that need the points and frames, then
    :func:`vgjax.tracking.subsets.track_subsets`."""
    C, P = uv0.shape[:2]
    if isinstance(direction, np.ndarray):
        if (direction.ndim > 1 and direction.shape[-2] != P) or (direction.ndim == 3 and len(direction) != C):
            raise InputError(f"direction must be None, 'gradient', a (2,) vector, or ({P}, 2) / ({C}, {P}, 2) per "
                             f"point (e.g. an earlier recording's Tracks.directions), got shape {direction.shape}")
        direction = np.broadcast_to(direction, (C, P, 2))
    if start + opts.reference_frames > stop:
        raise InputError(f"reference_frames = {opts.reference_frames} is more than the {stop - start} frames tracked")
    h, w = opts.subset
    for c, v in enumerate(videos):
        near = np.isfinite(uv0[c, :, 0]) & ~subsets.inside_frame(uv0[c], v.shape, (h, w))
        if np.any(near):
            raise InputError(f"uv0[{c}]: points {np.nonzero(near)[0].tolist()[:10]} are too near the border of the "
                             f"{v.shape[1]}x{v.shape[0]} frames for a {h}x{w} px subset")
    uv, quality, std, directions = subsets.track_subsets(
        videos, uv0, method=method, subset=(h, w), warp=opts.warp, direction=direction, search_px=opts.search_px,
        interpolation=opts.interpolation, min_correlation=opts.min_correlation, max_iterations=opts.max_iterations,
        reference_frames=opts.reference_frames, rereference_px=opts.rereference_px, chunk=chunk, start=start,
        stop=stop, progress=progress)
    times = videos[0].times[start:stop] - videos[0].times[start]
    return Tracks(uv=uv, quality=quality, times=times, fs=float(videos[0].fs), std=std, directions=directions)
