"""Full-field modes: the poles from a reduced set of pixels, then every pixel's modal amplitude.

The route (:func:`modes`): the dense displacement (:mod:`vgjax.fullfield.phase`) of a
reference frame's measurable pixels, streamed in frame chunks; a grid of them (at most
``max_channels``, spread over the region) is identified as channels (:func:`vgjax.identify`,
ERA or SSI-cov as the excitation decides, then :func:`vgjax.refine_signals`, the
maximum-likelihood fit with its standard errors); then, with those poles, one linear
least-squares problem per pixel, accumulated chunk by chunk (the field is never held):

* free decay: ``d(x, t) = c(x) + sum_r Re(psi_r(x) exp(lambda_r t))``: ``psi_r (h, w)``
  complex, px at ``t = 0`` (the reference frame's time);
* ambient: ``d(x, t) = c(x) + sum_r phi_r(x) q_r(t)`` with the modal coordinates ``q``
  from the channels by the modal filter (least squares on the channels' fitted real
  shapes), scaled to unit RMS: ``phi_r (h, w)`` real, px RMS of the mode's response.

Per-pixel standard errors: ``sigma_x^2 (B^T B)^-1`` with ``sigma_x`` the pixel's residual
RMS, conditional on the poles (their own standard errors are the channels' fit's) and on
white residuals in time.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vgjax import validation
from vgjax.files import atomic_write_bytes, atomic_write_text, npz_bytes, read_json_with_arrays
from vgjax.eigensystem import Modes
from vgjax.errors import FileFormatError, InputError
from vgjax.fullfield.phase import displacement_chunks, field_setup, video_frames

__all__ = ["FieldModes", "modes"]

FORMAT, FORMAT_VERSION = "vgjax-fullfield", 1


@dataclass(frozen=True)
class FieldModes:
    """Modes of a video with a shape at every measured pixel (:func:`vgjax.fullfield.modes`).

    Attributes:
        modes: :class:`vgjax.Modes` of the channels' maximum-likelihood fit (frequency Hz,
            damping ratio, their standard errors; ``shapes (n, P)`` at the channels).
        maps: ``(n, h, w)`` complex modal amplitude of each pixel along ``directions``, px
            (free decay: at the reference frame's time; ambient: real, RMS); NaN where unmeasured.
        maps_std: ``(n, h, w)`` standard error of ``maps`` (of the complex value:
            ``sqrt(E|error|^2)``), px.
        directions: ``(h, w, 2)`` unit vector each pixel's displacement is along.
        reference: ``(h, w)`` the reference frame's grey levels in the region (for plots).
        coordinates: ``(T, n)`` complex modal coordinates (free decay ``exp(lambda t)``;
            ambient ``q(t)`` at unit RMS): ``d_r(x, t) = Re(maps[r](x) coordinates[t, r])``.
        channels_uv: ``(P, 2)`` full-frame pixels of the channels identified, px.
        std_px: ``(h, w)`` predicted standard deviation of one frame's displacement, px.
        roi: ``(x, y, w, h)`` px. fs: frame rate, Hz.
        excitation: ``"free"`` or ``"ambient"`` (as the channels' fit decided).
        settings: the settings used (JSON-able).
    """

    modes: Modes
    maps: np.ndarray
    maps_std: np.ndarray
    directions: np.ndarray
    reference: np.ndarray
    coordinates: np.ndarray
    channels_uv: np.ndarray
    std_px: np.ndarray
    roi: tuple
    fs: float
    excitation: str
    settings: dict = field(default_factory=dict)

    @property
    def n_modes(self) -> int:
        return int(self.modes.n_modes)

    def mode_displacement(self, mode: int, frames=None) -> np.ndarray:
        """``(T, h, w)`` px: mode ``mode`` (1-based, as the tables) alone, at ``frames`` (default all)."""
        r = self.mode_index(mode)
        q = self.coordinates[:, r] if frames is None else self.coordinates[np.asarray(frames), r]
        return np.real(self.maps[r][None] * q[:, None, None]).astype(np.float32)

    def mode_index(self, mode) -> int:
        """The 0-based index of ``mode`` (1-based, as the tables), checked."""
        if isinstance(mode, bool) or not isinstance(mode, (int, np.integer)) or not 1 <= int(mode) <= self.n_modes:
            raise InputError(f"mode must be an integer from 1 to {self.n_modes}, got {mode!r}")
        return int(mode) - 1

    def table(self) -> list[dict]:
        """One dict per mode: frequency Hz, damping ratio, their standard errors, MPC, and the
        pixels measured."""
        m = self.modes
        std = lambda a, i: None if a is None or not np.isfinite(a[i]) else float(a[i])
        return [{"mode": i + 1, "frequency_hz": float(m.frequency[i]), "frequency_std_hz": std(m.frequency_std, i),
                 "damping_ratio": float(m.damping[i]), "damping_std": std(m.damping_std, i),
                 "mpc": float(m.mpc[i]), "pixels": int(np.isfinite(self.maps[i]).sum())} for i in range(self.n_modes)]

    def __str__(self) -> str:
        x, y, w, h = self.roi
        head = (f"full-field modes, {self.n_modes} modes, {self.excitation} excitation, {w}x{h} px region at "
                f"({x}, {y}), {len(self.channels_uv)} channels identified, fs {self.fs:g} Hz")
        lines = [head,
                 f"{'mode':>4} {'f [Hz]':>10} {'± std':>9} {'ζ [%]':>9} {'± std':>9} {'pixels':>8}"]
        for r in self.table():
            fmt = lambda v, k=1.0: "—" if v is None else f"{k * v:9.2e}"
            lines.append(f"{r['mode']:>4} {r['frequency_hz']:>10.5f} {fmt(r['frequency_std_hz']):>9} "
                         f"{100 * r['damping_ratio']:>9.4f} {fmt(r['damping_std'], 100.0):>9} {r['pixels']:>8}")
        return "\n".join(lines)

    # ----------------------------------------------------------------- files
    def save(self, path) -> tuple[Path, Path]:
        """Write ``NAME.json`` (modal table, settings) and ``NAME.npz`` (maps and arrays), the
        array file first, the JSON (naming it, with its SHA-256) last, each atomically."""
        json_path = Path(path).with_suffix(".json")
        if not json_path.parent.is_dir():
            raise InputError(f"results path {os.fspath(json_path)!r}: folder {os.fspath(json_path.parent)!r} "
                             "does not exist")
        npz_path = json_path.with_suffix(".npz")
        m = self.modes
        blob = npz_bytes(maps=self.maps, maps_std=self.maps_std, directions=self.directions, reference=self.reference,
                         coordinates=self.coordinates, channels_uv=self.channels_uv, std_px=self.std_px,
                         shapes=np.asarray(m.shapes), frequency=np.asarray(m.frequency),
                         damping=np.asarray(m.damping), emac=np.asarray(m.emac), mpc=np.asarray(m.mpc),
                         frequency_std=np.asarray(m.frequency_std if m.frequency_std is not None else np.nan),
                         damping_std=np.asarray(m.damping_std if m.damping_std is not None else np.nan))
        doc = {"format": FORMAT, "format_version": FORMAT_VERSION, "fs_hz": self.fs, "roi_px": list(self.roi),
               "excitation": self.excitation, "units": "maps and maps_std in px along directions; Hz; damping as a ratio",
               "modes": self.table(), "settings": self.settings,
               "arrays": {"file": npz_path.name, "sha256": hashlib.sha256(blob).hexdigest()}}
        atomic_write_bytes(npz_path, blob)
        atomic_write_text(json_path, json.dumps(doc, indent=2) + "\n")
        return json_path, npz_path

    def save_csv(self, path) -> Path:
        """The modal table as CSV (one row per mode; empty cells for missing values)."""
        rows = self.table()
        keys = list(rows[0]) if rows else ["mode"]
        text = ",".join(keys) + "\n" + "".join(",".join("" if r[k] is None else repr(r[k]) for k in keys) + "\n"
                                               for r in rows)
        atomic_write_text(Path(path), text)
        return Path(path)

    @classmethod
    def load(cls, path) -> FieldModes:
        """Read what :meth:`save` wrote (``NAME.json`` with ``NAME.npz`` beside it)."""
        json_path = Path(path).with_suffix(".json")
        doc, a = read_json_with_arrays(json_path, FORMAT, FORMAT_VERSION, "full-field")
        try:
            opt = lambda k: None if a[k].ndim == 0 else a[k]
            m = Modes(frequency=a["frequency"], damping=a["damping"], shapes=a["shapes"], emac=a["emac"],
                      mpc=a["mpc"], frequency_std=opt("frequency_std"), damping_std=opt("damping_std"))
            n, (h, w) = len(a["frequency"]), tuple(doc["roi_px"][3:1:-1])
            if a["maps"].shape != (n, h, w) or a["directions"].shape != (h, w, 2) or a["coordinates"].shape[1:] != (n,):
                raise ValueError(f"arrays of inconsistent shapes: maps {a['maps'].shape}, directions "
                                 f"{a['directions'].shape}, coordinates {a['coordinates'].shape} for {n} modes "
                                 f"on a {w}x{h} px region")
            return cls(modes=m, maps=a["maps"], maps_std=a["maps_std"], directions=a["directions"],
                       reference=a["reference"], coordinates=a["coordinates"], channels_uv=a["channels_uv"],
                       std_px=a["std_px"], roi=tuple(doc["roi_px"]), fs=float(doc["fs_hz"]),
                       excitation=doc["excitation"], settings=doc["settings"])
        except (KeyError, TypeError, ValueError) as exc:
            raise FileFormatError(f"full-field file {os.fspath(json_path)!r} is incomplete or corrupt "
                                  f"({type(exc).__name__}: {exc})") from None


def _channel_grid(valid, max_channels):
    """(P, 2) row, column indices of measured pixels on a regular grid, at most ``max_channels``."""
    n = int(valid.sum())
    step = max(1, int(np.ceil(np.sqrt(n / max_channels))))
    while True:
        rows, cols = np.nonzero(valid[::step, ::step])
        if len(rows) <= max_channels:
            return np.stack([rows * step, cols * step], axis=1)
        step += 1


def modes(video, fs: float | None = None, *, roi=None, excitation: str = "auto", max_channels: int = 400,
          wavelength_px: float = 8.0, orientations: int = 4, smoothing_px: float | None = None,
          noise_grey: float | None = None, min_snr: float = 10.0, chunk_frames: int = 64,
          echo=None) -> FieldModes:
    """Modes of a video with a mode shape at every measured pixel.

    Args:
        video: a :class:`vgjax.io.Video` or ``(T, H, W)`` frames.
        fs: frame rate, Hz (default the video's; needed for arrays).
        roi: ``(x, y, w, h)`` px region (default the whole frame).
        excitation: ``"auto"`` (default), ``"free"`` or ``"ambient"`` (:func:`vgjax.identify`).
        max_channels: pixels identified as channels (a grid over the measured ones).
        wavelength_px: the phase filters' wavelength, px (:func:`vgjax.fullfield.displacement`).
        orientations: filter directions over 180°.
        smoothing_px: amplitude-weighted smoothing, px (default ``wavelength_px / 4``).
        noise_grey: image noise, grey levels (default estimated from the first frames).
        min_snr: lowest filter amplitude over its noise for a measured pixel.
        chunk_frames: frames per chunk (memory: about ``(2 orientations + 6) x chunk_frames x h x w``
            x 4 bytes).
        echo: called with a line before each step (e.g. ``print``); None: quiet.

    Returns:
        :class:`FieldModes`.

    Raises:
        InputError: no pixel can be measured, or no mode is found.

    Reference: module docstring; Fleet & Jepson 1990; ERA (Juang & Pappa 1985), SSI-cov
    (Peeters & De Roeck 1999); the ML fit of :func:`vgjax.refine_signals`.
    """
    import vgjax
    from vgjax.joint.motion import poles

    say = echo or (lambda line: None)
    frames, n, video_fs = video_frames(video)
    rate = video_fs if fs is None else validation.positive("fs", fs)
    if rate is None:
        raise InputError("fs: give the frame rate (Hz) for frames in an array")
    if excitation not in ("auto", "free", "ambient"):
        raise InputError(f"excitation must be 'auto', 'free' or 'ambient', got {excitation!r}")
    max_channels = validation.positive("max_channels", max_channels, integer=True)
    if n < 20:
        raise InputError(f"video: {n} frames are too few to identify modes (at least 20)")
    setup = field_setup(np.asarray(frames[0]), roi=roi, wavelength_px=wavelength_px, orientations=orientations,
                        smoothing_px=smoothing_px, noise_grey=noise_grey, min_snr=min_snr,
                        frames_for_noise=None if noise_grey is not None else np.asarray(frames[0:min(n, 16)]))
    valid = setup.valid
    if not valid.any():
        raise InputError(f"video: no pixel of the region {setup.roi} has texture enough for a phase measurement "
                         f"(filter amplitude above {min_snr:g} x its noise); try another wavelength_px or roi")
    grid = _channel_grid(valid, max_channels)
    x0, y0, w, h = setup.roi
    say(f"dense displacement of {int(valid.sum())} pixels, {n} frames; {len(grid)} channels for the poles")
    channels = np.empty((n, len(grid)), np.float64)
    for a, d in displacement_chunks(frames, setup, chunk_frames=chunk_frames):
        channels[a:a + len(d)] = d[:, grid[:, 0], grid[:, 1]]
    say(f"identifying {len(grid)} channels ({excitation} excitation)")
    found, diagram = vgjax.identify(channels, rate, excitation=excitation, return_diagram=True)
    if diagram.excitation_check is not None:
        say(diagram.excitation_check.describe())
    if found.n_modes == 0:
        raise InputError(f"video: no mode found in {n} frames of {len(grid)} pixels (no pole is stable in the "
                         "stabilization diagram; a longer or less noisy record is needed)")
    # one decision for both steps (identify's), the field being a displacement
    fit = vgjax.refine_signals(channels, rate, found, excitation=diagram.excitation)
    kind = fit.layout.excitation
    m = fit.modes
    t = np.arange(n) / rate
    if kind == "free":
        coords = np.exp(np.asarray(poles(m.frequency, m.damping))[None] * t[:, None])
        basis = np.concatenate([np.ones((n, 1)), coords.real, -coords.imag], axis=1)
    else:
        shapes = np.real(np.asarray(m.shapes)).T  # (P, n)
        centred = channels - channels.mean(axis=0)
        q = np.linalg.lstsq(shapes, centred.T, rcond=None)[0].T  # the modal filter
        q = q / np.maximum(np.sqrt(np.mean(q**2, axis=0)), 1e-300)
        coords = q.astype(complex)
        basis = np.concatenate([np.ones((n, 1)), q], axis=1)
    say(f"modal amplitudes of {int(valid.sum())} pixels given {m.n_modes} poles")
    k = basis.shape[1]
    BtB = basis.T @ basis
    Btd = np.zeros((k, h * w))
    dd = np.zeros(h * w)
    for a, d in displacement_chunks(frames, setup, chunk_frames=chunk_frames):
        flat = np.nan_to_num(d.reshape(len(d), -1).astype(np.float64))
        Btd += basis[a:a + len(d)].T @ flat
        dd += np.sum(flat**2, axis=0)
    scale = np.sqrt(np.diag(BtB))  # Jacobi-scaled: close or strongly damped poles make B^T B ill-conditioned
    cov = np.linalg.pinv(BtB / np.outer(scale, scale), hermitian=True) / np.outer(scale, scale)
    coef = cov @ Btd
    rss = np.maximum(dd - np.sum(coef * Btd, axis=0), 0.0)
    s2 = rss / max(n - k, 1)
    r = m.n_modes
    if kind == "free":
        maps = coef[1:1 + r] + 1j * coef[1 + r:1 + 2 * r]
        var = np.diag(cov)[1:1 + r] + np.diag(cov)[1 + r:1 + 2 * r]
    else:
        maps = coef[1:1 + r].astype(complex)
        var = np.diag(cov)[1:1 + r]
    maps_std = np.sqrt(var[:, None] * s2[None])
    mask = ~valid.ravel()
    maps[:, mask] = np.nan
    maps_std[:, mask] = np.nan
    settings = {"wavelength_px": setup.wavelength_px, "orientations": int(orientations),
                "smoothing_px": setup.smoothing_px, "noise_grey": setup.noise_grey, "min_snr": float(min_snr),
                "max_channels": max_channels, "excitation_asked": excitation,
                "excitation_check": None if diagram.excitation_check is None else diagram.excitation_check.to_dict(),
                "pixels_measured": int(valid.sum()), "frames": int(n)}
    ref = np.asarray(frames[0], np.float32)[y0:y0 + h, x0:x0 + w]
    return FieldModes(modes=m, maps=maps.reshape(r, h, w).astype(np.complex64),
                      maps_std=maps_std.reshape(r, h, w).astype(np.float32), directions=setup.directions,
                      reference=ref, coordinates=coords.astype(np.complex128),
                      channels_uv=np.stack([grid[:, 1] + x0, grid[:, 0] + y0], axis=1).astype(float),
                      std_px=setup.std_px, roi=setup.roi, fs=float(rate), excitation=kind, settings=settings)
