"""Camera calibration: Zhang's method through OpenCV, and the seed paper's DLT extrinsics.

* :func:`chessboard` / :func:`charuco`: intrinsics of every camera by Zhang's method
  (``cv2.calibrateCamera``) from views of a planar board, then each camera's pose relative
  to camera 0 by ``cv2.stereoCalibrate`` on the views where both see the board (camera 0's
  frame is the world frame). Lengths in the board's unit, normally mm.
* :func:`control_points`: a camera's extrinsics from >= 6 known 3D points, by the seed
  paper's linear solution for the 11 entries of the projection matrix (``m34 = 1``) made
  orthonormal, then a Gauss–Newton refinement of the reprojection error, in JAX.

References: Zhang 2000, "A flexible new technique for camera calibration"; Xu et al. 2014,
Sec. 1.2 (DLT extrinsic calibration); Hartley & Zisserman 7.1 (DLT), 7.2 (refinement).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import cv2
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from vgjax import validation
from vgjax.camera import Camera, project_points, rotation_to_rvec, save_cameras
from vgjax.errors import FileFormatError, InputError
from vgjax.io import image_files

__all__ = ["Calibration", "chessboard", "charuco", "control_points", "dlt"]


@dataclasses.dataclass(frozen=True)
class Calibration:
    """Result of :func:`chessboard` or :func:`charuco`.

    Attributes:
        cameras: one :class:`vgjax.Camera` per camera; camera 0's frame is the world frame.
        rms: per camera, RMS reprojection error (px) of its own intrinsic calibration.
        per_view_rms: per camera, ``(n_views,)`` RMS reprojection error of each used view (px).
        views: per camera, the image paths that were used, in the order of ``per_view_rms``.
        skipped: per camera, the image paths where no board was found (not used).
        stereo_rms: per camera ``c >= 1``, RMS reprojection error (px) of the joint
            ``stereoCalibrate`` of cameras 0 and c; empty for one camera.
    """

    cameras: list[Camera]
    rms: list[float]
    per_view_rms: list[np.ndarray]
    views: list[list[str]]
    skipped: list[list[str]]
    stereo_rms: list[float]

    def save(self, path) -> None:
        """Write the cameras to ``.json`` or OpenCV ``.yml``/``.xml`` (see :func:`vgjax.save_cameras`)."""
        save_cameras(path, self.cameras)

    def summary(self) -> str:
        """A few lines for a report: per camera the RMS and the views used/skipped."""
        lines = []
        for c, cam in enumerate(self.cameras):
            K = np.asarray(cam.K)
            line = (f"camera {c}: fx {K[0, 0]:.2f} fy {K[1, 1]:.2f} cx {K[0, 2]:.2f} cy {K[1, 2]:.2f} px, "
                    f"RMS {self.rms[c]:.3f} px over {len(self.views[c])} views")
            if self.skipped[c]:
                line += f" ({len(self.skipped[c])} without a board: {', '.join(Path(p).name for p in self.skipped[c])})"
            if c >= 1:
                line += f"; stereo RMS {self.stereo_rms[c - 1]:.3f} px, baseline {float(np.linalg.norm(cam.center)):.2f} mm"
            lines.append(line)
        return "\n".join(lines)


def _image_lists(images) -> list[list[str]]:
    """``images``: a folder or list of paths (one camera), or a list of those (one per camera)."""
    def one(item, name):
        if isinstance(item, (str, Path)):
            p = Path(item)
            if p.is_dir():
                files = image_files(p)
                if not files:
                    raise InputError(f"{name}: folder {p} holds no images (png, tif, jpg, bmp, pgm)")
                return files
            return [str(p)]
        return [str(Path(f)) for f in item]

    if isinstance(images, (str, Path)):
        return [one(images, "images")]
    images = list(images)
    if not images:
        raise InputError("images must hold image paths (one list per camera), got an empty list")
    if all(isinstance(i, (str, Path)) and not Path(i).is_dir() for i in images):
        return [one(images, "images")]
    lists = [one(item, f"images[{c}]") for c, item in enumerate(images)]
    counts = {len(x) for x in lists}
    if len(lists) > 1 and len(counts) != 1:
        raise InputError(f"images: every camera needs the same number of images (matched by position), "
                         f"got {[len(x) for x in lists]}")
    return lists


def _read_gray(path: str) -> np.ndarray:
    if not Path(path).is_file():
        raise FileFormatError(f"{path}: no such image file")
    img = cv2.imread(path, cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise FileFormatError(f"{path}: not a readable image (OpenCV could not decode it)")
    return img


def _find_chessboard(img, board, window, refine: str = "opencv"):
    found, corners = cv2.findChessboardCorners(img, board, flags=cv2.CALIB_CB_ADAPTIVE_THRESH
                                               | cv2.CALIB_CB_NORMALIZE_IMAGE)
    if not found:
        return None
    if refine == "vgjax":  # the blurred X-junction fit instead of the gradient-orthogonality condition
        from vgjax.tracking import detect

        uv = np.asarray(detect.refine_corners(img.astype(np.float64), corners.reshape(-1, 2).astype(np.float64),
                                              half_window=int(min(window))))
        return uv if np.all(np.isfinite(uv)) else None
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-4)
    return cv2.cornerSubPix(img, corners, window, (-1, -1), criteria).reshape(-1, 2).astype(np.float64)


def _calibrate(lists, detect, min_views: int, flags: int):
    """Shared back end: ``detect(img) -> (object_points (N,3), image_points (N,2)) | None``."""
    C = len(lists)
    found = [[None] * len(lists[0]) for _ in range(C)]
    sizes = []
    for c, paths in enumerate(lists):
        size = None
        for i, p in enumerate(paths):
            img = _read_gray(p)
            if size is None:
                size = img.shape[::-1]
            elif img.shape[::-1] != size:
                raise FileFormatError(f"{p}: image size {img.shape[::-1]} differs from the camera's other "
                                      f"images {size}")
            found[c][i] = detect(img)
        sizes.append(size)
    cameras, rms, per_view, views, skipped, intr = [], [], [], [], [], []
    for c, paths in enumerate(lists):
        use = [i for i, f in enumerate(found[c]) if f is not None]
        if len(use) < min_views:
            raise InputError(f"camera {c}: the board was found in {len(use)} of {len(paths)} images, "
                             f"need at least {min_views}; not found in: "
                             + ", ".join(Path(paths[i]).name for i in range(len(paths)) if found[c][i] is None))
        obj = [found[c][i][0].astype(np.float32) for i in use]
        img = [found[c][i][1].astype(np.float32) for i in use]
        K0 = np.eye(3)
        err, K, dist, rvecs, tvecs, _, _, per_view_err = cv2.calibrateCameraExtended(
            obj, img, sizes[c], K0, np.zeros(5), flags=flags)[:8]
        cameras.append(Camera.from_opencv(K, dist, np.zeros(3), np.zeros(3), sizes[c]))
        rms.append(float(err))
        per_view.append(np.asarray(per_view_err, dtype=np.float64).ravel())
        views.append([paths[i] for i in use])
        skipped.append([paths[i] for i in range(len(paths)) if found[c][i] is None])
        intr.append((K, dist))
    stereo = []
    for c in range(1, C):
        both = [i for i in range(len(lists[0])) if found[0][i] is not None and found[c][i] is not None]
        if len(both) < min_views:
            raise InputError(f"cameras 0 and {c} both see the board in {len(both)} image pairs, need at least "
                             f"{min_views} for their relative pose")
        obj, im0, imc = [], [], []
        for i in both:
            (X0, uv0, ids0), (_, uvc, idsc) = found[0][i], found[c][i]
            if ids0 is not None:  # ChArUco: keep the corners both cameras see
                common = np.intersect1d(ids0, idsc)
                if common.size < 6:
                    continue
                k0, kc = np.isin(ids0, common), np.isin(idsc, common)
                X0, uv0, uvc = X0[k0], uv0[k0], uvc[kc]
            obj.append(X0.astype(np.float32))
            im0.append(uv0.astype(np.float32))
            imc.append(uvc.astype(np.float32))
        if len(obj) < min_views:
            raise InputError(f"cameras 0 and {c} see at least 6 common board corners in {len(obj)} image pairs, "
                             f"need at least {min_views} for their relative pose")
        criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 200, 1e-9)
        err, _, _, _, _, R, T, _, _ = cv2.stereoCalibrate(
            obj, im0, imc, intr[0][0], intr[0][1], intr[c][0], intr[c][1], sizes[0],
            flags=cv2.CALIB_FIX_INTRINSIC, criteria=criteria)
        K, dist = intr[c]
        cameras[c] = Camera.from_opencv(K, dist, rotation_to_rvec(R), T, sizes[c])
        stereo.append(float(err))
    return Calibration(cameras=cameras, rms=rms, per_view_rms=per_view, views=views, skipped=skipped,
                       stereo_rms=stereo)


def chessboard(images, board: tuple[int, int] = (9, 6), square: float = 30.0, *, fix_aspect_ratio: bool = False,
               zero_tangential: bool = False, fix_k3: bool = False, min_views: int = 3,
               subpix_window: tuple[int, int] = (11, 11), refine: str = "opencv") -> Calibration:
    """Calibrate one or more cameras from chessboard images (Zhang's method, OpenCV).

    Args:
        images: one camera's images (a folder, or a list of paths), or one such entry per
            camera; several cameras' images are matched by position (image i of every
            camera shows the same board pose).
        board: inner corners ``(columns, rows)`` of the chessboard, e.g. ``(9, 6)``.
        square: side of one square, mm (sets the unit of every translation).
        fix_aspect_ratio: ``fx = fy`` (OpenCV ``CALIB_FIX_ASPECT_RATIO``).
        zero_tangential: ``p1 = p2 = 0`` (``CALIB_ZERO_TANGENT_DIST``).
        fix_k3: ``k3 = 0`` (``CALIB_FIX_K3``).
        min_views: fewest images with a detected board per camera (and per camera pair).
        subpix_window: half-size ``(w, h)`` in px of the subpixel step's window.
        refine: the subpixel step after OpenCV's ``findChessboardCorners``: ``"opencv"``
            (``cv2.cornerSubPix``, the gradient-orthogonality condition) or ``"vgjax"``
            (:func:`vgjax.tracking.detect.refine_corners`, the least-squares fit of a blurred
            X-junction, half window ``min(subpix_window)``).
            ``benchmarks/calibration_opencv.py`` compares both on real boards.

    Returns:
        :class:`Calibration`; images where the board is not found are listed in
        ``skipped``, not fatal, unless fewer than ``min_views`` remain.

    Reference: Zhang 2000; OpenCV ``calibrateCamera``/``stereoCalibrate``.
    """
    cols, rows = _board_shape(board)
    square = validation.positive("square", square)
    lists = _image_lists(images)
    grid = np.zeros((rows * cols, 3))
    grid[:, :2] = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * square
    window = tuple(int(w) for w in subpix_window)
    if refine not in ("opencv", "vgjax"):
        raise InputError(f"refine must be 'opencv' or 'vgjax', got {refine!r}")

    def detect(img):
        corners = _find_chessboard(img, (cols, rows), window, refine)
        return None if corners is None else (grid, corners, None)

    flags = ((cv2.CALIB_FIX_ASPECT_RATIO if fix_aspect_ratio else 0)
             | (cv2.CALIB_ZERO_TANGENT_DIST if zero_tangential else 0) | (cv2.CALIB_FIX_K3 if fix_k3 else 0))
    return _calibrate(lists, detect, int(validation.positive("min_views", min_views, integer=True)), flags)


def charuco(images, board: tuple[int, int] = (5, 7), square: float = 30.0, marker: float = 22.5, *,
            dictionary: str = "DICT_4X4_50", min_corners: int = 6, min_views: int = 3,
            fix_aspect_ratio: bool = False) -> Calibration:
    """Calibrate from ChArUco board images: partly visible boards still count.

    Args:
        images: as in :func:`chessboard`.
        board: squares ``(columns, rows)`` of the ChArUco board.
        square: square side, mm.
        marker: marker side, mm.
        dictionary: the ArUco dictionary name in ``cv2.aruco`` (e.g. ``"DICT_4X4_50"``).
        min_corners: fewest ChArUco corners for a view to be used.
        min_views: as in :func:`chessboard`.
        fix_aspect_ratio: as in :func:`chessboard`.

    With several cameras, a view pair is used for the relative pose with the corners both
    cameras see.

    Reference: Garrido-Jurado et al. 2014 (ArUco); OpenCV ``CharucoDetector``.
    """
    cols, rows = _board_shape(board)
    square = validation.positive("square", square)
    marker = validation.positive("marker", marker)
    if marker >= square:
        raise InputError(f"marker ({marker}) must be smaller than square ({square})")
    if not hasattr(cv2.aruco, dictionary):
        raise InputError(f"dictionary {dictionary!r} is not an ArUco dictionary of cv2.aruco (e.g. 'DICT_4X4_50')")
    aruco_board = cv2.aruco.CharucoBoard((cols, rows), square, marker,
                                         cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary)))
    detector = cv2.aruco.CharucoDetector(aruco_board)
    chess = aruco_board.getChessboardCorners().astype(np.float64)
    lists = _image_lists(images)

    def detect(img):
        corners, ids, _, _ = detector.detectBoard(img)
        if ids is None or len(ids) < min_corners:
            return None
        ids = ids.ravel()  # sorted by OpenCV; matched between cameras in the stereo step
        return chess[ids], corners.reshape(-1, 2).astype(np.float64), ids

    flags = cv2.CALIB_FIX_ASPECT_RATIO if fix_aspect_ratio else 0
    return _calibrate(lists, detect, int(validation.positive("min_views", min_views, integer=True)), flags)


def _board_shape(board):
    try:
        cols, rows = (int(v) for v in board)
    except (TypeError, ValueError):
        raise InputError(f"board must be (columns, rows), e.g. (9, 6), got {board!r}") from None
    if cols < 2 or rows < 2:
        raise InputError(f"board must have at least 2 x 2 corners, got {board!r}")
    return cols, rows


# -- extrinsics from control points (the seed paper's DLT) --------------------------------

def dlt(X: Float[Array, "N 3"], uv: Float[Array, "N 2"]) -> Float[Array, "3 4"]:
    """Projection matrix ``M`` (3×4, ``m34 = 1``) from ``N >= 6`` control points.

    Linear least squares for the 11 remaining entries (Xu et al. 2014, Eq. 4; Hartley &
    Zisserman 7.1), on Hartley-normalised coordinates. ``X`` in mm, ``uv`` in px
    (undistorted). Returns ``M`` with ``uv ~ M [X; 1]``.
    """
    X = jnp.asarray(X, dtype=jnp.float64)
    uv = jnp.asarray(uv, dtype=jnp.float64)
    # normalise: centroid at 0, mean distance sqrt(3) (world) and sqrt(2) (image)
    cX, cu = X.mean(0), uv.mean(0)
    sX = jnp.sqrt(3.0) / jnp.mean(jnp.linalg.norm(X - cX, axis=1))
    su = jnp.sqrt(2.0) / jnp.mean(jnp.linalg.norm(uv - cu, axis=1))
    Xn, un = (X - cX) * sX, (uv - cu) * su
    N = X.shape[0]
    one, zero = jnp.ones((N, 1)), jnp.zeros((N, 4))
    Xh = jnp.concatenate([Xn, one], axis=1)
    A = jnp.concatenate([jnp.concatenate([Xh, zero, -un[:, :1] * Xn], axis=1),
                         jnp.concatenate([zero, Xh, -un[:, 1:] * Xn], axis=1)])
    b = jnp.concatenate([un[:, 0], un[:, 1]])
    m = jnp.linalg.lstsq(A, b)[0]
    Mn = jnp.concatenate([m, jnp.ones(1)]).reshape(3, 4)
    T_img = jnp.array([[su, 0, -su * cu[0]], [0, su, -su * cu[1]], [0, 0, 1.0]])
    T_world = jnp.block([[sX * jnp.eye(3), (-sX * cX)[:, None]], [jnp.zeros((1, 3)), jnp.ones((1, 1))]])
    M = jnp.linalg.solve(T_img, Mn @ T_world)
    return M / M[2, 3]


def _pose_from_projection(M, K):
    """``[R | t]`` from ``M ~ K [R | t]``: divided by the cube root of the determinant of
    its left 3×3 block (fixes scale and sign), then the nearest rotation (SVD)."""
    Rt = jnp.linalg.solve(K, M)
    scale = jnp.cbrt(jnp.linalg.det(Rt[:, :3]))  # sign and size of the projective scale
    Rt = Rt / scale
    U, _, Vt = jnp.linalg.svd(Rt[:, :3])
    R = U @ Vt
    return R, Rt[:, 3]


@jax.jit
def _refine_pose(K, dist, rvec, tvec, X, uv):
    """Gauss–Newton (10 steps) on the reprojection error over ``rvec, tvec``."""
    def residual(p):
        return (project_points(K, dist, p[:3], p[3:], X) - uv).ravel()

    def step(_, p):
        r = residual(p)
        J = jax.jacfwd(residual)(p)
        return p - jnp.linalg.solve(J.T @ J + 1e-12 * jnp.eye(6), J.T @ r)

    return jax.lax.fori_loop(0, 10, step, jnp.concatenate([rvec, tvec]))


def control_points(X, uv, camera: Camera, *, refine: bool = True) -> tuple[Camera, float]:
    """A camera's extrinsics from known 3D control points (the seed paper's DLT).

    Args:
        X: ``(N, 3)`` control points in world coordinates, mm, ``N >= 6``, not coplanar.
        uv: ``(N, 2)`` their observed pixels (distorted, as in the image).
        camera: the camera with its intrinsics and distortion (from :func:`chessboard`);
            its pose is ignored.
        refine: Gauss–Newton refinement of the reprojection error after the linear solution.

    Returns:
        ``(camera, rms_px)``: the camera with the estimated pose (world → camera) and the
        RMS reprojection error over the control points, px.

    Reference: Xu et al. 2014, Sec. 1.2: linear least squares for the 11 entries of
    ``M`` with ``m34 = 1``, then ``R`` made orthonormal; Hartley & Zisserman 7.2.
    """
    X = validation.array("X", X, ndim=2, last=3)
    uv = validation.array("uv", uv, ndim=2, last=2)
    if X.shape[0] != uv.shape[0]:
        raise InputError(f"X and uv must hold the same points, got {X.shape[0]} and {uv.shape[0]}")
    if X.shape[0] < 6:
        raise InputError(f"X: the DLT needs at least 6 control points, got {X.shape[0]}")
    centred = np.asarray(X) - np.asarray(X).mean(0)
    sv = np.linalg.svd(centred, compute_uv=False)
    if sv[2] < 1e-6 * sv[0]:
        raise InputError("X: the control points are coplanar; the 11-parameter DLT needs points in 3D "
                         "(use cv2.solvePnP for a planar target)")
    K = camera.K
    undist = camera.undistort_pixels(jnp.asarray(uv))
    M = dlt(X, undist)
    R, t = _pose_from_projection(M, K)
    rvec = jnp.asarray(rotation_to_rvec(np.asarray(R)))
    if refine:
        p = _refine_pose(K, camera.dist, rvec, t, jnp.asarray(X), jnp.asarray(uv))
        rvec, t = p[:3], p[3:]
    out = Camera(K, camera.dist, rvec, t, camera.image_size)
    rms = float(jnp.sqrt(jnp.mean(jnp.sum((out.project(jnp.asarray(X)) - uv) ** 2, -1))))
    return out, rms

