"""Synthetic images with known truth: targets rendered into frames (the corner model the
tracker fits, or an optical image formation that differs from it), calibration boards, and
textured surfaces (speckle, stripes) deformed by a displacement field. Re-exported by
:mod:`vgjax.simulate`, where the experiments that feed them live.
"""

from __future__ import annotations


import cv2
import jax
import jax.numpy as jnp
import jax.scipy.special
import numpy as np

from vgjax import validation
from vgjax.camera import Camera
from vgjax.errors import InputError
from vgjax.io import Video
from vgjax.joint.motion import motion

__all__ = ["render_corners", "render_corners_optical", "render_dots", "RenderedVideo", "render", "render_board", "SurfaceVideo", "render_surface"]


def _erf(x):
    return np.asarray(jax.scipy.special.erf(jnp.asarray(x)))


def render_corners(shape, uv, *, angles=0.0, contrast: float = 100.0, background: float = 50.0,
                   blur_px: float = 0.8, noise: float = 0.0, radius_px: float | None = None,
                   seed: int = 0) -> np.ndarray:
    """An image of checkerboard corners (X-junctions) at known subpixel positions.

    Each corner is the meeting point of two dark and two bright quadrants, rotated by its
    angle, seen through a Gaussian blur of ``blur_px`` (the optics): the blurred corner
    has the closed form ``background + contrast (1 + erf(x'/√2s) erf(y'/√2s)) / 2`` in the
    corner's rotated coordinates, so the truth is exact. Each pixel takes its nearest
    corner's pattern; with ``radius_px`` each pattern is exact out to that radius and
    fades smoothly (over 2.5 px) to the mean grey level beyond it, so that no spurious
    junctions appear where neighbouring patterns meet.

    Args:
        shape: ``(H, W)`` px.
        uv: ``(N, 2)`` corner positions ``(u, v)``, px (pixel centres at integers).
        angles: rotation of each corner's quadrants, rad (scalar or ``(N,)``).
        contrast: grey levels between the dark and bright quadrants.
        background: grey level of the dark quadrants.
        blur_px: standard deviation of the Gaussian blur, px.
        noise: standard deviation of additive Gaussian noise, grey levels.

    Returns:
        ``(H, W)`` float64 image.
    """
    H, W = (int(s) for s in shape)
    uv = np.atleast_2d(np.asarray(uv, dtype=np.float64))
    angles = np.broadcast_to(np.asarray(angles, dtype=np.float64), (uv.shape[0],))
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    d2 = (u[None] - uv[:, 0, None, None]) ** 2 + (v[None] - uv[:, 1, None, None]) ** 2
    nearest = np.argmin(d2, axis=0)
    du, dv = u - uv[nearest, 0], v - uv[nearest, 1]
    c, s = np.cos(angles[nearest]), np.sin(angles[nearest])
    x, y = c * du + s * dv, -s * du + c * dv
    k = 1.0 / (np.sqrt(2.0) * blur_px)
    pattern = 0.5 * _erf(k * x) * _erf(k * y)
    if radius_px is not None:
        t = np.clip((np.sqrt(d2.min(axis=0)) - radius_px) / 2.5, 0.0, 1.0)
        pattern = pattern * 0.5 * (1.0 + np.cos(np.pi * t))
    img = background + contrast * (0.5 + pattern)
    if noise:
        img = img + noise * np.random.default_rng(seed).standard_normal(img.shape)
    return img


def _sharp_checker(du, dv, angle, radius_px):
    """A printed checker corner's pattern in [-0.5, 0.5] at offsets ``(du, dv)`` px from the
    corner (a sharp step between the quadrants), faded to 0 over 2.5 px beyond ``radius_px``."""
    c, s = np.cos(angle), np.sin(angle)
    pattern = 0.5 * np.sign(c * du + s * dv) * np.sign(-s * du + c * dv)
    if radius_px is not None:
        t = np.clip((np.sqrt(du**2 + dv**2) - radius_px) / 2.5, 0.0, 1.0)
        pattern = pattern * 0.5 * (1.0 + np.cos(np.pi * t))
    return pattern


#: Above this many electrons a pixel's photon count is drawn from the normal law of the same
#: mean and variance (the Poisson law's relative skew there is below 3 %); below, from Poisson.
_POISSON_NORMAL_E = 1000.0


def _sensor(ideal, rng, electrons_per_dn, read_noise_e, bit_depth):
    """Photon (Poisson) and read noise on an ideal image (DN), then quantisation to ``bit_depth`` bits."""
    lam = np.maximum(ideal, 0.0) * electrons_per_dn
    electrons = lam + np.sqrt(lam) * rng.standard_normal(lam.shape)
    low = lam < _POISSON_NORMAL_E
    if low.any():
        electrons[low] = rng.poisson(lam[low])
    electrons += read_noise_e * rng.standard_normal(lam.shape)
    return np.clip(np.round(electrons / electrons_per_dn), 0, 2 ** int(bit_depth) - 1)


