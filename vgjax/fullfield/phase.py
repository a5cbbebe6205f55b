"""Dense displacement from local phase: a displacement at every pixel of a video.

Each frame is filtered by a bank of complex Gabor (quadrature) filters at one scale and
``orientations`` directions (Fleet & Jepson 1990; the phase-based motion processing of
Wadhwa et al. 2013). At a pixel, the filter of the largest amplitude in the reference
frame is kept; its local phase ``phi(x, t)`` moves with the image, so a displacement ``u``
changes it by ``-grad(phi0) . u``. The displacement along ``grad(phi0)`` (the pixel's
dominant orientation) is then ``d = -(phi_t - phi_0) / |grad(phi0)|`` with the spatial
phase gradient measured in the reference frame (not the filter's nominal frequency), and
the temporal phase change accumulated from frame-to-frame differences (a motion up to
half a wavelength per frame, not per record).

Noise: white image noise of standard deviation ``sigma`` (grey levels) gives the filter
output a complex noise of ``sigma ||g||``; its component across the response moves the
phase by ``sigma ||g|| / (sqrt 2 A)``, so one frame's displacement about the pixel's mean
has the standard deviation ``sigma ||g|| / (sqrt 2 A |grad phi0|)`` px (the reference
frame's own error is a constant per pixel). Pixels where the amplitude is below
``min_snr`` times the noise, where the phase gradient is far from the filter's band (a
phase singularity), or within two filter widths of the region's edge are NaN (the region
is reflected at its edge for the filters: no wrap-around).

Frames are processed in chunks (:func:`displacement_chunks`), jit-compiled per chunk size,
in float32 (complex64 FFTs: the rounding, ~1e-5 px, is far below the noise).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from vgjax import validation
from vgjax.errors import InputError
from vgjax.host_transfer import aligned_empty

__all__ = ["DisplacementField", "FieldSetup", "displacement", "displacement_chunks", "field_setup"]


@dataclass(frozen=True)
class FieldSetup:
    """What the reference frame fixes for every later frame of a dense displacement.

    Attributes:
        roi: ``(x, y, w, h)`` px of the region processed.
        wavelength_px: the filters' wavelength, px.
        sigma_px: the filters' Gaussian envelope (standard deviation), px.
        orientation: ``(h, w)`` index of the filter kept at each pixel.
        directions: ``(h, w, 2)`` unit vector ``(du, dv)`` the displacement is along
            (the reference phase gradient's direction), NaN where unmeasured.
        phase_gradient: ``(h, w)`` ``|grad phi0|``, rad/px.
        amplitude: ``(h, w)`` the kept filter's amplitude in the reference frame, grey levels.
        noise_grey: the image noise standard deviation used, grey levels.
        std_px: ``(h, w)`` standard deviation of one frame's displacement about the pixel's
            mean, px, before the smoothing (an upper bound after it; NaN where unmeasured).
        valid: ``(h, w)`` bool, where a displacement is measured.
        smoothing_px: the amplitude-weighted smoothing's standard deviation, px (0: none).
    """

    roi: tuple
    wavelength_px: float
    sigma_px: float
    orientation: np.ndarray
    directions: np.ndarray
    phase_gradient: np.ndarray
    amplitude: np.ndarray
    noise_grey: float
    std_px: np.ndarray
    valid: np.ndarray
    smoothing_px: float
    kernels: object = None  # (K, h, w) complex64 filter spectra for the ROI size (internal)
    reference: object = None  # (h, w) complex64 kept responses of the reference frame (internal)


@dataclass(frozen=True)
class DisplacementField:
    """A dense displacement: one value per pixel and frame, along each pixel's direction.

    Attributes:
        displacement: ``(T, h, w)`` px along ``setup.directions`` (NaN where unmeasured),
            relative to the reference frame.
        setup: :class:`FieldSetup` (directions, noise, ROI).
        fs: frame rate, Hz.
    """

    displacement: np.ndarray
    setup: FieldSetup
    fs: float

    @property
    def std_px(self) -> np.ndarray:
        """``(h, w)`` standard deviation of one frame's displacement, px."""
        return self.setup.std_px

    @property
    def vectors(self) -> np.ndarray:
        """``(T, h, w, 2)`` the displacement as pixel vectors ``(du, dv)`` along the directions, px."""
        return self.displacement[..., None] * self.setup.directions[None]


def video_frames(video):
    """(frames indexable by slices, number of frames, fs or None)."""
    from vgjax.io import Video

    if isinstance(video, Video):
        return video, len(video), float(video.fs)
    if isinstance(video, _Reversed):
        return video, len(video), None
    frames = np.asarray(video)  # as given (uint8 / uint16 stay so: the chunks are converted one at a time)
    if frames.ndim != 3 or frames.dtype.kind not in "iuf":
        raise InputError(f"video must be a vgjax.io.Video or (T, H, W) frames of grey levels, got "
                         f"{type(video).__name__} of shape {np.shape(video)}")
    return frames, frames.shape[0], None


class _Reversed:
    """Frames ``last, last - 1, ..., 0`` of a video, read chunk by chunk (the pass before a reference)."""

    def __init__(self, frames, last: int):
        self.frames, self.last = frames, int(last)

    def __len__(self):
        return self.last + 1

    def __getitem__(self, index):
        if isinstance(index, (int, np.integer)):
            return self.frames[self.last - int(index)]
        a, b, _ = index.indices(len(self))
        return np.asarray(self.frames[self.last - b + 1:self.last - a + 1])[::-1]


def _check_roi(roi, shape):
    H, W = shape
    if roi is None:
        return (0, 0, int(W), int(H))
    try:
        x, y, w, h = (int(v) for v in roi)
    except (TypeError, ValueError):
        raise InputError(f"roi must be (x, y, w, h) in px, got {roi!r}") from None
    if w <= 0 or h <= 0 or x < 0 or y < 0 or x + w > W or y + h > H:
        raise InputError(f"roi {roi!r} must have w, h > 0 and lie inside the {W}x{H} px frame")
    return (x, y, w, h)


def _kernels(shape, wavelength, sigma, orientations):
    """(K, h, w) complex spectra of DC-free Gabor filters and (K, 2) their unit directions."""
    h, w = shape
    fy = np.fft.fftfreq(h)[:, None] * 2 * np.pi
    fx = np.fft.fftfreq(w)[None, :] * 2 * np.pi
    omega = 2 * np.pi / wavelength
    angles = np.arange(orientations) * np.pi / orientations
    dirs = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    spectra = []
    for cu, cv in dirs:
        # the spectrum of exp(-|x|^2 / 2 s^2) (exp(i omega n.x) - exp(-s^2 omega^2 / 2)), unit DC gain of its envelope
        env = lambda kx, ky: np.exp(-0.5 * sigma**2 * (kx**2 + ky**2))
        spectra.append(env(fx - omega * cu, fy - omega * cv) - np.exp(-0.5 * sigma**2 * omega**2) * env(fx, fy))
    return np.asarray(spectra, np.complex64), dirs


def _pad(sigma) -> int:
    """The reflected border around the region for the filters (no wrap-around of the FFT)."""
    return int(np.ceil(2 * sigma))


def _spectrum(frames, p):
    """fft2 of frames (B, h, w), mean removed, reflected by ``p`` px on every side (float32)."""
    f = frames.astype(jnp.float32)
    f = jnp.pad(f - jnp.mean(f, axis=(1, 2), keepdims=True), ((0, 0), (p, p), (p, p)), mode="reflect")
    return jnp.fft.fft2(f)


@functools.partial(jax.jit, static_argnames=("p",))
def _responses(frames, kernels, p):
    """(B, K, h, w) complex64 filter outputs of frames (B, h, w); ``kernels`` at the padded size."""
    h, w = frames.shape[1:]
    return jnp.fft.ifft2(_spectrum(frames, p)[:, None] * kernels[None])[..., p:p + h, p:p + w]


def field_setup(reference_frame, *, roi=None, wavelength_px: float = 8.0, orientations: int = 4,
                smoothing_px: float | None = None, noise_grey: float | None = None, min_snr: float = 10.0,
                frames_for_noise=None) -> FieldSetup:
    """The filters, directions and per-pixel noise that a reference frame fixes.

    Args:
        reference_frame: ``(H, W)`` frame the displacements are measured from.
        roi: ``(x, y, w, h)`` px (default the whole frame).
        wavelength_px: the filters' wavelength, px (about the texture's feature size x 2).
        orientations: filter directions over 180°.
        smoothing_px: standard deviation of the amplitude-weighted Gaussian smoothing of the
            displacement, px (default ``wavelength_px / 4``; 0: none).
        noise_grey: image noise standard deviation, grey levels (default: estimated from
            ``frames_for_noise``: 1.4826 MAD of frame differences / sqrt 2 over the ROI, at
            least the quantisation's 1/sqrt 12 for integer frames; motion between the frames
            adds to it, so fast motion makes it pessimistic).
        min_snr: lowest filter amplitude over its noise for a pixel to be measured.
        frames_for_noise: ``(n >= 2, H, W)`` frames for the noise estimate.

    Returns:
        :class:`FieldSetup`.

    Reference: Fleet & Jepson 1990 (IJCV 5(1)), phase gradient as the local frequency;
    Wadhwa et al. 2013 (ACM TOG 32(4)).
    """
    ref = np.asarray(reference_frame)
    if ref.ndim != 2 or ref.dtype.kind not in "iuf" or not np.all(np.isfinite(ref)):
        raise InputError(f"reference_frame must be one (H, W) frame of finite grey levels, got shape {ref.shape}")
    x, y, w, h = _check_roi(roi, ref.shape)
    wavelength = validation.positive("wavelength_px", wavelength_px)
    if wavelength < 3:
        raise InputError(f"wavelength_px must be >= 3 px (above the sampling limit), got {wavelength_px}")
    orientations = validation.positive("orientations", orientations, integer=True)
    sigma = 0.5 * wavelength
    smoothing = wavelength / 4 if smoothing_px is None else validation.nonnegative("smoothing_px", smoothing_px)
    min_snr = validation.positive("min_snr", min_snr)
    if noise_grey is None:
        if frames_for_noise is None or len(frames_for_noise) < 2:
            raise InputError("noise_grey: give the image noise (grey levels), or at least two frames to estimate it")
        frames = np.asarray(frames_for_noise)
        if frames.ndim != 3 or frames.shape[1:] != ref.shape:
            raise InputError(f"frames_for_noise must be (n >= 2, {ref.shape[0]}, {ref.shape[1]}) frames like the "
                             f"reference, got shape {frames.shape}")
        f = frames[:, y:y + h, x:x + w].astype(np.float64)
        diff = np.diff(f, axis=0).ravel()
        noise_grey = float(1.4826 * np.median(np.abs(diff - np.median(diff))) / np.sqrt(2))
        if frames.dtype.kind in "iu":
            noise_grey = max(noise_grey, 1.0 / np.sqrt(12.0))  # whole grey levels: quantisation at least
    noise_grey = validation.positive("noise_grey", noise_grey)
    p = _pad(sigma)
    kernels, _ = _kernels((h + 2 * p, w + 2 * p), wavelength, sigma, orientations)
    roi_ref = np.asarray(ref[y:y + h, x:x + w], np.float32)
    R = np.asarray(_responses(jnp.asarray(roi_ref[None]), jnp.asarray(kernels), p)[0])
    A = np.abs(R)
    k = np.argmax(A, axis=0)
    Rk = np.take_along_axis(R, k[None], axis=0)[0]
    Ak = np.abs(Rk)
    # the spatial phase gradient of the kept response: Im(conj(R) dR/dx) / |R|^2
    F = np.asarray(_spectrum(jnp.asarray(roi_ref[None]), p)[0])
    fy = np.fft.fftfreq(h + 2 * p)[:, None] * 2 * np.pi
    fx = np.fft.fftfreq(w + 2 * p)[None, :] * 2 * np.pi
    grad = []
    for derivative in (1j * fx + 0 * fy, 1j * fy + 0 * fx):
        dR = np.fft.ifft2(F[None] * kernels * derivative[None])[:, p:p + h, p:p + w]
        dRk = np.take_along_axis(dR, k[None], axis=0)[0]
        grad.append(np.imag(np.conj(Rk) * dRk) / np.maximum(Ak, 1e-12) ** 2)
    grad = np.stack(grad, axis=-1)
    g_norm = np.linalg.norm(grad, axis=-1)
    filter_norm = float(np.sqrt(np.sum(np.abs(kernels[0]) ** 2) / kernels[0].size))  # ||g||: Parseval
    omega = 2 * np.pi / wavelength
    margin = int(np.ceil(2 * sigma))
    inside = np.zeros((h, w), bool)
    inside[margin:h - margin, margin:w - margin] = True
    valid = inside & (Ak > min_snr * noise_grey * filter_norm) & (g_norm > 0.5 * omega) & (g_norm < 2.0 * omega)
    # the smoothing's local fit averages neighbours whose filter outputs overlap (correlated noise): the
    # unsmoothed value is kept, an upper bound
    std = np.where(valid, noise_grey * filter_norm / (np.sqrt(2) * np.maximum(Ak, 1e-12) * g_norm), np.nan)
    directions = np.where(valid[..., None], grad / np.maximum(g_norm, 1e-12)[..., None], np.nan)
    return FieldSetup(roi=(x, y, w, h), wavelength_px=wavelength, sigma_px=sigma, orientation=k,
                      directions=directions, phase_gradient=np.where(valid, g_norm, np.nan), amplitude=Ak,
                      noise_grey=noise_grey, std_px=std, valid=valid, smoothing_px=float(smoothing),
                      kernels=jnp.asarray(kernels), reference=jnp.asarray(Rk.astype(np.complex64)))


def _gaussian_spectrum(shape, sigma):
    """The DFT of a unit-sum Gaussian of ``sigma`` px on a grid ``shape``."""
    ky = np.fft.fftfreq(shape[0])[:, None] * 2 * np.pi
    kx = np.fft.fftfreq(shape[1])[None, :] * 2 * np.pi
    return np.exp(-0.5 * sigma**2 * (kx**2 + ky**2))


def _padding(sigma) -> int:
    return int(np.ceil(3 * sigma))


def _blur(a, sigma):
    """Gaussian blur of ``a (..., h, w)`` with zeros beyond the edge (a zero-padded FFT)."""
    p = _padding(sigma)
    h, w = np.shape(a)[-2:]
    padded = np.pad(np.asarray(a, np.float64), [(0, 0)] * (np.ndim(a) - 2) + [(p, p), (p, p)])
    out = np.real(np.fft.ifft2(np.fft.fft2(padded) * _gaussian_spectrum((h + 2 * p, w + 2 * p), sigma)))
    return out[..., p:p + h, p:p + w]


def _local_fit_matrix(weights, directions, sigma):
    """``(A (h, w, 2, 2), supported (h, w))`` of the local fit ``u = A sum_j G w_j n_j d_j``."""
    w = np.where(weights > 0, weights, 0.0)
    nx, ny = np.nan_to_num(directions[..., 0]), np.nan_to_num(directions[..., 1])
    sxx, sxy, syy = _blur(np.stack([w * nx * nx, w * nx * ny, w * ny * ny]), sigma)
    det = sxx * syy - sxy**2
    disc = np.sqrt(np.maximum((sxx - syy) ** 2 / 4 + sxy**2, 0.0))
    big, small = (sxx + syy) / 2 + disc, (sxx + syy) / 2 - disc
    tiny = 1e-9 * max(float(big.max()), 1e-300)
    has_xy = np.abs(sxy) > tiny  # the main eigenvector (unit), for the 1-D case
    ex = np.where(has_xy, sxy, np.where(sxx >= syy, 1.0, 0.0))
    ey = np.where(has_xy, big - sxx, np.where(sxx >= syy, 0.0, 1.0))
    norm = np.maximum(np.hypot(ex, ey), 1e-300)
    ex, ey = ex / norm, ey / norm
    two_d = small > 0.1 * np.maximum(big, 1e-300)
    supported = big > tiny
    inv = np.stack([np.stack([syy, -sxy], -1), np.stack([-sxy, sxx], -1)], -2) / np.where(two_d, det, 1.0)[..., None,
                                                                                                          None]
    along = np.stack([np.stack([ex * ex, ex * ey], -1), np.stack([ey * ex, ey * ey], -1)], -2) / np.where(
        supported, big, 1.0)[..., None, None]
    A = np.where(two_d[..., None, None], inv, along)
    return np.where(supported[..., None, None], A, 0.0), supported


def local_vectors(weights, directions, sigma: float):
    """The weighted local fit of one 2-D displacement to the neighbours' projections.

    Each pixel ``j`` measures ``n_j . u`` (its scalar along ``directions[j]``); around pixel
    ``i`` (Gaussian weights of ``sigma`` px times ``weights_j``) the least-squares ``u_i``
    solves ``(sum w n n^T) u = sum w n d``. Where the neighbours' directions are nearly
    parallel (stripes: smaller eigenvalue under 10 % of the larger) only the component along
    the main direction is fitted; where no neighbour is measured, ``u`` is 0.

    Args:
        weights: ``(h, w)`` non-negative weights (0 where unmeasured), e.g. ``A^2`` or 1/var.
        directions: ``(h, w, 2)`` unit vectors (NaN where unmeasured).
        sigma: the neighbourhood's Gaussian standard deviation, px.

    Returns:
        ``fit(d (B, h, w)) -> (B, h, w, 2)`` (NaN in ``d`` where the weight is 0 is ignored).
    """
    A, _ = _local_fit_matrix(weights, directions, sigma)
    w = np.where(weights > 0, weights, 0.0)
    n = np.nan_to_num(directions)

    def fit(d):
        v = np.where(w > 0, np.asarray(d, np.float64), 0.0) * w
        b = np.moveaxis(_blur(v[:, None] * np.moveaxis(n, -1, 0)[None], sigma), 1, -1)  # (B, h, w, 2)
        return np.einsum("hwij,bhwj->bhwi", A, b)

    return fit


def _smoothing(setup_valid, amplitude, directions, sigma):
    """What the compiled chunk needs for the smoothing: each pixel reports ``n_i . u_i`` of the
    amplitude-weighted local fit (:func:`local_vectors`) = ``c_i . blur(w d n)`` with
    ``c_i = A_i n_i`` (averaging the scalar projections themselves would mix directions and
    shrink the displacement). Returns (w (h, w), w n as complex (h, w), c as complex (h, w),
    the padded Gaussian spectrum, the padding)."""
    w = np.where(setup_valid, amplitude**2, 0.0)
    A, _ = _local_fit_matrix(w, directions, sigma)
    n = np.nan_to_num(directions)
    c = np.einsum("hwij,hwj->hwi", A, n)
    p = _padding(sigma)
    spectrum = _gaussian_spectrum((n.shape[0] + 2 * p, n.shape[1] + 2 * p), sigma)
    return (jnp.asarray(w, jnp.float32), jnp.asarray((n[..., 0] + 1j * n[..., 1]) * w, jnp.complex64),
            jnp.asarray(c[..., 0] + 1j * c[..., 1], jnp.complex64), jnp.asarray(spectrum, jnp.float32), p)


def _pad_of(kernels, frames):
    return (kernels.shape[-1] - frames.shape[-1]) // 2


@functools.partial(jax.jit, static_argnames=("padding",))
def _chunk_displacement(frames, kernels, orientation, previous, phase0, scale, smoothing, padding):
    """One chunk: the kept responses of frames (B, h, w), their accumulated phase change from the
    reference, and the displacement (B, h, w) px (smoothed when ``smoothing`` is given)."""
    R = _responses(frames, kernels, _pad_of(kernels, frames))
    Rk = jnp.take_along_axis(R, orientation[None, None], axis=1)[:, 0]
    chain = jnp.concatenate([previous[None], Rk], axis=0)
    phase = phase0 + jnp.cumsum(jnp.angle(chain[1:] * jnp.conj(chain[:-1])), axis=0)
    d = phase * scale[None]
    if smoothing is not None:
        w, wn, c, spectrum = smoothing
        p = padding
        z = jnp.pad(jnp.where(w[None] > 0, d, 0.0) * wn[None], ((0, 0), (p, p), (p, p)))
        b = jnp.fft.ifft2(jnp.fft.fft2(z) * spectrum[None])[:, p:p + d.shape[1], p:p + d.shape[2]]
        d = jnp.where(jnp.isfinite(scale)[None], jnp.real(c)[None] * jnp.real(b) + jnp.imag(c)[None] * jnp.imag(b),
                      jnp.nan)
    return Rk[-1], phase[-1], d


def displacement_chunks(video, setup: FieldSetup, *, chunk_frames: int = 64, start: int = 0,
                        stop: int | None = None):
    """Yield ``(first_frame, displacement (n, h, w) px)`` chunk by chunk: bounded memory.

    Args:
        video: a :class:`vgjax.io.Video` or ``(T, H, W)`` frames.
        setup: :class:`FieldSetup` of the reference frame (:func:`field_setup`).
        chunk_frames: frames per chunk.
        start: the first frame processed (the reference is ``setup``'s).
        stop: one past the last frame processed (default all).

    Yields:
        ``(first index, (n, h, w) float32 displacement along setup.directions, px; NaN where
        unmeasured)``.
    """
    frames, n, _ = video_frames(video)
    chunk_frames = validation.positive("chunk_frames", chunk_frames, integer=True)
    orientation = jnp.asarray(setup.orientation)
    previous, phase = setup.reference, jnp.zeros(setup.reference.shape, jnp.float32)
    scale = np.where(setup.valid, -1.0 / np.where(setup.valid, setup.phase_gradient, 1.0), np.nan).astype(np.float32)
    stop = n if stop is None else min(int(stop), n)
    if not 0 <= int(start) < stop:
        raise InputError(f"start must be in [0, stop = {stop}), got {start}")
    x, y, w, h = setup.roi
    H, W = np.asarray(frames[0]).shape
    if x + w > W or y + h > H:
        raise InputError(f"video: {W}x{H} px frames do not hold the setup's region {setup.roi}")
    chunk_frames = max(1, min(chunk_frames, stop - int(start)))  # a short clip: one chunk, no padding
    smoothing, padding = None, 0
    if setup.smoothing_px > 0:
        *smoothing, padding = _smoothing(setup.valid, setup.amplitude, setup.directions, setup.smoothing_px)
        smoothing = tuple(smoothing)
    scale = jnp.asarray(scale)
    for a in range(int(start), stop, chunk_frames):
        b = min(a + chunk_frames, stop)
        block = aligned_empty((chunk_frames, h, w), np.float32)  # handed to JAX without a copy on the CPU
        block[:b - a] = np.asarray(frames[a:b])[:, y:y + h, x:x + w]
        block[b - a:] = block[b - a - 1]  # one compiled size: the last chunk padded with its last frame
        previous, phase, d = _chunk_displacement(jax.device_put(block), setup.kernels, orientation, previous, phase,
                                                 scale, smoothing, padding)
        yield a, np.asarray(d)[:b - a]


def displacement(video, *, roi=None, wavelength_px: float = 8.0, orientations: int = 4,
                 smoothing_px: float | None = None, noise_grey: float | None = None, min_snr: float = 10.0,
                 reference_frame: int = 0, chunk_frames: int = 64, fs: float | None = None) -> DisplacementField:
    """A displacement at every pixel of a video from the local phase of quadrature filters.

    The whole field is returned in memory (``T x h x w`` float32); for long recordings,
    :func:`displacement_chunks` streams it and :func:`vgjax.fullfield.modes` never holds it.

    Args:
        video: a :class:`vgjax.io.Video`, or ``(T, H, W)`` frames (then ``fs`` is needed).
        roi: ``(x, y, w, h)`` px (default the whole frame).
        wavelength_px: the filters' wavelength, px.
        orientations: filter directions over 180°.
        smoothing_px: amplitude-weighted smoothing, px (default ``wavelength_px / 4``).
        noise_grey: image noise, grey levels (default estimated from the first frames).
        min_snr: lowest filter amplitude over its noise for a measured pixel.
        reference_frame: the frame displacements are measured from.
        chunk_frames: frames per compiled chunk.
        fs: frame rate, Hz (default the video's).

    Returns:
        :class:`DisplacementField` (displacement ``(T, h, w)`` px along ``setup.directions``
        from the reference frame's positions, per-pixel ``std_px``).

    Reference: Fleet & Jepson 1990; Wadhwa et al. 2013; module docstring for the noise.
    """
    frames, n, video_fs = video_frames(video)
    rate = video_fs if fs is None else validation.positive("fs", fs)
    if rate is None:
        raise InputError("fs: give the frame rate (Hz) for frames in an array")
    if n < 2:
        raise InputError(f"video: at least 2 frames are needed, got {n}")
    if isinstance(reference_frame, bool) or not isinstance(reference_frame, (int, np.integer)) \
            or not 0 <= reference_frame < n:
        raise InputError(f"reference_frame must be an integer in [0, {n}), got {reference_frame!r}")
    ref = int(reference_frame)
    setup = field_setup(np.asarray(frames[ref]), roi=roi, wavelength_px=wavelength_px, orientations=orientations,
                        smoothing_px=smoothing_px, noise_grey=noise_grey, min_snr=min_snr,
                        frames_for_noise=None if noise_grey is not None else np.asarray(frames[0:min(n, 16)]))
    parts = []
    for a, d in displacement_chunks(frames, setup, chunk_frames=chunk_frames, start=ref):
        parts.append(d)
    forward = np.concatenate(parts) if parts else np.zeros((0, *setup.valid.shape), np.float32)
    if ref > 0:  # frames before the reference: run backwards from it
        back = [d for _, d in displacement_chunks(_Reversed(frames, ref), setup, chunk_frames=chunk_frames)]
        backward = np.concatenate(back)[::-1][:-1]  # frames 0 .. ref - 1
        forward = np.concatenate([backward, forward])
    return DisplacementField(displacement=forward, setup=setup, fs=float(rate))
