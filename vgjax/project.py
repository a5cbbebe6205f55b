"""From files to results: the steps behind ``vgjax track``, ``vgjax identify`` and ``vgjax run``.

A project file (TOML) names the inputs of every step; paths in it are relative to the
file. Every section and key is checked: an unknown one is an error (a typo must not
silently fall back to a default)::

    output = "results"                     # folder for everything written

    [calibration]                          # a cameras file ...
    cameras = "cameras.json"
    # ... or board images, one folder or glob pattern per camera:
    # images = ["calib/left/*.png", "calib/right/*.png"]
    # board = [9, 6]                       # inner corners (ChArUco: squares)
    # square_mm = 30.0
    # charuco = false
    # refine = "opencv"                    # chessboard corners' subpixel step, or "vgjax" (lower RMS on real boards)

    [tracking]
    videos = ["left.cih", "right.cih"]     # one per camera, synchronised
    # fs = 150.0                           # needed for image folders
    # points = "points.json"               # start pixels (C, P, 2); default: detected and matched
    # max_targets = 100
    # depth_range_mm = [1000.0, 2000.0]    # helps the epipolar matching
    # half_window = 5
    # method = "targets"                   # or "lk", "sof": target-less subsets (stripes, speckle, texture)
    # roi = [0, 0, 640, 40]                # x, y, width, height px: where subsets are chosen in camera 0
    # grid = 6                             # their grid step, px
    # subset = [11, 11]                    # subset size h, w px
    # direction = "gradient"               # the 1-D mode for stripes, or "2d" (default "auto": "sof" 1-D, "lk" 2-D)
    # ... and every other field of vgjax.tracking.TargetOptions (kind, max_jump_px, min_quality,
    # min_correlation) or SubsetOptions (reference_frames, warp, search_px, interpolation,
    # max_iterations, rereference_px) by the same name
    # chunk = 128
    # start = 0
    # stop = 9000

    [identification]
    # joint = true                         # refine after the two-stage fit
    # robust = "huber"                     # or "cauchy": for mis-tracked observations
    # fmax = 3.0                           # upper limit of the stabilization plot, Hz

    [fullfield]                            # vgjax run also writes full-field modes of the first video
    # roi = [0, 0, 640, 40]                # x, y, width, height px (default the whole frame)
    # wavelength_px = 8.0                  # and orientations, smoothing_px, min_snr, max_channels:
    # factor = 20.0                        # vgjax.fullfield.modes; the magnification of each mode's video
    # (with one video, no [calibration] and no [tracking] method, only the full-field modes are made)

    [design]                               # vgjax design: plan a test (no videos needed)
    # prediction = "fe_modes.npz"          # X0 (P, 3) mm, frequency (n,) Hz, damping (n,), shapes (n, P, 3) mm
    # fs = 150.0                           # frame rate, duration (s) and tracking noise (px) to plan for
    # duration = 60.0
    # noise_px = 0.1
    # criterion = "damping"                # or "damping-mean", "frequency", "d-optimal"
    # fixed = [0]                          # cameras that stay where [calibration] cameras puts them
    # steps = 60                           # BFGS steps per start
    # starts = 4
    # margin_px = 20.0                     # constraints: see vgjax.design.Constraints
    # min_depth_mm = 100.0
    # min_angle_deg = 10.0
    # distance_mm = [300.0, 10000.0]
    # min_separation_mm = 200.0
    # rates = [75.0, 150.0, 300.0]         # the rate / record-length table
    # durations = [30.0, 60.0, 120.0]
    # lenses = [1000.0, 1400.0, 2000.0]    # focal lengths (px) to choose from for the moving cameras

Outputs in ``output``: ``cameras.json`` (when calibrated here), ``tracks.npz``, then as
:func:`write_identification`; for ``vgjax design``, as :func:`plan_test`. While tracking, ``tracks.checkpoint.npz`` holds the state
after the last completed chunk: running the same project again resumes from there.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import sys
import time
import tomllib
from pathlib import Path

import numpy as np

from vgjax import validation
from vgjax.files import output_folder
from vgjax.errors import FileFormatError, InputError
from vgjax.excitation import EXCITATIONS
from vgjax.joint.ambient import RESPONSES

__all__ = ["load_project", "run_project", "track_videos", "tracking_options", "identify_tracks", "identify_tracked",
           "write_identification", "write_full_field", "load_points",
           "identify_signals", "plan_test"]

#: ``direction`` as the CLI and project files spell it -> :func:`vgjax.tracking.track`'s argument.
DIRECTIONS = {"auto": "auto", "gradient": "gradient", "2d": None}

_SCHEMA = {
    "": {"output": str, "calibration": dict, "tracking": dict, "identification": dict, "design": dict,
         "fullfield": dict},
    "calibration": {"cameras": str, "images": list, "board": list, "square_mm": float, "charuco": bool,
                    "marker_mm": float, "dictionary": str, "fix_aspect_ratio": bool, "refine": str},
    "tracking": {"videos": list, "fs": float, "points": str, "max_targets": int, "depth_range_mm": list,
                 "half_window": int, "chunk": int, "start": int, "stop": int, "kind": str, "method": str,
                 "roi": list, "grid": int, "subset": list, "direction": str, "max_jump_px": float,
                 "min_quality": float, "min_correlation": float, "reference_frames": int, "warp": str,
                 "search_px": int, "interpolation": str, "max_iterations": int, "rereference_px": float},
    "identification": {"joint": bool, "robust": str, "fmax": float, "excitation": str, "response": str},
    "fullfield": {"roi": list, "wavelength_px": float, "orientations": int, "smoothing_px": float, "min_snr": float,
                  "max_channels": int, "factor": float},
    "design": {"prediction": str, "fs": float, "duration": float, "noise_px": float, "criterion": str,
               "fixed": list, "steps": int, "starts": int, "margin_px": float, "min_depth_mm": float,
               "min_angle_deg": float, "distance_mm": list, "min_separation_mm": float, "rates": list,
               "durations": list, "lenses": list},
}


def _check_section(name: str, table: dict, source: str) -> None:
    schema = _SCHEMA[name]
    where = f"[{name}]" if name else "top level"
    for key, value in table.items():
        if key not in schema:
            raise InputError(f"{source}: unknown key {key!r} in {where}; expected one of {sorted(schema)}")
        want = schema[key]
        if isinstance(value, bool):  # TOML booleans are not numbers here
            ok = want is bool
        else:
            ok = isinstance(value, want) or (want is float and isinstance(value, int))
        if not ok:
            raise InputError(f"{source}: {where} {key} must be a {want.__name__}, got {type(value).__name__} {value!r}")


def load_project(path, *, batch: bool = False, design: bool = False) -> dict:
    """Read and check a project file; return its tables with paths made absolute.

    With ``batch=True`` (:func:`vgjax.batch.run`) the recordings bring the data: no
    ``[tracking] videos`` is needed, and ``[calibration]`` may be empty (signals) or name
    a cameras file. With ``design=True`` (``vgjax design``) the project plans a test:
    ``[calibration] cameras`` is the starting layout and ``[design] prediction`` the
    predicted modes; no videos.

    Raises:
        FileFormatError: the file is missing or not valid TOML.
        InputError: an unknown section or key, a value of the wrong type, or a missing
            required entry (the message names the key).
    """
    path = Path(path)
    try:
        config = tomllib.loads(path.read_text())
    except OSError as exc:
        raise FileFormatError(f"project file {os.fspath(path)!r} cannot be read: {exc.strerror or exc}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise FileFormatError(f"project file {os.fspath(path)!r} is not valid TOML: {exc}") from None
    source = os.fspath(path)
    _check_section("", config, source)
    for name in ("calibration", "tracking", "identification", "design"):
        _check_section(name, config.setdefault(name, {}), source)
    if "fullfield" in config:
        _check_section("fullfield", config["fullfield"], source)
    base = path.resolve().parent
    resolve = lambda p: os.fspath(base / p)  # noqa: E731
    config["output"] = resolve(config.get("output", "results"))
    cal, trk = config["calibration"], config["tracking"]
    if batch and "images" in cal:
        raise InputError(f"{source}: [calibration] images: a batch uses a cameras file (calibrate once with "
                         "vgjax calibrate); set cameras = FILE")
    one_view = len(trk.get("videos", [])) == 1
    one_view_subsets = trk.get("method", "targets") != "targets" and one_view
    fullfield_only = "fullfield" in config and one_view and not cal and trk.get("method", "targets") == "targets"
    if fullfield_only and batch:
        raise InputError(f"{source}: [fullfield] is for vgjax run (a campaign tracks and identifies)")
    if ("cameras" in cal) == ("images" in cal) and not ((batch or one_view_subsets or fullfield_only) and not cal):
        raise InputError(f"{source}: [calibration] needs either cameras (a cameras file) or images (board images)")
    if trk.get("method", "targets") not in ("targets", "lk", "sof"):
        raise InputError(f"{source}: [tracking] method must be 'targets', 'lk' or 'sof', got {trk['method']!r}")
    if "direction" in trk:
        if trk["direction"] not in DIRECTIONS:
            raise InputError(f"{source}: [tracking] direction must be one of {sorted(DIRECTIONS)}, got "
                             f"{trk['direction']!r}")
        trk["direction"] = DIRECTIONS[trk["direction"]]
    from vgjax.tracking import method_options

    try:  # the method's settings, checked here so that the message names the file
        method_options(trk.get("method", "targets"), explicit=True, **_method_settings(trk))
    except InputError as exc:
        raise InputError(f"{source}: [tracking] {exc}") from None
    if "cameras" in cal:
        cal["cameras"] = resolve(cal["cameras"])
    elif "images" in cal:
        cal["images"] = [resolve(p) for p in cal["images"]]
    if design:
        if "cameras" not in cal:
            raise InputError(f"{source}: [calibration] cameras must name the starting layout (a cameras file)")
        if "prediction" not in config["design"]:
            raise InputError(f"{source}: [design] prediction must name the predicted modes (.npz with X0, "
                             "frequency, damping, shapes)")
        config["design"]["prediction"] = resolve(config["design"]["prediction"])
    elif not batch and ("videos" not in trk or not trk["videos"]):
        raise InputError(f"{source}: [tracking] videos must list one video per camera")
    if "videos" in trk:
        trk["videos"] = [resolve(p) for p in trk["videos"]]
    if "points" in trk:
        trk["points"] = resolve(trk["points"])
    robust = config["identification"].get("robust")
    if robust not in (None, "huber", "cauchy"):
        raise InputError(f"{source}: [identification] robust must be 'huber' or 'cauchy', got {robust!r}")
    excitation = config["identification"].get("excitation", "auto")
    if excitation not in EXCITATIONS:
        raise InputError(f"{source}: [identification] excitation must be one of {list(EXCITATIONS)}, got "
                         f"{excitation!r}")
    response = config["identification"].get("response", "displacement")
    if response not in RESPONSES:
        raise InputError(f"{source}: [identification] response must be one of {list(RESPONSES)}, got {response!r}")
    return config


def load_points(path, n_cameras: int) -> np.ndarray:
    """Start pixels of the targets: ``.json`` (``{"uv": [[[u, v], ...], ...]}``, one list
    per camera, same target order) or ``.npy``; returns ``(C, P, 2)``, px."""
    path = Path(path)
    try:
        if path.suffix.lower() == ".npy":
            uv = np.load(path)
        else:
            doc = json.loads(path.read_text())
            uv = np.asarray(doc["uv"] if isinstance(doc, dict) else doc, dtype=float)
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise FileFormatError(f"points file {os.fspath(path)!r} cannot be read as (C, P, 2) pixels ({exc})") from None
    if uv.ndim == 2 and n_cameras == 1:
        uv = uv[None]
    if uv.ndim != 3 or uv.shape[0] != n_cameras or uv.shape[2] != 2:
        raise InputError(f"points file {os.fspath(path)!r}: expected (C, P, 2) pixels with C = {n_cameras} cameras, "
                         f"got shape {uv.shape}")
    return uv


class ProgressLine:
    """``label: done/total (pct, rate)``: rewritten in place on a terminal (every ~0.5 s),
    one line per 10 % otherwise (logs, notebooks)."""

    def __init__(self, label: str, stream=None):
        self.label, self.stream, self.t0, self.last = label, stream or sys.stderr, time.perf_counter(), 0.0
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.decile = -1

    def __call__(self, done: int, total: int) -> None:
        now = time.perf_counter()
        decile = int(10 * done / max(total, 1))
        if done < total and (now - self.last < 0.5 if self.tty else decile == self.decile):
            return
        self.last, self.decile = now, decile
        rate = done / max(now - self.t0, 1e-9)
        text = f"{self.label}: {done}/{total} frames ({100 * done / max(total, 1):.0f} %, {rate:.0f} frames/s)"
        if self.tty:
            print("\r" + text, end="\n" if done >= total else "", file=self.stream, flush=True)
        else:
            print(text, file=self.stream, flush=True)


@contextlib.contextmanager
def _step(echo, what: str):
    """``echo("WHAT ...")`` before a long step and ``echo("  done in T s; NOTES")`` after it
    (``echo`` None: quiet); the body appends its notes to the list it is given."""
    notes = []
    if echo is None:
        yield notes
        return
    echo(f"{what} ...")
    t0 = time.perf_counter()
    yield notes
    echo(f"  done in {time.perf_counter() - t0:.1f} s" + "".join(f"; {n}" for n in notes))


def track_videos(videos, *, cameras=None, points=None, fs=None, max_targets: int = 100, depth_range_mm=None,
                 chunk: int = 128, start: int = 0, stop=None, method: str = "targets", roi=None, grid=None,
                 options=None, progress: bool = True, checkpoint=None, echo=None, **settings):
    """Open the videos, find the start pixels (targets, or well-textured subsets), track them.

    Args:
        videos: one path per camera (any format of :func:`vgjax.io.open_video`).
        cameras: calibrated cameras (needed to match points between cameras).
        points: ``(C, P, 2)`` start pixels, or a points file (:func:`load_points`). By
            default, for ``method="targets"``, targets are detected in the first frame of
            every camera (:func:`vgjax.tracking.detect_targets`) and matched
            (:func:`vgjax.tracking.match_targets`); for ``"lk"``/``"sof"``, a grid of
            well-textured points is chosen in camera 0 (:func:`vgjax.tracking.select_points`
            with ``roi``, ``grid``, ``subset``) and, with several cameras, found in the others
            along epipolar curves (:func:`vgjax.tracking.match_subsets`).
        method: as :func:`vgjax.tracking.track`.
        options: the method's :class:`vgjax.tracking.TargetOptions` / :class:`~vgjax.tracking.SubsetOptions`.
        **settings: their fields by name (``half_window``, ``kind``, ``subset``, ``direction``,
            ``warp``, ...), replacing those of ``options`` (:func:`vgjax.tracking.method_options`).
        roi: ``(x, y, width, height)`` px of camera 0 where points are chosen (subset methods).
        grid: the points' grid step, px (subset methods; default half the subset).
        fs: frame rate for image folders, Hz. Others: as :func:`vgjax.tracking.track`.
        progress: print a progress line to stderr.
        checkpoint: resume file of :func:`vgjax.tracking.track` (an interrupted run given the
            same inputs and checkpoint continues from its last completed chunk).
        echo: called with one line per video (its frames, size and frame rate, and where the
            rate comes from: :attr:`vgjax.io.Video.rate_source`) before tracking; None: quiet.

    Returns:
        ``(tracks, inputs)``: :class:`vgjax.tracking.Tracks` and the input files' :func:`vgjax.results.file_info`.
    """
    from vgjax import io, tracking
    from vgjax.results import file_info

    opts = tracking.method_options(method, options, **settings)
    paths = [os.fspath(v) for v in videos]
    unrated = [p for p in paths if fs is None and io.is_image_sequence(p)]
    if unrated:
        raise InputError(f"{unrated[0]}: an image sequence carries no frame rate: give it (vgjax track --fs HZ, "
                         "or fs = HZ in the project's [tracking] section)")
    opened = [io.open_video(p, fs=fs) for p in paths]
    if echo is not None:  # the rate decides every frequency: say where it comes from before the long part
        for c, v in enumerate(opened):
            hint = "" if fs is not None else " (--fs overrides it" + (
                ": a container often states a playback rate, not the camera's)" if "container" in v.rate_source
                else ")")
            echo(f"camera {c}: {v.path}: {len(v)} frames of {v.shape[1]}x{v.shape[0]} px at {v.fs:g} fps "
                 f"{v.rate_source}{hint}")
    if cameras is not None and len(cameras) != len(opened):
        raise InputError(f"{len(opened)} videos but {len(cameras)} cameras: give one video per camera")
    if cameras is not None:
        for c, (cam, video) in enumerate(zip(cameras, opened)):
            if cam.image_size != (0, 0) and tuple(cam.image_size) != (video.shape[1], video.shape[0]):
                raise InputError(f"camera {c} was calibrated for {cam.image_size[0]}x{cam.image_size[1]} px images "
                                 f"but {video.path} has {video.shape[1]}x{video.shape[0]} px frames: wrong cameras file?")
    max_targets = validation.positive("max_targets", max_targets, integer=True)
    n_frames = min(len(v) for v in opened)
    if not 0 <= int(start) < n_frames:
        raise InputError(f"start must be a frame index in [0, {n_frames}) (the videos hold {n_frames} frames), "
                         f"got {start}")
    subset_method = method in ("lk", "sof")
    if points is None and not subset_method and opts.kind != "corner":
        raise InputError(f"targets of kind {opts.kind!r} are not detected automatically (only corner targets are): "
                         "give their start pixels (--points / points =)")
    if points is None and subset_method:
        from vgjax.tracking import subsets

        one_d = subsets.resolve_direction(method, opts.direction) is not None
        first = [v[start] for v in opened]
        pts = tracking.select_points(first[0], roi=roi, grid=grid, subset=opts.subset,
                                     direction="gradient" if one_d else None,
                                     interpolation=opts.interpolation if method == "lk" else "bspline")  # the tracker's
        if len(opened) == 1:
            uv0 = pts[None]
        elif cameras is None:
            raise InputError("matching subsets between cameras needs the calibrated cameras (--cameras), or give "
                             "the start pixels (--points)")
        else:
            h, w = opts.subset
            uv0 = tracking.match_subsets(cameras, first, pts, subset=(max(h, 21), max(w, 21)),
                                         depth_range_mm=depth_range_mm)
            uv0 = uv0[:, np.isfinite(uv0[1:, :, 0]).any(axis=0)]  # seen by camera 0 and at least one other
            if uv0.shape[1] == 0:
                raise InputError(f"no subset of camera 0 was found in the other cameras' frame {start} (ZNCC along "
                                 "the epipolar curves below 0.8): check the cameras file and the frames' sync")
    elif points is None:
        detections = [tracking.detect_targets(v[start], max_targets=max_targets, half_window=opts.half_window)
                      for v in opened]
        if len(opened) == 1:
            uv0 = detections[0][None]
        elif cameras is None:
            raise InputError("matching detected targets between cameras needs the calibrated cameras "
                             "(--cameras), or give the start pixels (--points)")
        else:
            uv0 = tracking.match_targets(cameras, detections, depth_range_mm=depth_range_mm)
        if uv0.shape[1] == 0:
            raise InputError(f"no targets found in frame {start} of {paths[0]} (or none matched between cameras)")
    elif isinstance(points, (str, os.PathLike)):
        uv0 = load_points(points, len(opened))
    else:
        uv0 = np.asarray(points, dtype=float)
    tracks = tracking.track(opened, uv0, method=method, options=opts, chunk=chunk, start=start, stop=stop,
                            progress=ProgressLine("tracking") if progress else None, checkpoint=checkpoint)
    inputs = {f"video_{c}": file_info(p) for c, p in enumerate(paths) if Path(p).is_file()}
    return tracks, inputs


def _method_settings(tracking: dict) -> dict:
    """The ``[tracking]`` keys that are fields of the methods' options."""
    from vgjax.tracking import SubsetOptions, TargetOptions

    fields = {f.name for cls in (TargetOptions, SubsetOptions) for f in dataclasses.fields(cls)}
    return {k: v for k, v in tracking.items() if k in fields}