def render_corners_optical(shape, uv, *, angles=0.0, contrast: float = 2000.0, background: float = 400.0,
                           psf_px: float = 0.8, supersample: int = 8, electrons_per_dn: float = 2.0,
                           read_noise_e: float = 6.0, bit_depth: int = 12, radius_px: float | None = None,
                           seed: int = 0) -> np.ndarray:
    """Checkerboard corners through another image formation than :func:`render_corners`.

    What :func:`vgjax.tracking.detect.refine_corners` fits is :func:`render_corners`'s model: an
    erf x erf X-junction point-sampled at pixel centres. Accuracy measured on those images is
    model-matched. This renderer forms the image another way, as a camera does:

    1. a sharp printed checker (a step between dark and bright, no blur), sampled on a
       ``supersample x supersample`` grid inside every pixel;
    2. a Gaussian lens PSF of standard deviation ``psf_px`` applied on that fine grid;
    3. area integration over each pixel (the mean of its sub-samples: a box pixel);
    4. photon (Poisson) noise on the electrons, ``electrons_per_dn`` per grey level, and
       Gaussian read noise of ``read_noise_e`` electrons;
    5. quantisation to ``bit_depth`` bits (rounded, clipped to ``[0, 2^bits - 1]``).

    The truth is exact: corner ``k`` is at ``uv[k]`` (pixel centres at integers).

    Args:
        shape: ``(H, W)`` px.
        uv: ``(N, 2)`` corner positions ``(u, v)``, px.
        angles: rotation of each corner's quadrants, rad (scalar or ``(N,)``).
        contrast: grey levels (DN) between the dark and bright quadrants.
        background: grey level (DN) of the dark quadrants.
        psf_px: standard deviation of the Gaussian PSF, px (0: a perfect lens).
        supersample: sub-samples per pixel side (at least 8 for area integration).
        electrons_per_dn: conversion gain, e-/DN (photon noise: ``sqrt(DN / gain)`` DN).
        read_noise_e: read noise, electrons (std).
        bit_depth: ADC bits (8 to 16).
        radius_px: as in :func:`render_corners` (patterns fade to grey beyond it).
        seed: noise seed.

    Returns:
        ``(H, W)`` float64 image of integer grey levels.
    """
    H, W = (int(v) for v in shape)
    S = int(supersample)
    if S < 1 or not 8 <= int(bit_depth) <= 16 or electrons_per_dn <= 0 or read_noise_e < 0 or psf_px < 0:
        raise InputError("render_corners_optical: supersample >= 1, bit_depth in 8..16, electrons_per_dn > 0, "
                         f"read_noise_e >= 0 and psf_px >= 0 required, got {S}, {bit_depth}, {electrons_per_dn}, "
                         f"{read_noise_e}, {psf_px}")
    uv = np.atleast_2d(np.asarray(uv, dtype=np.float64))
    angles = np.broadcast_to(np.asarray(angles, dtype=np.float64), (uv.shape[0],))
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    d2 = (u[None] - uv[:, 0, None, None]) ** 2 + (v[None] - uv[:, 1, None, None]) ** 2
    nearest = np.repeat(np.repeat(np.argmin(d2, axis=0), S, axis=0), S, axis=1)  # per pixel, on the fine grid
    vf, uf = np.meshgrid((np.arange(H * S) + 0.5) / S - 0.5, (np.arange(W * S) + 0.5) / S - 0.5,
                         indexing="ij")  # sub-sample centres, px
    pattern = _sharp_checker(uf - uv[nearest, 0], vf - uv[nearest, 1], angles[nearest], radius_px)
    if psf_px > 0:
        pattern = cv2.GaussianBlur(pattern, (0, 0), sigmaX=psf_px * S, sigmaY=psf_px * S,
                                   borderType=cv2.BORDER_REFLECT)
    ideal = background + contrast * (0.5 + pattern.reshape(H, S, W, S).mean(axis=(1, 3)))
    return _sensor(ideal, np.random.default_rng(seed), electrons_per_dn, read_noise_e, bit_depth)


def render_dots(shape, uv, *, radius_px: float = 3.0, contrast: float = 100.0, background: float = 50.0,
                blur_px: float = 0.8, noise: float = 0.0, seed: int = 0) -> np.ndarray:
    """An image of bright circular dots at known subpixel centres, blurred by
    ``blur_px`` (``background + contrast (1 - erf((r - R)/√2s)) / 2``, radially symmetric
    about each centre, so the centroid is exact). Arguments as :func:`render_corners`."""
    H, W = (int(s) for s in shape)
    uv = np.atleast_2d(np.asarray(uv, dtype=np.float64))
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    img = np.full((H, W), float(background))
    for cu, cv in uv:
        r = np.hypot(u - cu, v - cv)
        img += contrast * 0.5 * (1.0 - _erf((r - radius_px) / (np.sqrt(2.0) * blur_px)))
    if noise:
        img = img + noise * np.random.default_rng(seed).standard_normal(img.shape)
    return img


