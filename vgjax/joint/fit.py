"""What a joint fit returns: :class:`Fit` (estimates, standard errors, diagnostics) and its
:class:`Layout` (what was estimated)."""

from __future__ import annotations

from dataclasses import dataclass

import equinox as eqx
import numpy as np
from jaxtyping import Array, Float

from vgjax.eigensystem import Modes
from vgjax.joint.diagnostics import Diagnostics

__all__ = ["Layout", "Fit"]


@dataclass(frozen=True)
class Layout:
    """What a fit estimated (static).

    Attributes:
        n_modes, n_cameras: sizes (``n_cameras`` 0 for signals). drift_degree: polynomial
            drift per block. time_offsets, free_cameras, free_intrinsics: which camera
            parameters were free. duration: record length, s.
        observation: ``"cameras"`` (several calibrated cameras, 3D shapes in mm),
            ``"image"`` (one camera, image-plane shapes in px) or ``"signals"`` (shapes in
            the data's units). channel_shape: the data's channel axes (after time) for
            ``"image"`` and ``"signals"``. units: the unit of the shapes and offsets.
    """

    n_modes: int
    n_cameras: int
    drift_degree: int
    time_offsets: bool
    free_cameras: bool
    duration: float
    free_intrinsics: bool = False
    observation: str = "cameras"
    channel_shape: tuple = ()
    units: str = "mm"
    standard_errors: str = "robust"
    excitation: str = "free"
    bands_hz: tuple = ()


class Fit(eqx.Module):
    """Result of :func:`refine` or :func:`refine_signals` (a pytree; :func:`refine_batch`
    gives batched arrays).

    Attributes:
        modes: :class:`vgjax.Modes` with the standard errors ``frequency_std`` (Hz) and
            ``damping_std`` (robust: see below), in the order of ``init``'s modes (not re-sorted: mode ``i`` of
            the fit is the refinement of mode ``i`` of the start). Shapes: ``(n, P, 3)`` mm
            for several cameras; ``(n, P, 2)`` px in the (undistorted) image plane for one
            camera; ``(n, ...)`` in the data's units for signals. The damping is fitted
            positive (log decay rate) and its standard error is that of the decay rate
            itself: where a record does not resolve it, the estimate may sit near 0 with an
            error bar as large as the bound (a warning says so).
        cameras: :class:`vgjax.Camera` list with the refined poses (the prior's centres
            with ``prior="fixed"``); with ``refine(..., intrinsics=True)`` also the refined
            fx, fy, cx, cy and distortion (the skew is kept). One camera: as given. Signals: empty.
        X0: rest positions ``(P, 3)`` mm; one camera: ``(P, 2)`` px; signals: each
            channel's offset, the data's channel shape. X0_std: their standard errors.
        drift: ``(P, d, k)`` polynomial drift coefficients per block (in powers of
            ``t / duration``; ``k`` = 3, 2 or the channels of a block).
        time_offsets: ``(C,)`` s (camera 0: 0). time_offsets_std: ``(C,)`` s.
        pose_std: ``(C, 6)`` standard errors of rotation vector (rad) and translation (mm).
        intrinsics_std: ``(C, 9)`` standard errors of fx, fy, cx, cy (px) and k1, k2, p1,
            p2, k3 (0 unless ``intrinsics=True``).
        std: dict of all standard errors above, by name.
        rms_px: RMS residual over the used observations: px for cameras (with
            ``robust=``, weighted by the robust weights and normalised by their sum);
            per channel in the data's units for signals (also as :attr:`rms`).
        noise: the noise standard deviation the final weights assume: px for cameras;
            per channel (the data's channel shape, the data's units) for one camera and signals.
        cost: final objective, ``0.5 sum r^2 + 0.5 noise_px^2 sum q^2`` in px² over the
            pixel residuals ``r`` and the prior's normalised residuals ``q``; for signals
            ``0.5 sum (r / noise)^2``.
        condition_number: of the reduced (Schur) normal matrix of the global parameters
            (poles, poses, offsets, intrinsics), Jacobi-scaled; above about 1e10 some
            combination of them is not determined by the data (a warning says so).
        n_steps: solver steps (summed over the solves: the noise re-weighting and robust
            rounds). result: optimistix result code of the last solve (0 = success).
        model_std: ``{"frequency", "damping"}`` ``(n,)`` the model-based standard errors:
            the inverse Gauss–Newton (Fisher) matrix times the residual variance (ambient
            fits: the inverse Hessian of the band likelihood). They are the Cramér–Rao bound
            at the estimate and hold when the model is right (free decays: white noise).
        robust_std: ``{"frequency", "damping"}`` ``(n,)`` the sandwich (Huber–White)
            standard errors, ``S^-1 Omega S^-1`` with ``Omega`` the long-run covariance of
            the per-sample scores (Newey–West, Andrews' data-chosen bandwidth, VAR(1)
            prewhitening; :func:`vgjax.joint.stats.robust_covariance`; ambient fits: the
            per-ordinate scores). They hold for coloured (autocorrelated) or
            heteroskedastic noise, too.
            **What ``modes`` and the camera standard errors report**
            (``layout.standard_errors``), chosen by their coverage over independent records
            (``benchmarks/results/uncertainty.md``): for free decays the robust ones, floored at
            the model-based ones (in white noise the two agree within a few per cent, in
            coloured noise the model-based ones are too small; on a short record the
            sandwich's own sampling error can put it below the Cramér–Rao bound, which no
            estimator beats); for ambient fits the likelihood's own (its sandwich, from tens of
            ordinates per band, covered less well). Under ``jax.grad`` the model-based ones
            (NaN here). ``X0_std`` is model-based.
        diagnostics: :class:`vgjax.joint.diagnostics.Diagnostics`, the residuals' whiteness
            (Ljung–Box per channel), normality and spectral structure (None under
            ``jax.grad``); a ``ModelWarning`` names the channels whose residuals are not white.
        layout: what was estimated (:class:`Layout`, static).
    """

    modes: Modes
    cameras: list
    X0: Array
    X0_std: Array
    drift: Array
    time_offsets: Float[Array, "C"]
    time_offsets_std: Float[Array, "C"]
    pose_std: Float[Array, "C 6"]
    intrinsics_std: Float[Array, "C 9"]
    rms_px: Array
    noise: Array
    cost: Float[Array, ""]
    condition_number: Float[Array, ""]
    n_steps: Array
    result: Array
    model_std: dict
    robust_std: dict
    diagnostics: Diagnostics | None
    layout: Layout = eqx.field(static=True)

    @property
    def std(self) -> dict:
        return {"frequency": self.modes.frequency_std, "damping": self.modes.damping_std, "X0": self.X0_std,
                "time_offsets": self.time_offsets_std, "pose": self.pose_std, "intrinsics": self.intrinsics_std}

    @property
    def rms(self):
        """RMS residual: px for cameras, per channel in the data's units for signals."""
        return self.rms_px

    @property
    def converged(self) -> bool:
        return bool(np.all(np.asarray(self.result) == 0))