def tracking_options(tracking: dict) -> dict:
    """A project's ``[tracking]`` keys as :func:`track_videos` keyword arguments (less ``videos``, ``points``)."""
    return {k: tracking[k] for k in ("fs", "max_targets", "depth_range_mm", "chunk", "start", "stop", "method",
                                     "roi", "grid") if k in tracking} | _method_settings(tracking)


def identify_tracked(tracks, cameras, *, joint: bool = True, robust=None, settings=None, inputs=None,
                     excitation: str = "auto", echo=None):
    """:func:`identify_tracks`, or for one camera without calibrated cameras (``cameras``
    None) :func:`identify_signals` on its image-plane displacements
    (:meth:`vgjax.tracking.Tracks.channels`, px)."""
    if cameras is None:
        if tracks.uv.shape[0] != 1:
            raise InputError(f"tracks of {tracks.uv.shape[0]} cameras need the calibrated cameras")
        y, names = tracks.channels()
        return identify_signals(y, tracks.fs, names=names, joint=joint, robust=robust, settings=settings,
                                inputs=inputs, excitation=excitation, echo=echo)
    return identify_tracks(tracks, cameras, joint=joint, robust=robust, settings=settings, inputs=inputs,
                           excitation=excitation, echo=echo)


def identify_tracks(tracks, cameras, *, joint: bool = True, robust=None, settings=None, inputs=None,
                    excitation: str = "auto", echo=None):
    """Two-stage identification of tracked pixels, then (by default) the joint fit.

    Args:
        tracks: :class:`vgjax.tracking.Tracks` (or anything with ``uv``, ``fs``, ``times``).
            Frames missing from the time stamps (dropped by the camera) are put back as
            NaN observations at their true times (:meth:`~vgjax.tracking.Tracks.regularized`),
            with a warning; both fits then see the right time axis. Target-less tracks of
            several cameras weigh each observation by ``tracks.std`` (with
            ``tracks.directions``: the 1-D mode measures one component per camera).
        cameras: the calibrated cameras, one per camera of ``tracks.uv``.
        joint: refine by the joint fit (:func:`vgjax.refine`, with loss ``robust``: free decays).
        excitation: ``"auto"`` (default: decided from the triangulated motion), ``"free"``
            or ``"ambient"``, for both the two-stage start and the joint fit.
        settings: recorded in the results (:class:`vgjax.Results`).
        inputs: the input files' descriptions, recorded in the results.
        echo: called with a line before and after each step (two-stage, joint fit); None: quiet.

    Returns:
        ``(two_stage, joint, diagram)``: :class:`vgjax.Results` (``joint`` None when not
        asked) and the stabilization diagram.
    """
    import warnings

    import vgjax
    from vgjax.results import Results

    settings = dict(settings or {})
    dropped = tracks.dropped_frames if hasattr(tracks, "dropped_frames") else []
    if len(dropped):
        warnings.warn(f"{len(dropped)} frames are missing from the recording (time stamps; first at "
                      f"{dropped[0] / tracks.fs:.4f} s); they count as missing observations at their true times",
                      stacklevel=2)
        tracks = tracks.regularized()
        settings["dropped_frames"] = np.asarray(dropped).tolist()
    # per-observation uncertainties of target-less tracks (the 1-D mode: one component per camera)
    weights = {}
    if getattr(tracks, "std", None) is not None and tracks.uv.shape[0] >= 2:
        weights = dict(uv_std=tracks.std, directions=getattr(tracks, "directions", None))
    C, T, P, _ = np.shape(tracks.uv)
    with _step(echo, f"two-stage identification (triangulation, ERA or SSI-cov) of {P} targets in {C} cameras, "
                     f"{T} frames") as notes:
        modes, X, diagram = vgjax.two_stage(cameras, tracks.uv, tracks.fs, return_diagram=True, excitation=excitation,
                                            **weights)
        notes.append(f"{modes.n_modes} modes, {diagram.excitation} excitation")
    settings.update(diagram.settings())
    if modes.n_modes == 0:
        raise InputError(f"two-stage identification found no modes in {tracks.uv.shape[1]} frames of "
                         f"{tracks.uv.shape[2]} targets: no pole is stable in the stabilization diagram (a longer or "
                         "less noisy record, or targets on the moving structure, is needed)")
    two = Results.from_two_stage(cameras, tracks.uv, tracks.fs, modes, X, times=tracks.times, settings=settings,
                                 inputs=inputs, excitation=diagram.excitation)
    if not joint:
        return two, None, diagram
    ambient = diagram.excitation == "ambient"
    robust = None if ambient else robust
    fit_weights = {} if ambient else weights  # the ambient (spectral) fit weighs each camera by its noise level
    with _step(echo, f"joint fit of the cameras and {modes.n_modes} modes against the pixels") as notes:
        fit = vgjax.refine(cameras, tracks.uv, tracks.fs, modes, robust=robust, excitation=diagram.excitation,
                           **fit_weights)
        notes.append(f"{int(fit.n_steps)} steps, rms {float(fit.rms_px):.4g} px")
    X_fit = np.asarray(vgjax.triangulate(fit.cameras, tracks.uv, refine_steps=2, **weights)) if weights else None
    res = Results.from_fit(fit, tracks.uv, tracks.fs, X=X_fit, times=tracks.times,
                           settings={**settings, "robust": robust}, inputs=inputs)
    return two, res, diagram