class RenderedVideo(Video):
    """Frames of one camera of an :class:`Experiment`, rendered on access (see :func:`render`).

    Attributes (besides :class:`vgjax.io.Video`'s): uv_true ``(T, P, 2)`` the exact target
    pixels of every frame, px; angles ``(P,)`` checker orientation of each target, rad.
    """

    def __init__(self, uv_true, visible, *, fs, image_size, kind, angles, contrast, background, blur_px, noise,
                 radius_px, vignetting, bit_depth, seed, name, formation="model", supersample=8,
                 electrons_per_dn=2.0, read_noise_e=6.0):
        self.uv_true, self.visible, self.angles = uv_true, visible, angles
        self.kind, self.contrast, self.background, self.blur_px = kind, contrast, background, blur_px
        self.noise, self.radius_px, self.vignetting, self.seed = noise, radius_px, vignetting, seed
        self.path, self.fs, self.bit_depth = name, float(fs), int(bit_depth)
        self.shape = (int(image_size[1]), int(image_size[0]))
        self.dtype = np.dtype(np.uint8 if bit_depth <= 8 else np.uint16)
        self.formation, self.supersample = formation, int(supersample)
        self.electrons_per_dn, self.read_noise_e = float(electrons_per_dn), float(read_noise_e)
        self.meta = {"kind": kind, "contrast": contrast, "background": background, "blur_px": blur_px,
                     "noise": noise, "vignetting": vignetting, "formation": formation}
        H, W = self.shape
        half = int(np.ceil(radius_px + 2.5 + 4 * blur_px)) if kind == "corner" else int(np.ceil(radius_px + 4 * blur_px))
        self._offsets = np.arange(-half, half + 1, dtype=np.float64)
        v, u = np.mgrid[0:H, 0:W].astype(np.float64)
        r2 = ((u - (W - 1) / 2) ** 2 + (v - (H - 1) / 2) ** 2) / (((W - 1) / 2) ** 2 + ((H - 1) / 2) ** 2)
        self._gain = 1.0 - vignetting * r2  # radial fall-off of the illumination (cos^4-like, to 2nd order)

    def __len__(self) -> int:
        return self.uv_true.shape[0]

    def _frame(self, i: int) -> np.ndarray:
        H, W = self.shape
        img = np.full((H, W), self.background + 0.5 * self.contrast)  # the mean grey level of every pattern
        uv = self.uv_true[i]
        show = self.visible[i] & np.all(np.isfinite(uv), axis=1)
        corner = np.round(uv[show]).astype(int)
        du = corner[:, 0, None] + self._offsets[None] - uv[show, 0, None]  # (P, S) pixel u - target u
        dv = corner[:, 1, None] + self._offsets[None] - uv[show, 1, None]
        x, y = du[:, None, :], dv[:, :, None]  # (P, S, S) as (row v, column u)
        s2 = np.sqrt(2.0) * self.blur_px
        if self.formation == "optical":
            patch = self.contrast * self._optical_patches(du, dv, self.angles[show])
        elif self.kind == "corner":
            c, s = np.cos(self.angles[show])[:, None, None], np.sin(self.angles[show])[:, None, None]
            xr, yr = c * x + s * y, -s * x + c * y
            pattern = 0.5 * _erf(xr / s2) * _erf(yr / s2)
            t = np.clip((np.hypot(x, y) - self.radius_px) / 2.5, 0.0, 1.0)
            patch = self.contrast * pattern * 0.5 * (1.0 + np.cos(np.pi * t))
        else:
            patch = self.contrast * (0.5 * (1.0 - _erf((np.hypot(x, y) - self.radius_px) / s2)) - 0.5)
        S = len(self._offsets)
        for k, (cu, cv) in enumerate(corner):  # add each target's window (clipped at the borders)
            u0, v0 = cu - S // 2, cv - S // 2
            a, b = max(0, -v0), max(0, -u0)
            e, f = min(S, H - v0), min(S, W - u0)
            if a < e and b < f:
                img[v0 + a:v0 + e, u0 + b:u0 + f] += patch[k, a:e, b:f]
        img *= self._gain
        rng = np.random.default_rng((self.seed, i))
        if self.formation == "optical":
            return _sensor(img, rng, self.electrons_per_dn, self.read_noise_e, self.bit_depth).astype(self.dtype)
        if self.noise:
            img += self.noise * rng.standard_normal(img.shape)
        return np.clip(np.round(img), 0, 2**self.bit_depth - 1).astype(self.dtype)

    def _optical_patches(self, du, dv, angles):
        """Corner windows ``(P, S, S)`` in [-0.5, 0.5] through :func:`render_corners_optical`'s image
        formation: the sharp checker on a ``supersample``-fold grid, the lens PSF (std ``blur_px``) on
        that grid, then the mean over each pixel; ``du``, ``dv`` ``(P, S)`` pixel offsets from the corner."""
        n = self.supersample
        sub = (np.arange(n) + 0.5) / n - 0.5  # sub-sample offsets inside a pixel
        fu = (du[:, :, None] + sub).reshape(du.shape[0], -1).astype(np.float32)  # (P, S n)
        fv = (dv[:, :, None] + sub).reshape(dv.shape[0], -1).astype(np.float32)
        out = []
        for k in range(du.shape[0]):
            fine = _sharp_checker(fu[k][None, :], fv[k][:, None], np.float32(angles[k]), np.float32(self.radius_px))
            if self.blur_px > 0:
                fine = cv2.GaussianBlur(fine, (0, 0), sigmaX=self.blur_px * n, sigmaY=self.blur_px * n,
                                        borderType=cv2.BORDER_CONSTANT)
            m = du.shape[1]
            out.append(fine.reshape(m, n, m, n).mean(axis=(1, 3)))
        return np.asarray(out, dtype=np.float64).reshape(du.shape[0], du.shape[1], du.shape[1])


