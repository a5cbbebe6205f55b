"""The noise-limited precision of a subset, shared by :func:`~vgjax.tracking.select_points`
(which points are worth tracking) and the trackers (each observation's ``Tracks.std``):
the image noise from a frame's spectrum, the gradients of the interpolant the tracker
samples (cubic B-spline: the exact derivative of a band-limited image), and the
Cramér–Rao bound of a subset's translation ``sqrt(σ² diag(H⁻¹))``, ``H = Σ ∇T ∇Tᵀ``
(along a direction in the 1-D mode).

Reference: Unser 1999, IEEE SPM 16(6):22 (B-splines); Pan et al. 2013, Exp. Mech. 53:1277.
"""

from __future__ import annotations


import jax
import jax.numpy as jnp
import numpy as np

from vgjax.errors import InputError


__all__ = ["image_noise_std", "noise_limited_std", "gradient_noise_floor"]


def _tukey(n: int, alpha: float = 0.2) -> np.ndarray:
    """A Tukey (tapered cosine) window of ``n`` samples, a fraction ``alpha`` tapered."""
    x = np.arange(n) / max(n - 1, 1)
    edge = alpha / 2
    w = np.ones(n)
    lo, hi = x < edge, x > 1 - edge
    w[lo] = 0.5 * (1 + np.cos(np.pi * (x[lo] / edge - 1)))
    w[hi] = 0.5 * (1 + np.cos(np.pi * ((x[hi] - 1) / edge + 1)))
    return w

def _spectral_noise_std(img) -> float:
    """The spectral estimate of :func:`image_noise_std` (inf for images too small for it)."""
    H, W = img.shape
    fy, fx = np.abs(np.fft.fftfreq(H))[:, None], np.abs(np.fft.fftfreq(W))[None, :]
    corner = (fx >= 0.4) & (fy >= 0.4)
    if corner.sum() < 64:
        return float("inf")
    window = np.outer(_tukey(H), _tukey(W))
    power = np.abs(np.fft.fft2((img - img.mean()) * window)) ** 2 / np.sum(window**2)
    return float(np.sqrt(np.median(power[corner]) / np.log(2)))

def image_noise_std(frame) -> float:
    """Standard deviation of a frame's white noise, grey levels: the smaller of two
    estimates that texture can only inflate. Immerkær's (1996, CVIU 64:300): the mean
    absolute response to the Laplacian-difference mask, which cancels edges and smooth
    shading to first order but reads fine texture (speckle of a few pixels) as noise; and
    the spectral one: the median of the periodogram (a Tukey window) over the highest
    spatial frequencies, ``|f_x|, |f_y| >= 0.4`` cycles/px, where a lens-blurred image holds
    only noise (the median of an exponential variable is ``ln 2`` times its mean).

    Args:
        frame: ``(H, W)`` image (any numeric dtype), ``H, W >= 3``.
    """
    img = np.asarray(frame, dtype=np.float64)
    if img.ndim != 2 or min(img.shape) < 3:
        raise InputError(f"frame must be an (H, W) image with H, W >= 3, got shape {img.shape}")
    m = (img[:-2, :-2] - 2 * img[:-2, 1:-1] + img[:-2, 2:] - 2 * img[1:-1, :-2] + 4 * img[1:-1, 1:-1]
         - 2 * img[1:-1, 2:] + img[2:, :-2] - 2 * img[2:, 1:-1] + img[2:, 2:])
    laplacian = float(np.sqrt(np.pi / 2) / 6 * np.mean(np.abs(m)))
    return min(laplacian, _spectral_noise_std(img))

#: The cubic B-spline's pole (Unser 1999, eq. 11): the prefilter's impulse response is
#: ``-6 z / (1 - z²) z^|k|``, here truncated at ``|k| <= 10`` (the next tap is 5e-7 of the first).
_BSPLINE_POLE = np.sqrt(3.0) - 2.0

BSPLINE_FIR = (-6 * _BSPLINE_POLE / (1 - _BSPLINE_POLE**2)) * _BSPLINE_POLE ** np.abs(np.arange(-10, 11))

#: The interpolating cubic B-spline's derivative at its knots as a correlation kernel of the
#: samples along one axis (23 taps): the prefilter, then the coefficients' central difference.
#: Within 5 % of the ideal derivative up to 0.25 cycles/px (the central difference: 36 % low there).
_BSPLINE_DERIVATIVE = np.convolve(BSPLINE_FIR, [-0.5, 0.0, 0.5])

#: White noise's variance gain of each interpolation's gradient filter (the sum of its squared taps).
_GRADIENT_NOISE_GAIN = {"bspline": float(np.sum(_BSPLINE_DERIVATIVE**2)), "bicubic": 0.5}

def _gradients(image):
    """Central-difference gradients ``(gx, gy)`` of an ``(H, W)`` image (one-sided at the edges)."""
    gy, gx = np.gradient(np.asarray(image, dtype=np.float64))
    return gx, gy

