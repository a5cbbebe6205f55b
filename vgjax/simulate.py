"""Synthetic experiments with known truth, and the seed paper's antenna preset.

:func:`experiment` moves targets by the modal model (:mod:`vgjax.joint.motion`), projects them
into every camera (:meth:`vgjax.Camera.project`) and adds Gaussian pixel noise.
:func:`antenna` reproduces the test of Xu, Wang, Gao & Zhang (2014): a 750 mm reflector
rim with 18 targets filmed by two cameras about 1.5 m away at 150 fps, with the modes of
their Table 1. Rendered frames of experiments, boards and textured surfaces are made in
:mod:`vgjax.simulate_images`, structures with known modes in
:mod:`vgjax.simulate_structural`; both are re-exported here.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import jax.numpy as jnp
import numpy as np

from vgjax import validation
from vgjax.camera import Camera, look_at
from vgjax.eigensystem import Modes, modal_arrays
from vgjax.errors import InputError
from vgjax.joint.motion import modal_response, motion
from vgjax.simulate_images import (RenderedVideo, SurfaceVideo, render, render_board, render_corners,
                                    render_corners_optical, render_dots, render_surface)
from vgjax.simulate_structural import (Structure, StructuralRecord, ambient_response, free_response,
                                       modal_ambient_motion, shear_frame)

__all__ = ["Truth", "Experiment", "experiment", "ambient_experiment", "antenna", "Structure", "StructuralRecord",
           "shear_frame", "ambient_response", "free_response", "modal_ambient_motion", "look_at", "render_corners",
           "render_corners_optical", "render_dots", "render", "render_board", "board_poses", "calibrated_cameras",
           "mistracks", "RenderedVideo", "SurfaceVideo", "render_surface", "PAPER_TABLE1", "PAPER_N1", "PAPER_N2"]

#: The seed paper's Table 1 (ERA on the measured antenna): frequency Hz, damping ratio.
PAPER_TABLE1 = {"frequency": np.array([0.21, 1.07, 1.26, 2.21, 2.39]),
                "damping": np.array([0.03, 0.14, 0.06, 0.38, 0.26]) / 100.0}
#: The paper's calibrated intrinsic matrices (left and right camera), pixels.
PAPER_N1 = np.array([[690.73, 0.0, 320.03], [0.0, 687.38, 240.23], [0.0, 0.0, 1.0]])
PAPER_N2 = np.array([[702.03, 0.0, 238.42], [0.0, 689.14, 251.33], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class Truth:
    """What the simulator used. Lengths mm, times s.

    Attributes:
        X0: ``(P, 3)`` rest positions.
        frequency: ``(n,)`` Hz.
        damping: ``(n,)`` ratio.
        shapes: ``(n, P, 3)`` complex modal amplitudes.
        time: ``(T,)`` sample times.
        displacement: ``(T, P, 3)`` displacement from ``X0``.
        time_offsets: ``(C,)`` s, each camera's sampling delay (0 for synchronised cameras).
    """

    X0: np.ndarray
    frequency: np.ndarray
    damping: np.ndarray
    shapes: np.ndarray
    time: np.ndarray
    displacement: np.ndarray
    time_offsets: np.ndarray

    @property
    def modes(self) -> Modes:
        n = self.frequency.size
        return Modes(frequency=jnp.asarray(self.frequency), damping=jnp.asarray(self.damping),
                     shapes=jnp.asarray(self.shapes), emac=jnp.ones(n), mpc=jnp.ones(n))


@dataclass(frozen=True)
class Experiment:
    """A simulated recording: cameras, observed pixels ``uv (C, T, P, 2)`` (NaN = missing), ``fs`` Hz, truth."""

    cameras: list
    uv: np.ndarray
    fs: float
    truth: Truth
    noise_px: float


def mistracks(uv, rng, fraction: float = 0.01, size_px=(5.0, 50.0)):
    """Mis-tracked observations: a random ``fraction`` of the (camera, frame, target)
    observations moved by ``size_px[0]..size_px[1]`` px (uniform) in a random direction.

    Args:
        uv: ``(C, T, P, 2)`` tracks, px (not modified).
        rng: a ``numpy.random.Generator`` or an integer seed.
        fraction: share of the observations hit.
        size_px: ``(smallest, largest)`` displacement, px.

    Returns:
        ``(uv_out, hit)``: the displaced copy and the ``(C, T, P)`` mask of what moved.
    """
    rng = np.random.default_rng(rng)
    uv = np.array(uv, dtype=np.float64)
    hit = rng.random(uv.shape[:3]) < fraction
    angle, size = rng.uniform(0, 2 * np.pi, hit.sum()), rng.uniform(size_px[0], size_px[1], hit.sum())
    uv[hit] += np.c_[np.cos(angle), np.sin(angle)] * size[:, None]
    return uv, hit


def _occlusion_mask(occlusions, C: int, T: int, P: int, fs: float) -> np.ndarray:
    """``(C, T, P)`` boolean mask of the samples hidden by ``occlusions``."""
    hidden = np.zeros((C, T, P), bool)
    t = np.arange(T) / fs
    for i, occ in enumerate(occlusions):
        try:
            camera, targets, t_start, t_end = occ
            targets = np.atleast_1d(np.asarray(targets, int))
            t_start, t_end = float(t_start), float(t_end)
        except (TypeError, ValueError):
            raise InputError(f"occlusions[{i}] must be (camera, targets, t_start_s, t_end_s), got {occ!r}") from None
        if not 0 <= int(camera) < C or targets.size == 0 or targets.min() < 0 or targets.max() >= P:
            raise InputError(f"occlusions[{i}]: camera must be in [0, {C}) and targets in [0, {P}), got {occ!r}")
        if not t_end > t_start:
            raise InputError(f"occlusions[{i}]: t_end_s must be after t_start_s, got {occ!r}")
        hidden[int(camera), (t >= t_start) & (t < t_end), targets[:, None]] = True
    return hidden


def _experiment_args(cameras, X0, modes, fs, duration, noise_px):
    """The validated ``(cameras, X0, (f, z, s), fs, duration, noise_px)`` of an experiment."""
    X0 = validation.array("X0", X0, ndim=2, last=3)
    return (validation.cameras("cameras", cameras), X0, modal_arrays(modes, X0.shape[0]), validation.positive("fs", fs),
            validation.positive("duration", duration), validation.nonnegative("noise_px", noise_px))


def experiment(cameras, X0, modes, fs: float, duration: float, noise_px: float, missing: float = 0.0,
               seed: int = 0, *, time_offsets=None, occlusions=()) -> Experiment:
    """Simulate a free-decay recording by synchronised cameras.

    Args:
        cameras: ``C`` :class:`vgjax.Camera`.
        X0: ``(P, 3)`` rest positions of the targets, mm.
        modes: a :class:`vgjax.Modes` or a mapping with ``frequency`` (Hz), ``damping``
            (ratio) and ``shapes`` ``(n, P, 3)``: each mode's (complex) displacement
            amplitude in mm, ``X(t) = X0 + sum_r Re(shapes_r exp(lambda_r t))``.
        fs: frame rate, Hz. duration: record length, s (``T = round(duration fs)`` frames).
        noise_px: standard deviation of the Gaussian pixel noise, px (per coordinate).
        missing: fraction of observations (camera, frame, target) dropped at random (NaN).
        seed: random seed.
        time_offsets: ``(C,)`` sampling delay of each camera, s (camera ``c`` samples at
            ``k / fs + time_offsets[c]``); default all 0.
        occlusions: ``(camera, targets, t_start_s, t_end_s)`` tuples: those targets are
            hidden (NaN) in that camera for ``t_start_s <= t < t_end_s``.

    Returns:
        :class:`Experiment` with ``uv (C, T, P, 2)``.
    """
    cameras, X0, (f, z, s), fs, duration, noise_px = _experiment_args(cameras, X0, modes, fs, duration, noise_px)
    missing = validation.nonnegative("missing", missing)
    if missing >= 1:
        raise InputError(f"missing must be a fraction in [0, 1), got {missing}")
    T = int(round(duration * fs))
    if T < 2:
        raise InputError(f"duration x fs gives {T} frames; need at least 2")
    offsets = np.zeros(len(cameras)) if time_offsets is None else validation.array("time_offsets", time_offsets, ndim=1)
    if offsets.size != len(cameras):
        raise InputError(f"time_offsets must have one entry per camera ({len(cameras)}), got {offsets.size}")
    t = np.arange(T) / fs
    rng = np.random.default_rng(seed)
    disp = np.asarray(modal_response(f, z, s, jnp.asarray(t)))  # (T, P, 3), also camera time for offset 0
    uv = np.empty((len(cameras), T, X0.shape[0], 2))
    for c, cam in enumerate(cameras):
        Xc = X0 + disp if offsets[c] == 0 else motion(X0, f, z, s, jnp.asarray(t + offsets[c]))
        uv[c] = np.asarray(cam.project(Xc))
    uv += noise_px * rng.standard_normal(uv.shape)
    if missing > 0:
        drop = rng.random(uv.shape[:3]) < missing
        uv[drop] = np.nan
    if len(occlusions):
        uv[_occlusion_mask(occlusions, *uv.shape[:3], fs)] = np.nan
    truth = Truth(X0=np.asarray(X0), frequency=f, damping=z, shapes=s, time=t, displacement=disp,
                  time_offsets=np.asarray(offsets, dtype=float))
    return Experiment(cameras=cameras, uv=uv, fs=fs, truth=truth, noise_px=noise_px)


def ambient_experiment(cameras, X0, modes, fs: float, duration: float, noise_px: float, rms_mm,
                       seed: int = 0) -> Experiment:
    """Simulate an ambient (randomly excited, stationary) recording by synchronised cameras.

    Each mode's coordinate is an independent white-noise-driven oscillator, sampled exactly
    (:func:`vgjax.simulate_structural.modal_ambient_motion`); ``X(t) = X0 + sum_r
    Re(shapes_r) q_r(t)`` with ``std(q_r) = rms_mm[r] / max |shapes_r|``. Args as
    :func:`experiment`; ``rms_mm (n,)`` each mode's largest standard deviation of motion, mm.

    Returns:
        :class:`Experiment` (``truth.shapes`` the real shapes as given).
    """
    cameras, X0, (f, z, s), fs, duration, noise_px = _experiment_args(cameras, X0, modes, fs, duration, noise_px)
    real = np.real(s)
    peak = np.abs(real).reshape(len(f), -1).max(axis=1)
    disp = modal_ambient_motion(f, z, real, fs, duration, np.asarray(rms_mm, float) / peak, seed=seed)
    T = disp.shape[0]
    rng = np.random.default_rng(seed + 1_000_003)
    uv = np.stack([np.asarray(cam.project(X0 + disp)) for cam in cameras])
    uv += noise_px * rng.standard_normal(uv.shape)
    truth = Truth(X0=np.asarray(X0), frequency=f, damping=z, shapes=real.astype(complex), time=np.arange(T) / fs,
                  displacement=disp, time_offsets=np.zeros(len(cameras)))
    return Experiment(cameras=cameras, uv=uv, fs=fs, truth=truth, noise_px=noise_px)


def antenna_geometry(n_targets: int = 18, radius: float = 375.0):
    """Rest positions ``(P, 3)`` (mm) of targets on the reflector rim (the rim in the plane Z = 0)."""
    theta = 2 * np.pi * np.arange(n_targets) / n_targets
    return np.stack([radius * np.cos(theta), radius * np.sin(theta), np.zeros(n_targets)], axis=1)


def antenna_shapes(X0: np.ndarray, amplitudes_mm=(8.0, 6.0, 5.0, 3.0, 2.5)) -> np.ndarray:
    """The five antenna mode shapes ``(5, P, 3)`` as initial displacements (mm).

    Modes 1–3 move the whole reflector on its support rods (Xu et al. 2014, Sec. 3):
    1: sway in X with tilt about Y (rod bending), 2: sway in Y with tilt about X,
    3: torsion about the rod axis Z. Modes 4–5 deform the reflector itself: twisting
    out of plane with two (cos 2θ) and three (cos 3θ) waves round the rim, with a small
    in-plane radial part. Each shape is scaled to its peak amplitude in mm.
    """
    x, y = X0[:, 0], X0[:, 1]
    rad = np.hypot(x, y)
    theta = np.arctan2(y, x)
    er = np.stack([np.cos(theta), np.sin(theta), np.zeros_like(x)], 1)
    et = np.stack([-np.sin(theta), np.cos(theta), np.zeros_like(x)], 1)
    ez = np.array([0.0, 0.0, 1.0])
    R = rad.max()
    shapes = [
        np.array([1.0, 0.0, 0.0]) + 0.5 * (x / R)[:, None] * ez,
        np.array([0.0, 1.0, 0.0]) + 0.5 * (y / R)[:, None] * ez,
        (rad / R)[:, None] * et + 0.1 * np.array([1.0, 0.0, 0.0]),
        np.cos(2 * theta)[:, None] * ez + 0.2 * np.sin(2 * theta)[:, None] * er,
        np.cos(3 * theta + 0.3)[:, None] * ez + 0.2 * np.sin(3 * theta)[:, None] * et,
    ]
    out = []
    for a, s in zip(amplitudes_mm, shapes):
        s = np.broadcast_to(s, X0.shape).astype(float)
        out.append(a * s / np.abs(s).max())
    return np.stack(out)


def antenna_cameras(distance: float = 1500.0, baseline: float = 800.0) -> list[Camera]:
    """The two cameras of the antenna test: the paper's intrinsics N1, N2, 640×480 px, at
    ``distance`` mm in front of the reflector, ``baseline`` mm apart, aimed at its centre."""
    half = baseline / 2
    return [look_at(PAPER_N1, (-half, 0.0, distance)), look_at(PAPER_N2, (half, 0.0, distance))]


def antenna(noise_px: float = 0.1, duration: float = 60.0, fs: float = 150.0, seed: int = 0, *,
            missing: float = 0.0, n_targets: int = 18, amplitudes_mm=(8.0, 6.0, 5.0, 3.0, 2.5),
            time_offsets=None, occlusions=(), cameras=None) -> Experiment:
    """The seed paper's antenna test (Xu et al. 2014): 18 rim targets, 2 cameras, 5 modes.

    Frequencies 0.21, 1.07, 1.26, 2.21, 2.39 Hz and damping 0.03, 0.14, 0.06, 0.38, 0.26 %
    (the paper's Table 1), free decay from an initial displacement (:func:`antenna_shapes`),
    cameras from :func:`antenna_cameras` unless given; ``missing``, ``time_offsets`` and
    ``occlusions`` as in :func:`experiment`.

    Example:
        >>> from vgjax import simulate
        >>> ex = simulate.antenna(noise_px=0.1, duration=2.0)
        >>> ex.uv.shape
        (2, 300, 18, 2)
    """
    X0 = antenna_geometry(n_targets)
    modes = {"frequency": PAPER_TABLE1["frequency"], "damping": PAPER_TABLE1["damping"],
             "shapes": antenna_shapes(X0, amplitudes_mm)}
    cams = antenna_cameras() if cameras is None else cameras
    return experiment(cams, X0, modes, fs, duration, noise_px, missing=missing, seed=seed, time_offsets=time_offsets,
                      occlusions=occlusions)


# -- rendered images -------------------------------------------------------------------


def board_poses(n_views: int = 12, center=(0.0, 0.0, 0.0), seed: int = 0):
    """``n_views`` chessboard poses about ``center`` (mm, world frame), tilted up to ±35°
    about both in-plane axes and shifted ±150 mm: varied views for Zhang's calibration.

    Returns:
        list of ``(R, t)``: board → world rotation ``(3, 3)`` and translation ``(3,)`` mm
        (the board's corner grid lies in its own ``z = 0`` plane).
    """
    from vgjax.camera import rodrigues

    rng = np.random.default_rng(seed)
    poses = []
    for _ in range(int(n_views)):
        tilt = np.deg2rad(rng.uniform(-35.0, 35.0, 2))
        R = np.asarray(rodrigues(jnp.array([tilt[0], tilt[1], rng.uniform(-0.3, 0.3)])))
        poses.append((R, np.asarray(center, float) + np.r_[rng.uniform(-150.0, 150.0, 2), rng.uniform(-100, 100)]))
    return poses


def calibrated_cameras(cameras, board_rms_px: float, *, n_views: int = 12, board=(9, 6), square: float = 60.0,
                       seed: int = 0) -> tuple[list[Camera], dict]:
    """The cameras as a stereo calibration at a stated board RMS would give them.

    The board corners of ``n_views`` poses (:func:`board_poses`) are projected through the
    true ``cameras``, Gaussian noise is added to every corner (``board_rms_px / sqrt(2)``
    per axis, so that the reprojection RMS OpenCV reports, a 2D figure, is close to
    ``board_rms_px``), and
    OpenCV calibrates as :func:`vgjax.calibrate.chessboard` does: Zhang per camera
    (intrinsics and 5 distortion terms), then ``stereoCalibrate`` with the intrinsics fixed
    for each camera's pose relative to camera 0. Camera 0 keeps its true pose (the world
    frame registered to it exactly), the others get the calibrated relative pose on top of
    it; so the errors are those a board calibration leaves: intrinsics, distortion and the
    relative poses. No images are rendered (use :func:`render_board` and
    :func:`vgjax.calibrate.chessboard` for that), so one draw takes a fraction of a second.

    Args:
        cameras: the true :class:`vgjax.Camera` list (``C >= 2``), with image sizes.
        board_rms_px: the calibration's reprojection RMS (2D, as OpenCV reports it), px.
        n_views: board poses. board: inner corners ``(columns, rows)``. square: mm.
        seed: noise seed.

    Returns:
        ``(cameras, info)``: the calibrated cameras, and ``info`` with each camera's
        reprojection ``rms`` and the ``stereo_rms`` (px).

    Reference: Zhang 2000; OpenCV ``calibrateCamera`` / ``stereoCalibrate``.
    """
    from vgjax.camera import rotation_to_rvec

    cameras = list(cameras)
    if len(cameras) < 2 or not board_rms_px >= 0:
        raise InputError(f"calibrated_cameras needs >= 2 cameras and board_rms_px >= 0, got {len(cameras)} and "
                         f"{board_rms_px!r}")
    rng = np.random.default_rng(seed)
    cols, rows = board
    grid = np.zeros((rows * cols, 3))
    grid[:, :2] = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * square
    grid -= grid.mean(axis=0)
    poses = board_poses(n_views, seed=seed)
    obj = [grid.astype(np.float32)] * len(poses)
    sigma = board_rms_px / np.sqrt(2.0)
    seen = [[(np.asarray(cam.project(grid @ R.T + t)) + sigma * rng.standard_normal((len(grid), 2)))
             .astype(np.float32) for R, t in poses] for cam in cameras]
    intrinsics, rms = [], []
    for cam, pts in zip(cameras, seen):
        size = tuple(int(v) for v in cam.image_size)
        err, K, dist = cv2.calibrateCamera(obj, pts, size, None, None)[:3]
        intrinsics.append((K, dist.ravel()[:5]))
        rms.append(float(err))
    R0, t0 = np.asarray(cameras[0].R), np.asarray(cameras[0].tvec)
    out = [Camera.from_opencv(*intrinsics[0], rotation_to_rvec(R0), t0, cameras[0].image_size)]
    stereo = []
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 200, 1e-9)
    for c in range(1, len(cameras)):
        err, _, _, _, _, R, T, _, _ = cv2.stereoCalibrate(
            obj, seen[0], seen[c], intrinsics[0][0], intrinsics[0][1], intrinsics[c][0], intrinsics[c][1],
            tuple(int(v) for v in cameras[0].image_size), flags=cv2.CALIB_FIX_INTRINSIC, criteria=criteria)
        out.append(Camera.from_opencv(*intrinsics[c], rotation_to_rvec(R @ R0), R @ t0 + T.ravel(),
                                      cameras[c].image_size))
        stereo.append(float(err))
    return out, {"rms": rms, "stereo_rms": stereo}


# ----------------------------------------------------------------------------- textured surfaces