def render(experiment, camera: int = 0, *, kind: str = "corner", contrast: float = 2000.0,
           background: float = 1000.0, blur_px: float = 0.8, noise: float = 20.0, radius_px: float = 8.0,
           vignetting: float = 0.0, bit_depth: int = 12, angles=None, seed: int = 0, formation: str = "model",
           supersample: int = 8, electrons_per_dn: float = 2.0, read_noise_e: float = 6.0) -> RenderedVideo:
    """Render one camera's view of a simulated experiment, lazily frame by frame.

    Each target is drawn at its exact projected position (the noise-free motion of the
    experiment's truth, at the camera's own sampling times), as a blurred checkerboard
    corner (:func:`render_corners`, fading to the mean grey level beyond ``radius_px``) or
    a bright dot of radius ``radius_px`` (:func:`render_dots`); targets the experiment
    marks missing in this camera (``missing``, ``occlusions``) are not drawn, so a
    tracker loses and re-acquires them as it would on footage. Then vignetting, Gaussian
    image noise and quantisation to ``bit_depth`` bits. The pixel noise of ``experiment.uv``
    is not used: the noise comes from the image.

    Args:
        experiment: from :func:`experiment` or :func:`antenna`.
        camera: index of the camera.
        kind: ``"corner"`` or ``"dot"``.
        contrast: grey levels from dark to bright (bright = background + contrast).
        background: grey level of the dark quadrants.
        blur_px: Gaussian blur of the optics, px.
        noise: image noise, grey levels (std).
        radius_px: corner pattern radius or dot radius, px.
        vignetting: relative brightness loss at the image corners (0 = none, 0.3 = 30 %).
        bit_depth: bits per pixel, 1..16 (uint8 up to 8, else uint16); the defaults
            (background 1000, contrast 2000, noise 20: 1 % of the contrast) suit 12 bits.
        angles: ``(P,)`` corner orientations, rad (default: fixed pseudo-random per target).
        seed: noise seed (frame ``i`` uses ``(seed, i)``: frames are reproducible in any order).
        formation: ``"model"`` (default): the blurred erf x erf corner point-sampled at
            pixel centres, the model :func:`vgjax.tracking.detect.refine_corners` fits (accuracy
            measured on it is model-matched), plus Gaussian noise ``noise``. ``"optical"``
            (corners only): another image formation, as :func:`render_corners_optical` —
            a sharp printed checker on a ``supersample``-fold grid per pixel side, a
            Gaussian PSF of std ``blur_px``, area integration over each pixel, then photon
            noise (``electrons_per_dn`` e-/DN) and read noise (``read_noise_e`` e-) instead
            of ``noise``, and quantisation.

    Returns:
        :class:`RenderedVideo`, a :class:`vgjax.io.Video` (``len``, ``video[i]``, ``fs``,
        ``chunks``), with the exact positions in ``uv_true``.
    """
    from vgjax.simulate import Experiment  # the experiments import this module

    if not isinstance(experiment, Experiment):
        raise InputError("experiment must be a vgjax.simulate.Experiment (from simulate.experiment or antenna)")
    C = len(experiment.cameras)
    if not (isinstance(camera, (int, np.integer)) and 0 <= camera < C):
        raise InputError(f"camera must be an index in [0, {C}), got {camera!r}")
    if kind not in ("corner", "dot"):
        raise InputError(f"kind must be 'corner' or 'dot', got {kind!r}")
    if formation not in ("model", "optical"):
        raise InputError(f"formation must be 'model' or 'optical', got {formation!r}")
    if formation == "optical" and (kind != "corner" or int(supersample) < 1 or electrons_per_dn <= 0
                                   or read_noise_e < 0):
        raise InputError("formation='optical' renders corners with supersample >= 1, electrons_per_dn > 0 and "
                         f"read_noise_e >= 0; got kind {kind!r}, {supersample}, {electrons_per_dn}, {read_noise_e}")
    if not (isinstance(bit_depth, (int, np.integer)) and 1 <= bit_depth <= 16):
        raise InputError(f"bit_depth must be an integer in [1, 16], got {bit_depth!r}")
    for name, value in (("contrast", contrast), ("blur_px", blur_px), ("radius_px", radius_px)):
        validation.positive(name, value)
    for name, value in (("background", background), ("noise", noise), ("vignetting", vignetting)):
        validation.nonnegative(name, value)
    if vignetting >= 1:
        raise InputError(f"vignetting must be a fraction in [0, 1), got {vignetting}")
    if background + contrast > 2**bit_depth - 1:
        raise InputError(f"background + contrast = {background + contrast:g} saturates {bit_depth}-bit frames "
                         f"(at most {2**bit_depth - 1}); lower them or raise bit_depth")
    cam = experiment.cameras[camera]
    if cam.image_size == (0, 0):
        raise InputError(f"camera {camera} has no image_size: give the cameras (width, height) to render them")
    tr = experiment.truth
    t = tr.time + tr.time_offsets[camera]
    X = np.asarray(motion(tr.X0, tr.frequency, tr.damping, tr.shapes, jnp.asarray(t)))
    uv_true = np.asarray(cam.project(X))
    P = uv_true.shape[1]
    if angles is None:
        angles = np.random.default_rng(12345).uniform(0.2, 1.3, P)
    angles = np.broadcast_to(np.asarray(angles, dtype=np.float64), (P,)).copy()
    visible = np.isfinite(experiment.uv[camera, :, :, 0])
    return RenderedVideo(uv_true, visible, fs=experiment.fs, image_size=cam.image_size, kind=kind, angles=angles,
                         contrast=float(contrast), background=float(background), blur_px=float(blur_px),
                         noise=float(noise), radius_px=float(radius_px), vignetting=float(vignetting),
                         bit_depth=int(bit_depth), seed=seed, name=f"rendered camera {camera}", formation=formation,
                         supersample=int(supersample), electrons_per_dn=float(electrons_per_dn),
                         read_noise_e=float(read_noise_e))