def identify_signals(y, fs: float, *, names=None, joint: bool = True, robust=None, settings=None, inputs=None,
                     excitation: str = "auto", response: str = "displacement", echo=None):
    """:func:`vgjax.identify` on channels ``y (T, M)``, then (by default) the
    maximum-likelihood refinement :func:`vgjax.refine_signals`, for the excitation
    ``identify`` decided (``excitation="auto"``) or was given.

    Missing samples (NaN) are interpolated for the identification only (Inf is an
    :class:`~vgjax.errors.InputError`; a channel with less than half its samples is left out
    of it); the ML fit uses the samples as they are (the ambient fit interpolates them).
    ``robust`` applies to free decays (an ambient fit's standard errors are robust already;
    it is then ignored, and the settings say so).

    Args:
        y: ``(T, M)`` samples (any unit; NaN: missing). fs: sampling rate, Hz.
        names: the channels' names.
        joint: run the ML fit. robust: its loss (free decays).
        settings: recorded in the results (:class:`vgjax.Results`).
        inputs: the input files' descriptions, recorded in the results.
        excitation: ``"auto"`` (default), ``"free"`` or ``"ambient"`` (:func:`vgjax.identify`).
        response: what ambient channels measure (:func:`vgjax.refine_signals`).
        echo: called with a line before and after each step (identification, the ML fit); None: quiet.

    Returns:
        ``(start, joint, diagram)``: :class:`vgjax.Results` (``observation="signals"``;
        ``start`` of method ``"era"`` or ``"ssi-cov"``; ``joint`` None when not asked) and
        the stabilization diagram.
    """
    import vgjax
    from vgjax.pipeline import fill_gaps
    from vgjax.results import Results

    settings = dict(settings or {})
    if names is not None:
        settings["channels"] = list(names)
    y = np.asarray(validation.array("y", y, min_ndim=1, allow_nan=True)).reshape(len(y), -1)  # Inf: an error, not a gap
    filled, kept = fill_gaps(y[:, :, None], max_gap=len(y))
    if not kept.any():
        raise InputError("signals: every channel misses more than half its samples")
    what = {"free": "ERA", "ambient": "SSI-cov"}.get(excitation, "ERA or SSI-cov (as the excitation decides)")
    with _step(echo, f"{what} on {int(kept.sum())} channels of {len(y)} samples") as notes:
        modes, diagram = vgjax.identify(filled[:, kept, 0], fs, excitation=excitation, return_diagram=True)
        notes.append(f"{modes.n_modes} modes by {diagram.method.upper()}, {diagram.excitation} excitation")
    if not kept.all():  # shapes on the kept channels; refine_signals solves every channel's
        shapes = np.full((modes.n_modes, y.shape[1]), np.nan + 0j)
        shapes[:, kept] = np.asarray(modes.shapes)
        modes = vgjax.Modes(frequency=modes.frequency, damping=modes.damping, shapes=shapes, emac=modes.emac,
                            mpc=modes.mpc)
        settings["channels_left_out_of_identification"] = np.nonzero(~kept)[0].tolist()
    settings.update(diagram.settings())
    if modes.n_modes == 0:
        raise InputError(f"{diagram.method.upper()} found no modes in {y.shape[0]} samples of "
                         f"{int(np.prod(y.shape[1:]))} channels: no pole is stable in the stabilization diagram "
                         "(a longer or less noisy record is needed)")
    offset = np.nanmean(y, axis=0)
    start = Results(method="ssi-cov" if diagram.method == "ssi-cov" else "era", modes=modes, fs=float(fs), X0=offset,
                    X=np.asarray(y, float), times=np.arange(len(y)) / fs, settings=settings,
                    inputs=dict(inputs or {}), observation="signals", units="data", excitation=diagram.excitation)
    if not joint:
        return start, None, diagram
    ambient = diagram.excitation == "ambient"
    with _step(echo, f"maximum-likelihood fit of {modes.n_modes} modes to {y.shape[1]} channels") as notes:
        fit = vgjax.refine_signals(y, fs, modes, robust=None if ambient else robust, excitation=diagram.excitation,
                                   response=response)
        notes.append(f"{int(fit.n_steps)} steps")
    res = Results.from_fit(fit, y, fs, settings={**settings, "robust": None if ambient else robust,
                                                 "response": response}, inputs=inputs)
    return start, res, diagram


