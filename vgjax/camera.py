"""Pinhole camera with Brown–Conrady distortion, as a JAX pytree.

Conventions (the same as OpenCV's): the extrinsics map world to camera,
``X_cam = R(rvec) @ X_world + tvec``; the camera looks along its +Z axis; pixel
``(u, v)`` counts from the centre of the top-left pixel, u to the right, v down.
Lengths are in millimetres, image coordinates in pixels.

The projection is the seed paper's ``Zc [u v 1]^T = N [R t] [Xw 1]^T`` (Xu et al. 2014,
Eq. 1) with OpenCV's distortion model (k1, k2, p1, p2, k3) applied to the
normalised coordinates before the intrinsic matrix.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from vgjax import validation
from vgjax.files import atomic_write_text, temporary_path
from vgjax.errors import FileFormatError, InputError

__all__ = ["Camera", "project_points", "image_coordinates", "rodrigues", "look_at", "load_cameras", "save_cameras"]


@jax.jit  # one program per shape (eagerly, each of its operations would compile alone)
def rodrigues(rvec: Float[Array, "... 3"]) -> Float[Array, "... 3 3"]:
    """Rotation matrix of a rotation vector (axis × angle in radians), smooth at 0.

    Same as ``cv2.Rodrigues``. Reference: Hartley & Zisserman, *Multiple View Geometry*, A4.3.
    """
    rvec = jnp.asarray(rvec)
    theta2 = jnp.sum(rvec**2, axis=-1)[..., None, None]
    small = theta2 < 1e-12
    safe2 = jnp.where(small, 1.0, theta2)
    theta = jnp.sqrt(safe2)
    a = jnp.where(small, 1.0 - theta2 / 6.0, jnp.sin(theta) / theta)
    b = jnp.where(small, 0.5 - theta2 / 24.0, (1.0 - jnp.cos(theta)) / safe2)
    x, y, z = rvec[..., 0], rvec[..., 1], rvec[..., 2]
    zero = jnp.zeros_like(x)
    w = jnp.stack([jnp.stack([zero, -z, y], -1), jnp.stack([z, zero, -x], -1), jnp.stack([-y, x, zero], -1)], -2)
    eye = jnp.eye(3, dtype=rvec.dtype)
    return eye + a * w + b * (w @ w)


def rotation_to_rvec(R: np.ndarray) -> np.ndarray:
    """Rotation vector of a rotation matrix (NumPy, via OpenCV)."""
    import cv2

    rvec, _ = cv2.Rodrigues(np.asarray(R, dtype=np.float64))
    return rvec.reshape(3)


def distort(k: Float[Array, "5"], x, y):
    """Apply Brown–Conrady distortion (OpenCV order k1, k2, p1, p2, k3) to normalised coordinates."""
    k1, k2, p1, p2, k3 = k[0], k[1], k[2], k[3], k[4]
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return xd, yd


def undistort(k: Float[Array, "5"], xd, yd, iterations: int = 5):
    """Invert :func:`distort` elementwise by Newton's method (2×2 Jacobian in closed form).

    Starts from the distorted point; converges to machine precision in a few steps for
    any distortion that is invertible over the image.
    """
    k1, k2, p1, p2, k3 = k[0], k[1], k[2], k[3], k[4]

    def step(_, xy):
        x, y = xy
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        dradial = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)  # d radial / d r2
        fx = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x) - xd
        fy = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y - yd
        a = radial + 2.0 * x * x * dradial + 2.0 * p1 * y + 6.0 * p2 * x
        b = 2.0 * x * y * dradial + 2.0 * p1 * x + 2.0 * p2 * y
        d = radial + 2.0 * y * y * dradial + 6.0 * p1 * y + 2.0 * p2 * x
        # the Jacobian is [[a, b], [b, d]] (symmetric: both off-diagonals equal)
        det = a * d - b * b
        return x - (d * fx - b * fy) / det, y - (a * fy - b * fx) / det

    return jax.lax.fori_loop(0, iterations, step, (xd, yd), unroll=True)


@jax.jit  # one program per shape, as rodrigues
def project_points(K: Float[Array, "3 3"], dist: Float[Array, "5"], rvec: Float[Array, "3"],
                   tvec: Float[Array, "3"], X: Float[Array, "... 3"]) -> Float[Array, "... 2"]:
    """Project world points ``(..., 3)`` (mm) to distorted pixels ``(..., 2)``.

    The pure-array form of :meth:`Camera.project` (for code that optimises the pose).
    Hartley & Zisserman 6.1 with OpenCV's distortion: the same as ``cv2.projectPoints``
    when ``K[0, 1] == 0`` (OpenCV ignores skew; this function applies it).
    """
    Xc = jnp.einsum("ij,...j->...i", rodrigues(rvec), X) + tvec
    return jnp.stack(image_coordinates(K, dist, Xc[..., 0], Xc[..., 1], Xc[..., 2]), axis=-1)


def image_coordinates(K: Float[Array, "3 3"], dist: Float[Array, "5"], x, y, z):
    """Distorted pixel coordinates ``(u, v)`` (px) of camera-frame coordinates ``x, y, z``
    (mm, arrays of one shape): the pinhole, OpenCV's distortion, then ``K`` (with skew).
    :func:`project_points` after the rigid motion; Hartley & Zisserman 6.1."""
    xd, yd = distort(dist, x / z, y / z)
    return K[0, 0] * xd + K[0, 1] * yd + K[0, 2], K[1, 1] * yd + K[1, 2]


class Camera(eqx.Module):
    """A calibrated camera: intrinsics, distortion, pose and image size.

    Attributes:
        K: ``(3, 3)`` intrinsic matrix ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]``, pixels.
        dist: ``(5,)`` distortion ``(k1, k2, p1, p2, k3)``, OpenCV order.
        rvec: ``(3,)`` rotation vector world → camera, radians.
        tvec: ``(3,)`` translation world → camera, mm.
        image_size: ``(width, height)`` in pixels (static).

    Example:
        >>> import numpy as np, vgjax
        >>> cam = vgjax.Camera(K=np.diag([700.0, 700.0, 1.0]), image_size=(640, 480))
        >>> cam.project(np.array([0.0, 0.0, 1000.0])).tolist()
        [0.0, 0.0]
    """

    K: Float[Array, "3 3"]
    dist: Float[Array, "5"]
    rvec: Float[Array, "3"]
    tvec: Float[Array, "3"]
    image_size: tuple[int, int] = eqx.field(static=True)

    def __init__(self, K, dist=None, rvec=None, tvec=None, image_size=(0, 0)):
        K = validation.array("K", K)
        if tuple(K.shape) != (3, 3):
            raise InputError(f"K must be a 3x3 intrinsic matrix, got shape {tuple(K.shape)}")
        dist = np.zeros(5) if dist is None else validation.array("dist", dist)
        if dist.size > 5 or dist.size < 4:
            raise InputError(f"dist must hold 4 or 5 coefficients (k1, k2, p1, p2[, k3]), got {dist.size}")
        dist = jnp.ravel(dist)
        if dist.size == 4:
            dist = jnp.concatenate([dist, jnp.zeros(1)])
        rvec = np.zeros(3) if rvec is None else validation.array("rvec", rvec)
        tvec = np.zeros(3) if tvec is None else validation.array("tvec", tvec)
        if np.size(rvec) != 3:
            raise InputError(f"rvec must be a rotation vector of 3 numbers, got shape {tuple(np.shape(rvec))}")
        if np.size(tvec) != 3:
            raise InputError(f"tvec must be a translation of 3 numbers (mm), got shape {tuple(np.shape(tvec))}")
        try:
            w, h = (int(v) for v in image_size)
        except (TypeError, ValueError):
            raise InputError(f"image_size must be (width, height) in pixels, got {image_size!r}") from None
        self.K = jnp.asarray(K, dtype=jnp.float64)
        self.dist = jnp.asarray(dist, dtype=jnp.float64)
        self.rvec = jnp.ravel(jnp.asarray(rvec, dtype=jnp.float64))
        self.tvec = jnp.ravel(jnp.asarray(tvec, dtype=jnp.float64))
        self.image_size = (w, h)

    # -- geometry -------------------------------------------------------------------
    @property
    def R(self) -> Float[Array, "3 3"]:
        """Rotation matrix world → camera."""
        return rodrigues(self.rvec)

    @property
    def P(self) -> Float[Array, "3 4"]:
        """Projection matrix ``K [R | t]`` (ignores distortion)."""
        return self.K @ jnp.concatenate([self.R, self.tvec[:, None]], axis=1)

    @property
    def center(self) -> Float[Array, "3"]:
        """Optical centre in world coordinates, mm: ``-R^T t``."""
        return -self.R.T @ self.tvec

    def to_camera(self, X: Float[Array, "... 3"]) -> Float[Array, "... 3"]:
        """World points ``(..., 3)`` (mm) in the camera frame ``(..., 3)`` (mm)."""
        return jnp.einsum("ij,...j->...i", self.R, X) + self.tvec

    def normalized_to_pixels(self, x, y):
        """Distort normalised coordinates and apply K; returns ``(u, v)`` in pixels."""
        xd, yd = distort(self.dist, x, y)
        K = self.K
        return K[0, 0] * xd + K[0, 1] * yd + K[0, 2], K[1, 1] * yd + K[1, 2]

    def pixels_to_normalized(self, u, v, iterations: int = 5):
        """Inverse of :meth:`normalized_to_pixels`: undistorted normalised coordinates ``(x, y)``."""
        K = self.K
        yd = (v - K[1, 2]) / K[1, 1]
        xd = (u - K[0, 2] - K[0, 1] * yd) / K[0, 0]
        return undistort(self.dist, xd, yd, iterations)

    def project(self, X: Float[Array, "... 3"]) -> Float[Array, "... 2"]:
        """Project world points ``(..., 3)`` (mm) to distorted pixels ``(..., 2)``.

        Agrees with ``cv2.projectPoints`` to 1e-9 px when ``K`` has no skew
        (``K[0, 1] == 0``, as every OpenCV calibration gives): OpenCV ignores the skew term,
        which this projection applies (``u = fx x + s y + cx``), so with skew the two differ
        by ``s y`` pixels. Points behind the camera are not flagged; that is the caller's
        business.
        """
        return project_points(self.K, self.dist, self.rvec, self.tvec, jnp.asarray(X))

    def undistort_pixels(self, uv: Float[Array, "... 2"]) -> Float[Array, "... 2"]:
        """Distorted pixels ``(..., 2)`` to the pixels an ideal (distortion-free) camera would see."""
        uv = jnp.asarray(uv)
        x, y = self.pixels_to_normalized(uv[..., 0], uv[..., 1])
        K = self.K
        return jnp.stack([K[0, 0] * x + K[0, 1] * y + K[0, 2], K[1, 1] * y + K[1, 2]], axis=-1)

    # -- conversions ---------------------------------------------------------------
    @classmethod
    def from_opencv(cls, K, dist, rvec, tvec, size) -> "Camera":
        """From OpenCV's camera matrix, distortion vector (4 or 5 entries; extra rational
        terms must be zero), ``rvec``/``tvec`` (any shape holding 3 numbers; tvec in mm) and
        image ``size`` ``(width, height)``."""
        dist = np.ravel(np.asarray(dist, dtype=np.float64))
        if dist.size > 5:
            if np.any(dist[5:] != 0):
                raise InputError("dist: only the 5-term model (k1, k2, p1, p2, k3) is supported; "
                                 f"got {dist.size} coefficients with non-zero rational/prism terms")
            dist = dist[:5]
        return cls(K=K, dist=dist, rvec=np.ravel(rvec), tvec=np.ravel(tvec), image_size=size)

    def to_opencv(self):
        """``(K (3,3), dist (5,), rvec (3,1), tvec (3,1), size)`` as NumPy float64, for OpenCV calls."""
        return (np.asarray(self.K), np.asarray(self.dist), np.asarray(self.rvec).reshape(3, 1),
                np.asarray(self.tvec).reshape(3, 1), tuple(self.image_size))

    def to_dict(self) -> dict:
        """Plain-JSON form: nested lists of floats, units in the key names."""
        return {
            "K_px": np.asarray(self.K).tolist(),
            "dist": np.asarray(self.dist).tolist(),
            "rvec_rad": np.asarray(self.rvec).tolist(),
            "tvec_mm": np.asarray(self.tvec).tolist(),
            "image_size_px": list(self.image_size),
        }

    @classmethod
    def from_dict(cls, d: dict, *, source: str = "camera dict") -> "Camera":
        required = ("K_px", "dist", "rvec_rad", "tvec_mm", "image_size_px")
        missing = [k for k in required if k not in d]
        if missing:
            raise FileFormatError(f"{source}: missing keys {missing}; expected {list(required)}")
        try:
            return cls(K=d["K_px"], dist=d["dist"], rvec=d["rvec_rad"], tvec=d["tvec_mm"],
                       image_size=d["image_size_px"])
        except InputError as exc:
            raise FileFormatError(f"{source}: {exc}") from None

    def save(self, path) -> None:
        """Write this camera to ``.json``, ``.yml``/``.yaml`` or ``.xml`` (OpenCV FileStorage)."""
        save_cameras(path, [self])

    @classmethod
    def load(cls, path) -> "Camera":
        """Read one camera (the first, if the file holds several); see :func:`load_cameras`."""
        return load_cameras(path)[0]


# -- files ----------------------------------------------------------------------------
_OPENCV_SUFFIXES = {".yml", ".yaml", ".xml"}


def look_at(K, center, target=(0.0, 0.0, 0.0), up=(0.0, 1.0, 0.0), image_size=(640, 480), dist=None) -> Camera:
    """A camera at ``center`` (mm) looking at ``target`` (mm) with world ``up`` pointing up
    in the image; ``K`` ``(3, 3)`` px, ``image_size`` ``(width, height)`` px, ``dist`` the
    OpenCV distortion (None: none)."""
    C = np.asarray(center, float)
    fwd = np.asarray(target, float) - C
    fwd /= np.linalg.norm(fwd)
    right = np.cross(fwd, np.asarray(up, float))
    right /= np.linalg.norm(right)
    down = np.cross(fwd, right)
    R = np.stack([right, down, fwd])
    return Camera(K=K, dist=dist, rvec=rotation_to_rvec(R), tvec=-R @ C, image_size=image_size)


def _suffix(path) -> str:
    s = Path(path).suffix.lower()
    if s != ".json" and s not in _OPENCV_SUFFIXES:
        raise InputError(f"camera file {os.fspath(path)!r}: unknown suffix {s!r}; expected .json, .yml, .yaml or .xml")
    return s


def save_cameras(path, cameras) -> None:
    """Write a list of cameras to one file, atomically.

    ``.json``: ``{"cameras": [camera.to_dict(), ...]}``. ``.yml``/``.yaml``/``.xml``: OpenCV
    FileStorage with ``camera_count`` and per camera ``camera_<i>_K``, ``_dist``, ``_rvec``,
    ``_tvec``, ``_image_width``, ``_image_height`` (tvec in mm).
    """
    cameras = validation.cameras("cameras", cameras)
    path = Path(path)
    suffix = _suffix(path)
    if suffix == ".json":
        atomic_write_text(path, json.dumps({"units": "mm, px, rad", "cameras": [c.to_dict() for c in cameras]},
                                            indent=2) + "\n")
        return
    import cv2

    tmp = temporary_path(path, suffix)  # OpenCV picks the format from the suffix
    try:
        fs = cv2.FileStorage(str(tmp), cv2.FILE_STORAGE_WRITE)
        fs.write("camera_count", len(cameras))
        for i, cam in enumerate(cameras):
            K, dist, rvec, tvec, (w, h) = cam.to_opencv()
            fs.write(f"camera_{i}_K", K)
            fs.write(f"camera_{i}_dist", dist.reshape(1, 5))
            fs.write(f"camera_{i}_rvec", rvec)
            fs.write(f"camera_{i}_tvec", tvec)
            fs.write(f"camera_{i}_image_width", int(w))
            fs.write(f"camera_{i}_image_height", int(h))
        fs.release()
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def load_cameras(path) -> list[Camera]:
    """Read the cameras in a file written by :func:`save_cameras`.

    OpenCV files written by other tools are understood too: single-camera calibration
    output (``camera_matrix``, ``distortion_coefficients``, ``image_width``, ``image_height``)
    and ``stereo_calib`` output (``M1``, ``D1``, ``M2``, ``D2``, optional ``R``/``T`` giving
    camera 2's pose relative to camera 1). Poses default to the identity.
    """
    path = Path(path)
    suffix = _suffix(path)
    if not path.is_file():
        raise FileFormatError(f"camera file {str(path)!r} does not exist")
    if suffix == ".json":
        try:
            doc = json.loads(path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise FileFormatError(f"camera file {str(path)!r} is not valid JSON: {exc}") from None
        items = doc.get("cameras") if isinstance(doc, dict) else None
        if items is None and isinstance(doc, dict) and "K_px" in doc:
            items = [doc]
        if not isinstance(items, list) or not items:
            raise FileFormatError(f"camera file {str(path)!r}: expected a 'cameras' list")
        return [Camera.from_dict(d, source=f"{path}: camera {i}") for i, d in enumerate(items)]
    import cv2

    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except cv2.error as exc:
        raise FileFormatError(f"camera file {str(path)!r} is not a readable OpenCV FileStorage file: "
                              f"{str(exc).strip().splitlines()[-1]}") from None
    if not fs.isOpened():
        raise FileFormatError(f"camera file {str(path)!r} is not a readable OpenCV FileStorage file")

    def mat(name):
        node = fs.getNode(name)
        return None if node.empty() else node.mat()

    def num(name, default=0):
        node = fs.getNode(name)
        return default if node.empty() else int(node.real())

    try:
        count = num("camera_count", 0)
        cams: list[Camera] = []
        if count:
            for i in range(count):
                K = mat(f"camera_{i}_K")
                if K is None:
                    raise FileFormatError(f"camera file {str(path)!r}: camera_{i}_K is missing")
                cams.append(Camera.from_opencv(K, mat(f"camera_{i}_dist"), mat(f"camera_{i}_rvec"),
                                               mat(f"camera_{i}_tvec"),
                                               (num(f"camera_{i}_image_width"), num(f"camera_{i}_image_height"))))
        elif mat("camera_matrix") is not None:
            dist = mat("distortion_coefficients")
            cams.append(Camera.from_opencv(mat("camera_matrix"), np.zeros(5) if dist is None else dist,
                                           np.zeros(3), np.zeros(3), (num("image_width"), num("image_height"))))
        elif mat("M1") is not None:
            size = (num("image_width"), num("image_height"))
            cams.append(Camera.from_opencv(mat("M1"), mat("D1"), np.zeros(3), np.zeros(3), size))
            if mat("M2") is not None:
                R, T = mat("R"), mat("T")
                rvec = np.zeros(3) if R is None else rotation_to_rvec(R)
                cams.append(Camera.from_opencv(mat("M2"), mat("D2"), rvec, np.zeros(3) if T is None else T, size))
        else:
            raise FileFormatError(f"camera file {str(path)!r}: no camera found (expected camera_count, "
                                  "camera_matrix or M1)")
    except InputError as exc:
        if isinstance(exc, FileFormatError):
            raise
        raise FileFormatError(f"camera file {str(path)!r}: {exc}") from None
    finally:
        fs.release()
    return cams
