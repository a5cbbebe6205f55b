"""Free decay or ambient response? A decision from the data, before the model is chosen.

A free decay is deterministic: band-passed around one of its modes it is a damped
sinusoid whose envelope is a smooth exponential, ``log e(t) = a - sigma t``, however light
the damping. An ambient (stationary, randomly excited) response band-passed around a mode
is a narrow-band random process: its envelope fades and swells at random (a Rayleigh
amplitude; ``log e`` has a standard deviation of about 0.56 once the record spans several
correlation times ``1 / (zeta omega)``). The statistic is, per mode, the scatter of the
log-envelope about a quadratic trend (an exponential decay, or one whose damping changes
smoothly with amplitude), over the part of the record where the envelope stands at least
``SNR_FLOOR`` times above the band's noise, less the scatter that noise alone gives; the
record is ambient when any mode's exceeds ``AMBIENT_SCATTER``. The envelope is that of one
modal channel per band: the ``MAX_BAND_CHANNELS`` channels where the band is strongest
(each scaled by its broadband level) combined along their dominant direction in the band,
so that many noisy channels (a video's pixels) average their noise down. The band's noise
level is the modal channel's spectral median over ``ln 2`` (a periodogram ordinate is
exponential) ``RING`` (12 to 36) filter widths away, clear of the other candidates:
coloured noise is judged at its level there, and a lightly damped mode's own spectral
tail, which nearer in stands above a low noise floor, is not taken for noise (it was: a
10 s ambient video read as a free decay). The noise's share of the scatter is subtracted
with twice its own sampling spread (over the envelope's independent values), so that a
free decay's noise does not reach the threshold by chance. Free decays give 0.00 (white,
AR(1) or common-mode noise across channels, light or heavy damping, amplitude-dependent
damping, 0.05–1 noise-to-amplitude), the KOMA shear frame's 300 s ambient records
0.12–0.40, the Heritage Court Tower's 0.33–0.48.

A record much shorter than a mode's correlation time looks like a free decay to this test,
and to any other: its damping cannot be identified as ambient data either. A band whose
usable envelope is shorter than ``MIN_SPAN`` filter time constants, or whose filter is wider
than a quarter of its frequency (no envelope: a few cycles), is not tested; a record
with no testable band is taken as a free decay (and says so). What ``identify``'s default
decides, over records made in other ways than the fit's model (``python
benchmarks/excitation.py``, ``benchmarks/results/excitation.md``): every free decay free
(white, AR(1), common-mode noise, drift, amplitude-dependent damping; 93 records); ambient
200-channel 10 s records 10 of 10, the shear frame at 15 correlation times (300 s) 10 of
10 and at 6 (120 s) 8 of 10, one channel of 60 s 7 of 10, three channels of 10 s 3 of 10
(there ERA and SSI-cov often find no mode to test), the Heritage Court Tower's two setups.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vgjax.errors import InputError

__all__ = ["ExcitationCheck", "classify_excitation", "EXCITATIONS", "AMBIENT_SCATTER", "SNR_FLOOR",
           "MIN_CORRELATION_TIMES", "EARLY_ENERGY"]

#: What ``excitation=`` accepts.
EXCITATIONS = ("free", "ambient", "auto")
#: Log-envelope scatter (beyond the noise's share) above which a mode counts as ambiently excited.
AMBIENT_SCATTER = 0.05
#: Envelope samples below this multiple of the band's noise envelope are left out.
SNR_FLOOR = 4.0
#: With the modes' damping given, a band is tested only where the record spans this many of
#: its mode's correlation times ``1 / (2 pi zeta f)``.
MIN_CORRELATION_TIMES = 3.0
#: A band is tested only where its usable envelope spans this many of the band-pass
#: filter's time constants ``1 / (2 pi width)`` (fewer values are not independent).
MIN_SPAN = 4.0
#: A mode whose peak in the untapered spectrum stands this many times higher than in the Hann-tapered
#: one (both relative to their broadband level; about 1 for a stationary response) is a decay that is
#: over early in the record: its filter width is read from the untapered spectrum.
EARLY_ENERGY = 4.0
#: At most this many channels, the strongest in a band, are combined into its modal channel.
MAX_BAND_CHANNELS = 32
#: The band's noise level is read this many band-pass widths away (inner, outer edge), clear of
#: the other candidates by the inner distance: a third of it where too few bins remain.
RING = (12.0, 36.0)


@dataclass(frozen=True)
class ExcitationCheck:
    """The outcome of :func:`classify_excitation`.

    Attributes:
        kind: ``"free"`` or ``"ambient"``.
        frequency_hz: ``(n,)`` the modes tested. scatter: ``(n,)`` standard deviation of
            each mode's log-envelope about its straight-line fit (NaN: too few samples
            above the noise, or a neighbour inside its band).
        statistic: the largest scatter; threshold: :data:`AMBIENT_SCATTER`.
    """

    kind: str
    frequency_hz: np.ndarray
    scatter: np.ndarray
    statistic: float
    threshold: float = AMBIENT_SCATTER

    def describe(self) -> str:
        """One line for the user."""
        if not np.isfinite(self.statistic):
            return f"excitation: {self.kind} (no mode could be tested: taken as a free decay)"
        rel = ">" if self.kind == "ambient" else "<="
        return (f"excitation: {self.kind} (largest log-envelope scatter {self.statistic:.2f} {rel} {self.threshold:g}, "
                f"{int(np.sum(np.isfinite(self.scatter)))} mode band(s) tested)")

    def to_dict(self) -> dict:
        return {"excitation": self.kind, "envelope_scatter": [None if not np.isfinite(v) else float(v)
                                                              for v in self.scatter],
                "tested_frequencies_hz": [float(f) for f in self.frequency_hz],
                "statistic": None if not np.isfinite(self.statistic) else float(self.statistic),
                "threshold": self.threshold}


def check_excitation(excitation) -> str:
    """Validate an ``excitation=`` argument."""
    if excitation not in EXCITATIONS:
        raise InputError(f"excitation must be one of {EXCITATIONS}, got {excitation!r}")
    return excitation


def _smoothed_periodogram(x, fs: float, window: bool = True):
    """``(freq, psd)``: the channels' Hann-windowed (``window``; else unwindowed)
    periodograms, each divided by its median (its broadband level: channels in other units,
    or that hold only noise, such as most of a field's principal components, neither
    dominate nor flatten the sum), summed, and smoothed over ``max(3, T // 2000)`` bins
    (Daniell): the peaks keep the record's own resolution, ``1 / T``."""
    T = x.shape[0]
    taper = np.hanning(T)[:, None] if window else 1.0
    P = np.abs(np.fft.rfft((x - x.mean(axis=0)) * taper, axis=0)) ** 2
    P = (P / np.maximum(np.median(P[1:], axis=0), np.finfo(float).tiny)).sum(axis=1)
    k = max(3, T // 2000) | 1
    return np.fft.rfftfreq(T, 1.0 / fs), np.convolve(P, np.ones(k) / k, mode="same")


def _peak_index(freq, psd, f: float) -> int:
    """The bin of the spectral peak nearest ``f`` (the highest within two bins)."""
    k = int(np.clip(np.round(f / (freq[1] - freq[0])), 1, len(freq) - 2))
    lo_, hi_ = max(1, k - 2), min(len(freq) - 1, k + 3)
    return lo_ + int(np.argmax(psd[lo_:hi_]))


def _peak(freq, psd, f: float) -> float:
    """The height of the spectral peak nearest ``f``."""
    return float(psd[_peak_index(freq, psd, f)])


def _half_power_width(freq, psd, f: float) -> float:
    """Half the width (Hz) at half the height of the spectral peak nearest ``f``."""
    df = freq[1] - freq[0]
    k = _peak_index(freq, psd, f)
    half = psd[k] / 2
    left, right = k, k
    while left > 0 and psd[left] > half:
        left -= 1
    while right < len(psd) - 1 and psd[right] > half:
        right += 1
    return max(0.5 * (right - left) * df, df)


def classify_excitation(y, fs: float, frequency, damping=None, *, neighbours=None) -> ExcitationCheck:
    """Decide whether ``y`` is a free decay or an ambient response.

    Args:
        y: ``(T, ...)`` samples (NaN are treated as 0 after removing each channel's mean).
        fs: sampling rate, Hz. frequency: ``(n,)`` the modes to test, Hz (e.g. a first
            identification). Each is band-passed by a Gaussian of standard deviation the
            half-power half-width of its peak in the record's smoothed spectrum (Hann-tapered;
            untapered where the peak stands ``EARLY_ENERGY`` times higher there: a decay
            that is over early in the record, where the taper is 0) (at least
            ``2 / T``; at most a quarter of the distance to the next candidate more than
            ``1 / T`` away, so that no two modes beat in one band): its impulse
            response does not ring, and a free decay's exponential envelope stays
            exponential through it. Two candidates the spectrum resolves without a dip
            between them are one mode (a first pass on ambient data often splits one).
        damping: optional ``(n,)`` the modes' damping ratios (e.g. the first
            identification's): a band is tested only where the record spans at least
            ``MIN_CORRELATION_TIMES`` of its mode's correlation times ``1 / (2 pi zeta f)``
            (a shorter record cannot show random fading, and a beat with an unresolved
            neighbour would read as one). The filter widths come from the data.
        neighbours: optional ``(k,)`` further modes, Hz (e.g. another identification's),
            not tested but bounding the bands as the candidates do.

    Returns:
        :class:`ExcitationCheck`.
    """
    x = np.asarray(y, float).reshape(np.shape(y)[0], -1)
    T = x.shape[0]
    with np.errstate(invalid="ignore"):
        x = np.nan_to_num(x - np.nanmean(x, axis=0))
    f = np.atleast_1d(np.asarray(frequency, float))
    zeta = np.full(f.shape, np.nan) if damping is None else np.broadcast_to(np.asarray(damping, float), f.shape)
    valid = np.isfinite(f) & (f > 0) & (f < 0.5 * fs)
    f, zeta = f[valid], zeta[valid]
    if T < 64 or f.size == 0:
        return ExcitationCheck("free", f, np.full(f.shape, np.nan), np.nan)
    duration = T / fs
    wf, psd = _smoothed_periodogram(x, fs)
    # the filter widths from the data, not the start's damping; from the untapered spectrum where a peak
    # stands EARLY_ENERGY times higher there. A free decay that is over near the record's start, where the
    # Hann taper is 0, all but vanishes from the tapered spectrum, and what is left can be hertz wide (a
    # 29 Hz mode at 0.3 % in 30 s: 6 Hz; its band held a neighbour, and the beat read as ambient)
    _, untapered = _smoothed_periodogram(x, fs, window=False)
    width = np.array([_half_power_width(wf, untapered if _peak(wf, untapered, fr) > EARLY_ENERGY * _peak(wf, psd, fr)
                                        else psd, fr) for fr in f])
    resolution = (max(3, T // 2000) + 2) / duration  # the smoothed periodogram's (smoothing + Hann lobe), Hz
    order = np.argsort(-np.interp(f, wf, psd))  # strongest first
    tested = []
    for r in order:
        same = False
        for j in tested:
            lo_, hi_ = sorted((f[r], f[j]))
            if hi_ - lo_ <= 1.0 / duration:
                same = True  # one pole found twice
            elif hi_ - lo_ > resolution:  # resolvable: two modes only if the spectrum dips between them
                between = psd[(wf >= lo_) & (wf <= hi_)]
                same = between.size > 0 and between.min() > 0.5 * min(np.interp(lo_, wf, psd), np.interp(hi_, wf, psd))
            if same:
                break
        if not same:
            tested.append(r)
    tested.sort(key=lambda r: f[r])
    f, width, zeta = f[tested], width[tested], zeta[tested]
    others = f  # the distinct candidates (and the neighbours) bound each other's bands: no two modes beat in one
    if neighbours is not None:
        others = np.concatenate([f, np.atleast_1d(np.asarray(neighbours, float))])
    scatter = np.full(f.shape, np.nan)
    F = np.fft.fft(x, axis=0)
    freq = np.fft.fftfreq(T, 1.0 / fs)
    power = np.abs(F) ** 2
    scale = np.sqrt(np.maximum(np.median(power[1: T // 2], axis=0), np.finfo(float).tiny))  # (m,) broadband level
    scaled_power = power / scale**2
    t_all = np.arange(T) / fs
    for r in range(f.size):
        apart = np.abs(others - f[r])
        apart = apart[apart > 1.0 / duration]
        gap = np.min(apart) if apart.size else np.inf
        sd = min(max(width[r], 2.0 / duration), gap / 4.0)  # Gaussian band-pass, standard deviation in Hz
        gain = np.exp(-0.5 * ((freq - f[r]) / sd) ** 2) * (freq > 0)
        # the channels where the mode is strongest (each scaled by its broadband level), combined
        # along their dominant direction in the band: one modal channel, its noise averaged down
        strongest = np.argsort(-np.sum(scaled_power * gain[:, None] ** 2, axis=0))[:MAX_BAND_CHANNELS]
        Fs = F[:, strongest] / scale[strongest]
        band = Fs * gain[:, None]  # its dominant right singular vector: the top eigenvector of its Gram matrix
        u = np.linalg.eigh(band.conj().T @ band)[1][:, -1] if strongest.size > 1 else np.ones(1)
        Fz = Fs @ u
        env = np.abs(np.fft.ifft(2 * Fz * gain))
        # the noise level near the band, where neither this mode's spectral tail nor another mode is
        away = np.abs(freq - f[r])
        clear = (freq > 0) & np.all(np.abs(freq[:, None] - others[None, :]) > RING[0] * sd, axis=1)
        ring = clear & (away > RING[0] * sd) & (away < RING[1] * sd)
        if ring.sum() < 16:
            ring = (freq > 0) & (away > RING[0] * sd / 3) & (away < RING[1] * sd / 3)
        floor = (np.median(np.abs(Fz[ring]) ** 2) if ring.sum() >= 16 else np.median(np.abs(Fz[1: T // 2]) ** 2)) / np.log(2)
        noise_env = 2.0 * np.sqrt(floor * np.sum(gain**2)) / T  # rms envelope of the band-passed noise
        tau = 1.0 / (2 * np.pi * sd)  # the filter's impulse response: its standard deviation, s
        keep = (env > SNR_FLOOR * noise_env) & (t_all > 3 * tau) & (t_all < duration - 3 * tau)
        if keep.sum() < max(16, 0.1 * T) or keep.sum() / fs < MIN_SPAN * tau or sd > f[r] / 4:
            continue  # too few independent envelope values, or a band too wide for an envelope
        if zeta[r] > 0 and duration * 2 * np.pi * zeta[r] * f[r] < MIN_CORRELATION_TIMES:
            continue  # shorter than a few correlation times: fading cannot be told from a beat
        t, le = t_all[keep], np.log(env[keep])
        trend = np.polyval(np.polyfit(t, le, 2), t)  # exponential decay, or a smooth change of damping
        noise_var = np.mean((noise_env / env[keep]) ** 2) / 2  # what the noise alone scatters log e by
        independent = max(keep.sum() / fs * 2 * np.sqrt(np.pi) * sd, 1.0)  # the band's noise: 1 / (2 sqrt(pi) sd) s apart
        spread = noise_var * np.sqrt(2.0 / independent)  # the sampling spread of that share
        scatter[r] = float(np.sqrt(max(np.var(le - trend) - noise_var - 2.0 * spread, 0.0)))
    stat = float(np.nanmax(scatter)) if np.isfinite(scatter).any() else np.nan
    kind = "ambient" if np.isfinite(stat) and stat > AMBIENT_SCATTER else "free"
    return ExcitationCheck(kind, f, scatter, stat)