def write_identification(out, two, joint, diagram, *, fmax=None) -> list[Path]:
    """Write ``two_stage.*`` and ``joint.*`` (``.json``, ``.npz``, ``.csv``), ``modes.uff``,
    ``mode_shapes.png``, ``mode_1.gif`` ... and ``auto_mac.png`` (all of the joint result,
    else of the two-stage one), ``stabilization.png`` and, with a joint fit,
    ``mac_two_stage_vs_joint.png``. For signals (``two.observation == "signals"``, from
    :func:`identify_signals`): ``era.*`` (``ssi_cov.*`` for an ambient record) and
    ``joint.*``, ``stabilization.png``, ``auto_mac.png`` and ``mac_era_vs_joint.png``
    (``mac_ssi_cov_vs_joint.png``; no 3D shapes: no UFF, shape plots or animations).
    Returns the paths written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from vgjax import plot

    out = Path(out)
    signals = two.observation == "signals"
    first = two.method.replace("-", "_") if signals else "two_stage"
    results = {first: two} if joint is None else {first: two, "joint": joint}
    paths = []
    for name, res in results.items():
        paths += [*res.save(out / f"{name}.json"), res.save_csv(out / f"{name}.csv")]
    best = joint if joint is not None else two
    if not signals:
        paths.append(best.save_uff(out / "modes.uff"))
    Y = np.nan_to_num(two.displacement)
    plot.stabilization_diagram(diagram, modes=two.modes, y=Y, fmax=fmax, units="data units" if signals else "mm",
                               path=out / "stabilization.png")
    paths.append(out / "stabilization.png")
    if best.n_modes:
        plot.mac_matrix(best.modes, path=out / "auto_mac.png", labels=(best.method, best.method))
        paths.append(out / "auto_mac.png")
        if not signals:
            plot.mode_shapes(best.X0, best.modes, path=out / "mode_shapes.png")
            paths.append(out / "mode_shapes.png")
            for j in range(best.n_modes):
                paths.append(plot.mode_animation(best.X0, best.modes, j, out / f"mode_{j + 1}.gif"))
    if joint is not None and joint.n_modes:
        name = f"mac_{first}_vs_joint.png"
        plot.mac_matrix(two.modes, joint.modes, labels=(two.method, "joint"), path=out / name)
        paths.append(out / name)
    plt.close("all")
    return paths


def run_project(path, *, progress: bool = True, echo=print) -> dict:
    """Run a project file: calibrate (or read the cameras), track, identify, write.

    Returns a dict with ``cameras``, ``tracks``, ``two_stage``, ``joint`` and ``files``.
    """
    import vgjax
    from vgjax import calibrate
    from vgjax.results import file_info

    config = load_project(path)
    out = output_folder(config["output"], "output")
    cal, trk, ide = config["calibration"], config["tracking"], config["identification"]
    files = []
    inputs = {"project": file_info(path)}
    if "cameras" in cal:
        cameras = vgjax.load_cameras(cal["cameras"])
        inputs["cameras"] = file_info(cal["cameras"])
        echo(f"cameras: {len(cameras)} from {cal['cameras']}")
    elif not cal:  # one view, target-less: the image-plane displacements are identified as signals
        cameras = None
    else:
        board = tuple(cal.get("board", (9, 6)))
        square = float(cal.get("square_mm", 30.0))
        if cal.get("charuco", False):
            result = calibrate.charuco(cal["images"], board=board, square=square,
                                       marker=float(cal.get("marker_mm", 0.75 * square)),
                                       dictionary=cal.get("dictionary", "DICT_4X4_50"),
                                       fix_aspect_ratio=cal.get("fix_aspect_ratio", False))
        else:
            result = calibrate.chessboard(cal["images"], board=board, square=square,
                                          fix_aspect_ratio=cal.get("fix_aspect_ratio", False),
                                          refine=cal.get("refine", "opencv"))
        echo(result.summary())
        cameras = result.cameras
        result.save(out / "cameras.json")
        files.append(out / "cameras.json")
    subset_method = trk.get("method", "targets") != "targets"
    if cameras is None and not subset_method:  # [fullfield] alone (load_project allowed it)
        files += write_full_field(trk["videos"][0], out / "fullfield", fs=trk.get("fs"),
                                  excitation=ide.get("excitation", "auto"), echo=echo if progress else None,
                                  **config["fullfield"])
        return {"cameras": None, "tracks": None, "two_stage": None, "joint": None, "files": files}
    tracks, video_inputs = track_videos(trk["videos"], cameras=cameras, points=trk.get("points"), progress=progress,
                                        checkpoint=None if subset_method else out / "tracks.checkpoint.npz",
                                        echo=echo, **tracking_options(trk))
    inputs.update(video_inputs)
    tracks.save(out / "tracks.npz")
    files.append(out / "tracks.npz")
    echo(f"tracks: {tracks.summary()}")
    settings = {"project": os.fspath(path), "tracking": {k: v for k, v in trk.items() if k != "videos"}}
    two, joint, diagram = identify_tracked(tracks, cameras, joint=ide.get("joint", True), robust=ide.get("robust"),
                                           settings=settings, inputs=inputs, excitation=ide.get("excitation", "auto"),
                                           echo=echo if progress else None)
    check = diagram.excitation_check
    echo(check.describe() if check is not None else f"excitation: {diagram.excitation} (as given)")
    echo(str(joint if joint is not None else two))
    files += write_identification(out, two, joint, diagram, fmax=ide.get("fmax"))
    if "fullfield" in config:
        files += write_full_field(trk["videos"][0], out / "fullfield", fs=trk.get("fs"),
                                  excitation=ide.get("excitation", "auto"), echo=echo if progress else None,
                                  **config["fullfield"])
    return {"cameras": cameras, "tracks": tracks, "two_stage": two, "joint": joint, "files": files}


def write_full_field(video, out, *, fs=None, roi=None, excitation: str = "auto", wavelength_px: float = 8.0,
                     orientations: int = 4, smoothing_px=None, min_snr: float = 10.0, max_channels: int = 400,
                     factor: float = 20.0, echo=print) -> list[Path]:
    """``vgjax fullfield`` and a project's ``[fullfield]``: :func:`vgjax.fullfield.modes` of
    one video, written to ``out``: ``modes.json``/``.npz``/``.csv``, and per mode
    ``mode_K_shape.png`` and ``mode_K_magnified.mp4`` (``factor`` times the mode's motion).

    Args:
        video: the video's path (a :func:`vgjax.io.open_video` source).
        out: the output folder (made if missing).
        fs: frame rate, Hz (needed for image folders; overrides a file's rate).
        roi: ``(x, y, w, h)`` px. excitation: ``"auto"``, ``"free"`` or ``"ambient"``.
        wavelength_px: the phase filters' wavelength, px.
        orientations: the filters' directions over 180°.
        smoothing_px: the amplitude-weighted smoothing, px (default a quarter wavelength).
        min_snr: lowest filter amplitude over its noise for a measured pixel.
        max_channels: pixels identified as channels.
        factor: the magnification (> 1).
        echo: called with each progress line; None: quiet.

    Returns:
        The paths written.
    """
    from vgjax import fullfield
    from vgjax.io import open_video

    factor = float(factor)
    if not factor > 1:
        raise InputError(f"factor must be > 1 (the magnification), got {factor:g}")
    say = echo or (lambda line: None)
    video = open_video(video, fs=fs)  # before the output folder: a bad video leaves nothing behind
    out = output_folder(out, "output")
    say(f"{video.path}: {len(video)} frames of {video.shape[1]}x{video.shape[0]} px at {video.fs:g} fps "
        f"({video.rate_source})")
    result = fullfield.modes(video, roi=roi, excitation=excitation, wavelength_px=wavelength_px,
                             orientations=orientations, smoothing_px=smoothing_px, min_snr=min_snr,
                             max_channels=max_channels, echo=None if echo is None else (lambda line: say(line + " ...")))
    say(str(result))
    files = [*result.save(out / "modes.json"), result.save_csv(out / "modes.csv")]
    for k in range(1, result.n_modes + 1):
        say(f"mode {k}: shape image and magnified video (x{factor:g}) ...")
        files.append(fullfield.mode_shape_image(result, k, out / f"mode_{k}_shape.png"))
        files.append(fullfield.magnify(video, result, k, factor, out / f"mode_{k}_magnified.mp4"))
    return files


def plan_test(path, *, echo=print) -> dict:
    """``vgjax design project.toml``: optimise the camera layout for the predicted modes
    (:func:`vgjax.design.optimize_cameras`) and tabulate frame rate and record length
    (:func:`vgjax.design.choose_rate_and_duration`); writes ``cameras_planned.json``,
    ``design.json``, ``design.png`` and ``rate_duration.png`` into the output folder.

    The prediction file (``.npz``) holds ``X0 (P, 3)`` mm, ``frequency (n,)`` Hz,
    ``damping (n,)`` and ``shapes (n, P, 3)`` complex amplitudes, mm (a finite-element
    model's modes scaled to the expected free decay).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    import vgjax
    from vgjax import design, plot
    from vgjax.files import atomic_write_text

    config = load_project(path, design=True)
    out = output_folder(config["output"], "output")
    d = config["design"]
    try:
        with np.load(d["prediction"]) as z:
            X0, modes = z["X0"], {k: z[k] for k in ("frequency", "damping", "shapes")}
    except (OSError, KeyError, ValueError) as exc:
        raise FileFormatError(f"prediction file {d['prediction']!r}: expected an .npz with X0, frequency, damping, "
                              f"shapes ({type(exc).__name__}: {exc})") from None
    cameras = vgjax.load_cameras(config["calibration"]["cameras"])
    defaults = design.Constraints()
    constraints = design.Constraints(
        margin_px=d.get("margin_px", defaults.margin_px), min_depth_mm=d.get("min_depth_mm", defaults.min_depth_mm),
        min_angle_deg=d.get("min_angle_deg", defaults.min_angle_deg),
        distance_mm=tuple(d.get("distance_mm", defaults.distance_mm)),
        min_separation_mm=d.get("min_separation_mm", defaults.min_separation_mm))
    fs, duration, noise = d.get("fs", 150.0), d.get("duration", 60.0), d.get("noise_px", 0.1)
    echo(f"planning {len(cameras)} cameras for {len(modes['frequency'])} modes at {fs:g} fps, {duration:g} s, "
         f"{noise:g} px")
    indent = lambda line: echo(f"  {line}")  # noqa: E731
    with _step(echo, f"optimising the layout: {d.get('starts', 4)} starts of up to {d.get('steps', 60)} BFGS steps "
                     "(the first compiles the bound's gradient)"):
        plan = design.optimize_cameras(cameras, X0, modes, fs, duration, noise, criterion=d.get("criterion", "damping"),
                                       fixed=d.get("fixed", ()), constraints=constraints, steps=d.get("steps", 60),
                                       starts=d.get("starts", 4), lenses=d.get("lenses"), progress=indent)
    with _step(echo, "the bound over frame rates and record lengths"):
        table = design.choose_rate_and_duration(plan.cameras, X0, modes, noise,
                                                rates=d.get("rates", (fs / 2, fs, 2 * fs)),
                                                durations=d.get("durations", (duration / 2, duration, 2 * duration)),
                                                progress=indent)
    files = [out / "cameras_planned.json", out / "design.json", out / "design.png", out / "rate_duration.png"]
    vgjax.save_cameras(files[0], plan.cameras)
    summary = {"criterion": plan.criterion, "value_before": plan.value_before, "value_after": plan.value_after,
               "damping_bound_before": plan.bound_before["damping"].tolist(),
               "damping_bound_after": plan.bound_after["damping"].tolist(), "gain": plan.gain.tolist(),
               "constraint_penalties": plan.active, "starts": plan.starts, "lens_px": plan.lens_px,
               "criterion_by_lens": None if plan.by_lens is None else {str(k): v for k, v in plan.by_lens.items()},
               "rate_duration": {k: np.asarray(v).tolist() for k, v in table.items()},
               "assumes": "white Gaussian pixel noise of noise_px at every target; the predicted modes; the "
                          "cameras' intrinsics as given"}
    atomic_write_text(files[1], json.dumps(summary, indent=2) + "\n")
    plot.design(plan, X0, path=files[2])
    plot.rate_duration(table, path=files[3])
    plt.close("all")
    for k, g in enumerate(plan.gain):
        echo(f"mode {k + 1}: damping bound {100 * plan.bound_before['damping'][k]:.4f} -> "
             f"{100 * plan.bound_after['damping'][k]:.4f} % points ({g:.2f}x)")
    return {"design": plan, "table": table, "files": files}
