"""What tracking returns: :class:`Tracks`, the pixel positions of every point in every
camera and frame, with their quality, standard uncertainty and (1-D mode) directions;
saved and loaded as ``.npz``.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from vgjax.files import atomic_savez
from vgjax.errors import FileFormatError, InputError

__all__ = ["Tracks"]


@dataclasses.dataclass(frozen=True)
class Tracks:
    """Result of :func:`track`.

    Attributes:
        uv: ``(C, T, P, 2)`` pixel positions per camera, frame, target; NaN where lost.
        quality: ``(C, T, P)`` quality score of each observation (targets: contrast-to-noise
            of the fitted target; subsets: the zero-normalised cross-correlation with the
            reference, 0..1; NaN where lost). Read it by what it is:
            :attr:`contrast_to_noise` and :attr:`zncc`.
        times: ``(T,)`` frame times, s, from the first frame (camera 0's time stamps where
            its file has them).
        fs: frame rate, Hz.
        std: ``(C, T, P, 2)`` standard uncertainty of each position from the image noise and
            the subset's Hessian, px (subset methods; ``None`` for targets): of ``u`` and
            ``v``; for a point tracked in the 1-D mode (``directions`` non-zero), along its
            direction and across it — ``inf`` across: that component of ``uv`` stays at
            its start value, it is not measured. :func:`vgjax.triangulate`,
            :func:`vgjax.two_stage` and :func:`vgjax.refine` read it with ``directions``
            (``uv_std=``, ``directions=``).
        directions: ``(C, P, 2)`` unit vector along which each point's displacement was
            solved in the 1-D mode (zeros where both components were), or ``None``.
    """

    uv: np.ndarray
    quality: np.ndarray
    times: np.ndarray
    fs: float
    std: np.ndarray | None = None
    directions: np.ndarray | None = None

    @property
    def contrast_to_noise(self) -> np.ndarray | None:
        """``(C, T, P)`` contrast-to-noise ratio of each fitted target (target tracking;
        None for subsets)."""
        return self.quality if self.std is None else None

    @property
    def zncc(self) -> np.ndarray | None:
        """``(C, T, P)`` zero-normalised cross-correlation of each subset with its
        reference, 0..1 (subset tracking; None for targets)."""
        return None if self.std is None else self.quality

    def save(self, path) -> None:
        """Write ``uv``, ``quality``, ``times``, ``fs`` (and ``std``) to an ``.npz`` file (atomically)."""
        extra = {k: v for k, v in (("std", self.std), ("directions", self.directions)) if v is not None}
        atomic_savez(path, uv=self.uv, quality=self.quality, times=self.times, fs=self.fs, **extra)

    def summary(self) -> str:
        """One line: targets, frames, cameras and the share of observations lost."""
        C, T, P, _ = self.uv.shape
        lost = 100 * float(np.mean(np.isnan(self.uv[..., 0]))) if self.uv.size else 0.0
        what = "targets" if self.std is None else "points"
        return f"{P} {what} x {T} frames x {C} camera(s), {lost:.2f} % of observations lost"

    def channels(self, camera: int = 0):
        """One camera's displacements as signal channels for :func:`vgjax.identify` and
        :func:`vgjax.refine_signals`: ``(y (T, M) px, names)``, each point's displacement
        from its first tracked position — one channel ``"p{k}_n"`` along its direction for
        points tracked in the 1-D mode, else ``"p{k}_u"`` and ``"p{k}_v"`` — leaving out
        channels that never move (``k`` is the point index)."""
        C = self.uv.shape[0]
        if not 0 <= int(camera) < C:
            raise InputError(f"camera must be in [0, {C}), got {camera}")
        uv = self.uv[int(camera)]
        first = np.array([uv[np.argmax(np.isfinite(uv[:, p, 0])), p] for p in range(uv.shape[1])])
        d = uv - first[None]
        n = np.zeros((uv.shape[1], 2)) if self.directions is None else self.directions[int(camera)]
        columns, names = [], []
        for p in range(uv.shape[1]):
            if np.any(n[p] != 0):
                columns.append(d[:, p] @ n[p])
                names.append(f"p{p}_n")
            else:
                columns += [d[:, p, 0], d[:, p, 1]]
                names += [f"p{p}_u", f"p{p}_v"]
        y = np.stack(columns, axis=1) if columns else np.zeros((len(d), 0))
        moves = np.nanstd(y, axis=0) > 1e-9
        return y[:, moves], [m for m, k in zip(names, moves) if k]

    def frame_numbers(self) -> np.ndarray:
        """``(T,)`` index of each frame on the uniform grid ``k / fs`` (from ``times``)."""
        return np.round(np.asarray(self.times) * self.fs).astype(int)

    @property
    def dropped_frames(self) -> np.ndarray:
        """Grid indices of frames missing between the first and the last (dropped by the camera)."""
        k = self.frame_numbers()
        return np.setdiff1d(np.arange(k[0], k[-1] + 1), k) if len(k) else np.zeros(0, int)

    def regularized(self) -> "Tracks":
        """The tracks on the uniform time grid ``k / fs``: a dropped frame becomes a row of
        NaN observations at its true time, so ERA's uniform sampling and the joint fit's
        time axis stay right. Returns ``self`` when no frame is missing.

        Raises:
            InputError: the time stamps do not increase, or do not lie on the frame-rate grid
                (to 0.25 frame).
        """
        t = np.asarray(self.times, dtype=float)
        k = self.frame_numbers()
        if len(k) > 1 and np.any(np.diff(k) <= 0):
            raise InputError("Tracks.times must increase from frame to frame")
        if np.any(np.abs(t * self.fs - k) > 0.25):
            raise InputError(f"Tracks.times do not lie on the grid of the frame rate {self.fs:g} Hz")
        if len(k) == 0 or k[-1] - k[0] + 1 == len(k):
            return self
        n = k[-1] - k[0] + 1
        uv = np.full((self.uv.shape[0], n, *self.uv.shape[2:]), np.nan)
        quality = np.full((self.quality.shape[0], n, self.quality.shape[2]), np.nan)
        uv[:, k - k[0]], quality[:, k - k[0]] = self.uv, self.quality
        std = None
        if self.std is not None:
            std = np.full(uv.shape, np.nan)
            std[:, k - k[0]] = self.std
        return Tracks(uv=uv, quality=quality, times=np.arange(n) / self.fs, fs=self.fs, std=std,
                      directions=self.directions)

    @classmethod
    def load(cls, path) -> "Tracks":
        import zipfile

        try:
            with np.load(path) as z:
                uv, quality, times, fs = z["uv"], z["quality"], z["times"], float(z["fs"])
                std = z["std"] if "std" in z.files else None
                directions = z["directions"] if "directions" in z.files else None
            # NotImplementedError: zipfile meets a damaged header that claims a zip version it cannot read
        except (OSError, KeyError, ValueError, TypeError, EOFError, zipfile.BadZipFile, NotImplementedError) as exc:
            raise FileFormatError(f"{path}: not a vgjax tracks file ({type(exc).__name__}: {exc})") from None
        if uv.ndim != 4 or uv.shape[-1] != 2 or quality.shape != uv.shape[:3] or times.shape != uv.shape[1:2]:
            raise FileFormatError(f"{path}: inconsistent tracks file: uv {uv.shape}, quality {quality.shape}, "
                                  f"times {times.shape} (expected (C, T, P, 2), (C, T, P), (T,))")
        if not (np.isfinite(fs) and fs > 0):
            raise FileFormatError(f"{path}: frame rate {fs} is not positive")
        if std is not None and std.shape != uv.shape:
            raise FileFormatError(f"{path}: inconsistent tracks file: std {std.shape} is not uv's {uv.shape}")
        if directions is not None and directions.shape != (uv.shape[0], uv.shape[2], 2):
            raise FileFormatError(f"{path}: inconsistent tracks file: directions {directions.shape}, expected (C, P, 2)")
        return cls(uv=uv.astype(float), quality=quality.astype(float), times=times.astype(float), fs=fs,
                   std=None if std is None else std.astype(float),
                   directions=None if directions is None else directions.astype(float))