def render_board(camera: Camera, R, t, *, board=(9, 6), square: float = 60.0, blur_px: float = 0.7,
                 noise: float = 2.0, seed: int = 0) -> np.ndarray:
    """An 8-bit image of a chessboard in pose ``(R, t)`` (board → world) seen by ``camera``.

    The board has ``board = (columns, rows)`` inner corners of ``square`` mm squares, the
    first inner corner at the board origin (OpenCV's object-point order), a white margin
    of one square, on a grey background. Each pixel centre is traced to the board plane
    (the camera's distortion included), the checker pattern is smoothed over
    ``blur_px`` (anti-aliasing and optics) and Gaussian noise of ``noise`` grey levels added.
    """
    W, H = camera.image_size
    cols, rows = (int(v) for v in board)
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    x, y = (np.asarray(a) for a in camera.pixels_to_normalized(jnp.asarray(u), jnp.asarray(v)))
    Rw = np.asarray(camera.R) @ np.asarray(R)  # board -> camera
    tw = np.asarray(camera.R) @ np.asarray(t) + np.asarray(camera.tvec)
    n = Rw[:, 2]  # board normal in the camera frame; the ray (x, y, 1) meets the board at depth * (x, y, 1)
    depth = (n @ tw) / (n[0] * x + n[1] * y + n[2])
    P = depth[..., None] * np.stack([x, y, np.ones_like(x)], -1) - tw
    bx, by = P @ Rw[:, 0], P @ Rw[:, 1]  # board coordinates, mm
    mm_per_px = np.median(np.abs(depth)) / float(np.asarray(camera.K)[0, 0])
    k = 1.0 / (np.sqrt(2.0) * blur_px * mm_per_px)
    def wave(c):  # +-1 square wave of period 2 squares, edges at whole squares, smoothed near them
        return _erf(k * square / np.pi * np.sin(np.pi * c / square))
    checker = 0.5 + 0.5 * wave(bx) * wave(by)
    inside = (bx > -square) & (bx < cols * square) & (by > -square) & (by < rows * square)
    margin = (bx > -2 * square) & (bx < (cols + 1) * square) & (by > -2 * square) & (by < (rows + 1) * square)
    img = np.where(inside, 30.0 + 190.0 * checker, np.where(margin, 220.0, 110.0))
    img = np.where(depth > 0, img, 110.0)
    img = img + noise * np.random.default_rng(seed).standard_normal(img.shape)
    return np.clip(np.round(img), 0, 255).astype(np.uint8)