def interpolant_gradients(image, interpolation: str):
    """``(gx, gy)`` of the tracker's interpolant of ``image`` at its pixels, exactly:
    for ``"bspline"`` the derivative of the cubic B-spline at its knots, a 1-D filter along
    each axis (:data:`_BSPLINE_DERIVATIVE`: the prefilter and the coefficients' central
    difference; across, the spline's sampling undoes the prefilter); for ``"bicubic"``
    (Keys' kernel, whose derivative at the knots is the central difference) the image's
    central differences."""
    import cv2

    img = np.asarray(image, dtype=np.float64)
    if interpolation != "bspline":
        return _gradients(img)
    one = np.ones(1)
    return (cv2.sepFilter2D(img, cv2.CV_64F, _BSPLINE_DERIVATIVE, one, borderType=cv2.BORDER_REFLECT_101),
            cv2.sepFilter2D(img, cv2.CV_64F, one, _BSPLINE_DERIVATIVE, borderType=cv2.BORDER_REFLECT_101))

def gradient_noise_floor(n_pixels, noise_var, interpolation: str):
    """The share of a subset's gradient Hessian's diagonal that its own white noise gives,
    on average: ``n_pixels × noise_var × gain``, ``gain`` the noise gain of the
    interpolation's gradient filter (0.5 for central differences, 1.39 for the B-spline's
    derivative). Args: ``n_pixels`` in the subset, ``noise_var`` the template's noise
    variance (grey levels²), ``interpolation`` ``"bspline"`` or ``"bicubic"``."""
    return n_pixels * noise_var * _GRADIENT_NOISE_GAIN[interpolation]


@jax.jit  # one program per shape (eagerly, each of its operations would compile alone)
def noise_limited_std(hessians, noise_var, directions=None, noise_floor=0.0):
    """Standard uncertainty of a subset's translation in white noise (its Cramér–Rao bound):
    ``sqrt(noise_var diag(H⁻¹))``, or in the 1-D mode along a unit direction ``n``
    ``(sqrt(noise_var / nᵀ H n), inf)`` (along and across: the component across is not
    measured), with ``H`` the texture's Hessian: the template's, less the expected part of
    its own noise, ``noise_floor I`` (noise in the template looks like texture, but it
    does not move with the surface: along stripes it promised a precision that was not
    there). A subset whose Hessian is singular (flat, or a straight edge in 2-D) has
    ``inf``, not 0. The one formula of :func:`select_points`' prediction (of Lucas–Kanade's
    std) and of the trackers' reported ``std``.

    Args:
        hessians: ``(..., 2, 2)`` ``Σ J Jᵀ`` over each subset, grey levels²/px², ``J`` the
            residual's Jacobian: the template's gradients ``∇T`` (the simplified optical
            flow's sum of squared differences), less their mean and their part along the
            zero-mean template for Lucas–Kanade's zero-normalised residual (which estimates
            the subset's mean and gain too).
        noise_var: ``(...)`` variance of the residual, grey levels² (the tracker's fitted
            one; for a prediction ``2 σ²``: the template's and the frame's noise).
        directions: optional ``(..., 2)`` unit vectors of the 1-D mode (zeros: 2-D).
        noise_floor: ``(...)`` the template noise's expected share of each diagonal
            entry: pixels × its noise variance × the gradient filter's noise gain
            (:func:`gradient_noise_floor`).

    Returns:
        ``(..., 2)`` px: of ``u`` and ``v``, or along and across ``directions``.

    Reference: Pan, Xie & Wang 2010, Appl. Opt. 49:5501 (DIC displacement error in noise);
    Kay 1993, *Fundamentals of Statistical Signal Processing*, Sec. 3.
    """
    H = jnp.asarray(hessians)
    h00, h01, h11 = H[..., 0, 0] - noise_floor, H[..., 0, 1], H[..., 1, 1] - noise_floor
    H = jnp.stack([jnp.stack([h00, h01], -1), jnp.stack([h01, h11], -1)], -2)
    det, trace = h00 * h11 - h01**2, h00 + h11
    regular = (det > 1e-12 * trace**2) & (trace > 0)
    safe = jnp.where(regular, det, 1.0)
    two_d = jnp.stack([jnp.where(regular, jnp.sqrt(noise_var * h11 / safe), jnp.inf),
                       jnp.where(regular, jnp.sqrt(noise_var * h00 / safe), jnp.inf)], axis=-1)
    if directions is None:
        return two_d
    n = jnp.asarray(directions)
    info = jnp.einsum("...i,...ij,...j->...", n, H, n)
    along = jnp.where(info > 0, jnp.sqrt(noise_var / jnp.where(info > 0, info, 1.0)), jnp.inf)
    one_d = jnp.stack([along, jnp.full_like(along, jnp.inf)], axis=-1)
    return jnp.where(jnp.any(n != 0, axis=-1)[..., None], one_d, two_d)