def _texture(pattern: str, size_mm, texel_mm: float, feature_mm: float, rng) -> np.ndarray:
    """A ``(rows, cols)`` float32 raster in [0, 1] of a printed pattern on a plate of
    ``size_mm = (width, height)``: ``"speckle"`` (random black disks of diameter
    ``feature_mm`` on white, half covered) or ``"stripes"`` (sharp black/white stripes along
    x, period ``2 feature_mm``)."""
    cols, rows = (int(np.ceil(s / texel_mm)) + 1 for s in size_mm)
    if pattern == "stripes":
        y = (np.arange(rows) + 0.5) * texel_mm
        line = (np.floor(y / feature_mm) % 2).astype(np.float32)
        return np.repeat(line[:, None], cols, axis=1)
    img = np.ones((rows, cols), np.float32)
    r = 0.5 * feature_mm / texel_mm
    n = int(0.7 * rows * cols / (np.pi * r * r))  # 1 - exp(-0.7) = half the plate dark
    for x, y in zip(rng.uniform(0, cols, n), rng.uniform(0, rows, n)):
        cv2.circle(img, (int(x * 16), int(y * 16)), int(r * 16), 0.0, -1, lineType=cv2.LINE_AA, shift=4)
    return img


def _linear_weights(p):
    """Linear interpolation from the values at pixel centres ``-1, 0, ..., N`` (index ``j + 1``
    for centre ``j``) to the positions ``p`` (px, ``-1 <= p < N``): ``(index, weight)``, the value
    at ``p`` is ``(1 - weight) v[index] + weight v[index + 1]``."""
    j = np.floor(p)
    return j.astype(int) + 1, p - j


class SurfaceVideo(Video):
    """Frames of a textured plate (plane ``z = 0`` of the world, ``0 <= x <= width``,
    ``0 <= y <= height`` mm) deforming by a displacement field, seen by one camera; rendered
    on access by an image formation unlike the trackers' (see :func:`render_surface`).

    :meth:`true_positions` gives the exact pixel track of the material points seen at given
    pixels of the first frame.
    """

    def __init__(self, camera: Camera, displacement, *, n_frames, fs, pattern, size_mm, feature_mm, texel_mm,
                 contrast, background, psf_px, supersample, electrons_per_dn, read_noise_e, bit_depth, seed):
        self.camera, self.displacement = camera, displacement
        self.n_frames, self.fs, self.bit_depth = int(n_frames), float(fs), int(bit_depth)
        self.path = f"rendered {pattern} surface"
        W, H = camera.image_size
        self.shape = (int(H), int(W))
        self.dtype = np.dtype(np.uint8 if bit_depth <= 8 else np.uint16)
        self.size_mm, self.texel_mm = tuple(float(s) for s in size_mm), float(texel_mm)
        self.contrast, self.background, self.psf_px = float(contrast), float(background), float(psf_px)
        self.n, self.seed = int(supersample), seed
        self.electrons_per_dn, self.read_noise_e = float(electrons_per_dn), float(read_noise_e)
        self.meta = {"pattern": pattern, "size_mm": self.size_mm, "feature_mm": feature_mm, "psf_px": psf_px,
                     "supersample": self.n, "electrons_per_dn": electrons_per_dn, "read_noise_e": read_noise_e}
        self.texture = _texture(pattern, self.size_mm, self.texel_mm, float(feature_mm), np.random.default_rng(seed))
        n = self.n
        sub = self._supersample_axes()
        rays = self._supersample_rays()
        # the ray-plate intersection is solved at the pixel centres (and a ring of one pixel
        # around them) and its offset from the undeformed plate interpolated bilinearly to the
        # supersamples: the displacement field is smooth over a pixel, and the fixed point on
        # every ray cost 16x the evaluations of it (90 % of a frame's time at 4x4 rays per pixel)
        uc, vc = np.meshgrid(np.arange(-1.0, W + 1), np.arange(-1.0, H + 1))
        self._pixel_rays = self._rays_of(np.stack([uc.ravel(), vc.ravel()], axis=1))
        self._to_rays = tuple(_linear_weights(p.astype(np.float32)) for p in sub)
        self._ray_texels = (rays[0] / self.texel_mm - 0.5).astype(np.float32).reshape(H * n, W * n, 2)
        # band-limit the printed pattern to the rays' spacing on the plate before sampling it (part of
        # the lens blur, taken out of the PSF applied after): a sharp pattern sampled at 1/n px aliases,
        # and its image then moves in steps (on stripes, motion under ~0.02 px came out 1.5x too large)
        s = self._material(tuple(a[[0, 1, W * n]] for a in rays), 0.0)
        ray_mm = 0.5 * (np.linalg.norm(s[1] - s[0]) + np.linalg.norm(s[2] - s[0]))
        pre_px = min(3.0 / n, self.psf_px)  # three ray spacings, px
        self._psf_after_px = float(np.sqrt(max(self.psf_px**2 - pre_px**2, 0.0)))
        if pre_px > 0:
            sigma = pre_px * n * ray_mm / self.texel_mm  # texels
            self.texture = cv2.GaussianBlur(self.texture, (0, 0), sigmaX=sigma, sigmaY=sigma,
                                            borderType=cv2.BORDER_REPLICATE)

    def __len__(self) -> int:
        return self.n_frames

    def _supersample_axes(self):
        """The supersamples' pixel coordinates along ``u`` ``(W n,)`` and ``v`` ``(H n,)``, px."""
        (H, W), n = self.shape, self.n
        return (np.arange(W * n) + 0.5) / n - 0.5, (np.arange(H * n) + 0.5) / n - 0.5

    def _supersample_rays(self):
        """The ``supersample²`` rays of every pixel (row-major over the ``(H n, W n)`` grid), as
        :meth:`_rays_of` gives them."""
        uu, vv = np.meshgrid(*self._supersample_axes())
        return self._rays_of(np.stack([uu.ravel(), vv.ravel()], axis=1))

    def _rays_of(self, uv):
        """The rays of pixels ``uv (N, 2)`` (lens distortion removed) against the plate's plane:
        ``(flat (N, 2) mm, slope (N, 2))``, the ray meets the plane ``z = h`` at ``flat + h slope``."""
        cam = self.camera
        x, y = (np.asarray(a) for a in cam.pixels_to_normalized(jnp.asarray(uv[:, 0]), jnp.asarray(uv[:, 1])))
        R = np.asarray(cam.R)
        origin, rays = -R.T @ np.asarray(cam.tvec), np.stack([x, y, np.ones_like(x)], axis=1) @ R
        slope = rays[:, :2] / rays[:, 2:3]
        return origin[None, :2] - origin[2] * slope, slope

    def _material(self, rays, t: float, iterations: int = 4):
        """Plate coordinates ``(N, 2)`` mm of the material seen along each ray ``(flat, slope)``
        (:meth:`_rays_of`) at time ``t``: the fixed point of ``s = (ray ∩ {z = u_z(s)}) - u_xy(s)``."""
        flat, slope = rays
        s = flat
        for _ in range(iterations):
            u = np.asarray(self.displacement(s, t), dtype=np.float64)
            s = flat + u[:, 2:3] * slope - u[:, :2]
        return s

    def _texel_maps(self, t: float) -> np.ndarray:
        """``(H n, W n, 2)`` float32 texture coordinates (texels) seen by each ray at time ``t``:
        the offsets from the undeformed plate solved at the pixel centres, interpolated to the rays."""
        H, W = self.shape
        offset = self._material(self._pixel_rays, t) - self._pixel_rays[0]
        offset = (offset / self.texel_mm).astype(np.float32).reshape(H + 2, W + 2, 2)
        (iu, wu), (iv, wv) = self._to_rays
        offset = offset[:, iu] * (1 - wu)[:, None] + offset[:, iu + 1] * wu[:, None]  # along u: (H + 2, W n, 2)
        maps = offset[iv] * (1 - wv)[:, None, None] + offset[iv + 1] * wv[:, None, None]  # along v: (H n, W n, 2)
        return maps + self._ray_texels

    def ideal(self, i: int) -> np.ndarray:
        """Frame ``i`` before the sensor: ``(H, W)`` float64 mean grey levels, DN."""
        H, W = self.shape
        n = self.n
        maps = self._texel_maps(i / self.fs)
        fine = cv2.remap(self.texture, maps[..., 0], maps[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        if self._psf_after_px > 0:
            fine = cv2.GaussianBlur(fine, (0, 0), sigmaX=self._psf_after_px * n, sigmaY=self._psf_after_px * n)
        grey = fine.reshape(H, n, W, n).mean(axis=(1, 3), dtype=np.float64)
        return self.background + self.contrast * grey

    def _frame(self, i: int) -> np.ndarray:
        rng = np.random.default_rng((self.seed, i))
        return _sensor(self.ideal(i), rng, self.electrons_per_dn, self.read_noise_e, self.bit_depth).astype(self.dtype)

    def noise_variance(self, i: int = 0) -> np.ndarray:
        """``(H, W)`` variance of frame ``i``'s noise, DN² (photon + read noise + quantisation)."""
        g = self.electrons_per_dn
        return np.maximum(self.ideal(i), 0.0) / g + (self.read_noise_e / g) ** 2 + 1.0 / 12.0

    def true_positions(self, uv0) -> np.ndarray:
        """``(T, P, 2)`` exact pixels of the material points seen at ``uv0 (P, 2)`` in frame 0, px."""
        uv0 = np.asarray(uv0, dtype=np.float64).reshape(-1, 2)
        s0 = self._material(self._rays_of(uv0), 0.0, iterations=12)
        out = np.empty((len(self), len(uv0), 2))
        for i in range(len(self)):
            u = np.asarray(self.displacement(s0, i / self.fs), dtype=np.float64)
            out[i] = np.asarray(self.camera.project(np.c_[s0 + u[:, :2], u[:, 2]]))
        return out


def render_surface(camera: Camera, displacement, n_frames: int, fs: float, *, pattern: str = "speckle",
                   size_mm=(400.0, 100.0), feature_mm: float = 3.0, texel_mm: float | None = None,
                   contrast: float = 2400.0, background: float = 300.0, psf_px: float = 0.8, supersample: int = 4,
                   electrons_per_dn: float = 2.0, read_noise_e: float = 6.0, bit_depth: int = 12,
                   seed: int = 0) -> SurfaceVideo:
    """A video of a speckled or striped plate that deforms, with known motion: the image
    formation is not a subset translation (the trackers' model) — a perspective camera, a
    surface that bends and strains, each pixel the mean of ``supersample²`` rays through a
    Gaussian lens PSF, photon and read noise, quantisation (as :func:`render_corners_optical`).
    Where each ray meets the deformed plate is solved at the pixel centres and interpolated
    linearly to the rays, so ``displacement`` should be smooth over a pixel (the rays' texture
    coordinates are then within 1e-3 texel of a solve on every ray: ``tests/test_simulate.py``).
    Part of the PSF (up to three ray spacings) band-limits the printed pattern before the rays
    sample it, the rest blurs the sampled image: a sharp pattern sampled at ``1/supersample`` px
    aliases and its image moves in steps (stripes moved 1.6x too far at 0.01 px without it;
    with it, within 1.5 % from 0.005 to 0.3 px: ``tests/test_fullfield.py``).

    Args:
        camera: the :class:`vgjax.Camera` that films the plate (its ``image_size`` is the frame size).
        displacement: ``f(s (N, 2) mm, t s) -> (N, 3) mm``: the displacement of the plate's
            material point ``s = (x, y)`` at time ``t`` (in-plane x, y and out-of-plane z).
        n_frames: frames.
        fs: frame rate, Hz.
        pattern: ``"speckle"`` (random black disks of diameter ``feature_mm``) or
            ``"stripes"`` (black/white stripes along x, ``feature_mm`` wide).
        size_mm: plate ``(width, height)``, mm.
        texel_mm: the pattern's raster step, mm (default ``feature_mm / 8``).
        contrast: white minus black, mean grey levels, DN.
        background: black's mean grey level, DN.
        psf_px: the lens PSF's standard deviation, px.
        supersample: rays per pixel along each axis.
        electrons_per_dn: the sensor's gain, e⁻ per DN (as :func:`render_corners_optical`).
        read_noise_e: read noise, e⁻.
        bit_depth: bits per pixel.
        seed: the pattern's and the noise's seed.

    Returns:
        :class:`SurfaceVideo` (a :class:`vgjax.io.Video`).
    """
    if pattern not in ("speckle", "stripes"):
        raise InputError(f"pattern must be 'speckle' or 'stripes', got {pattern!r}")
    if not callable(displacement):
        raise InputError("displacement must be a function f(s (N, 2) mm, t s) -> (N, 3) mm")
    if not isinstance(camera, Camera) or tuple(camera.image_size) == (0, 0):
        raise InputError("camera must be a vgjax.Camera with its image_size set")
    feature_mm = validation.positive("feature_mm", feature_mm)
    texel_mm = feature_mm / 8 if texel_mm is None else validation.positive("texel_mm", texel_mm)
    return SurfaceVideo(camera, displacement, n_frames=validation.positive("n_frames", n_frames, integer=True),
                        fs=validation.positive("fs", fs), pattern=pattern, size_mm=size_mm, feature_mm=feature_mm,
                        texel_mm=texel_mm, contrast=contrast, background=background,
                        psf_px=validation.nonnegative("psf_px", psf_px),
                        supersample=validation.positive("supersample", supersample, integer=True),
                        electrons_per_dn=validation.positive("electrons_per_dn", electrons_per_dn),
                        read_noise_e=validation.nonnegative("read_noise_e", read_noise_e),
                        bit_depth=validation.positive("bit_depth", bit_depth, integer=True), seed=seed)
