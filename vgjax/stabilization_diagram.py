"""Stabilization diagram and automatic choice of the physical modes.

One eigendecomposition of the Hankel Gram matrix serves every model order (the
factors are truncated, not recomputed); each order only costs a small eigenproblem,
and all orders are solved in one batched call.

A pole at order ``n`` is *stable* when a pole at the previous order lies within the
frequency, damping and MAC tolerances (Peeters & De Roeck 2001, "Stochastic system
identification for operational modal analysis: a review"). :func:`identify` keeps poles
that are stable, consistent (EMAC and MPC above thresholds, as pyyeti's ERA defaults)
and inside the damping range, clusters them by frequency and MAC, and returns one
representative per cluster that recurs over enough orders.

By default :func:`identify` first chooses the time horizon: at a high frame rate one
Hankel block spans a small fraction of a slow mode's period (150 fps, 29 block rows:
0.19 s against the 0.21 Hz mode's 4.8 s), which biases that mode's damping tenfold. It
decimates the data (zero-phase anti-aliasing FIR) to a rate a few times the highest mode
in range, so the same block rows span ten times as long.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, replace

import jax.numpy as jnp
import numpy as np

from vgjax.eigensystem import Modes, check_signal, mac, pair_modes, realize
from vgjax import validation
from vgjax.errors import InputError, ModelWarning, VgjaxWarning
from vgjax.excitation import ExcitationCheck, check_excitation, classify_excitation
from vgjax.linalg import few_blas_threads

__all__ = ["Stabilization", "stabilization", "identify", "decimate_signal", "auto_decimation"]

#: A stable pole whose free decay carries less energy than this many noise samples
#: (``E_r / sigma^2``; fitting a sinusoid to white noise alone gives about ``2 ln(T m)``) is
#: noise modelled by a high order, not a mode (ERA only: SSI-cov fixes no amplitude).
MIN_MODAL_ENERGY = 100.0
#: With more channels than one per this many samples (a grid of tracked points on a short
#: clip) :func:`identify` works on the leading principal components, this many samples each.
SAMPLES_PER_CHANNEL = 8
#: ``decimate="auto"`` keeps a rate of at least this many times the highest mode in range
#: (the new Nyquist frequency at 3x it, well inside the anti-aliasing filter's pass band).
AUTO_RATE_FACTOR = 6.0
#: ... and at least this many samples.
AUTO_MIN_SAMPLES = 300


@dataclass(frozen=True)
class Stabilization:
    """Poles of every model order (a stabilization diagram).

    Arrays have a leading order axis ``K`` and ``M = max(orders) // 2`` mode slots per order
    (slots beyond an order's modes are invalid, NaN).

    Attributes:
        orders: ``(K,)`` model orders.
        frequency: ``(K, M)`` Hz; damping: ``(K, M)`` ratio; emac, mpc: ``(K, M)``.
        shapes: ``(K, M, ...)`` complex modal amplitudes (see :class:`vgjax.Modes`).
        valid: ``(K, M)`` slot holds an oscillatory pole.
        stable_frequency, stable_damping, stable_shape: ``(K, M)`` flags against the previous order.
        singular_values: ``(max(orders),)`` leading singular values of ``H(0)``.
        fs: sampling rate of the data ERA saw, Hz (after any decimation).
        block_rows: Hankel block rows used.
        decimation: factor by which :func:`identify` decimated the data first (1: none);
            the data given to it were at ``fs * decimation``.
        kept_from_full_rate: frequencies (Hz) of modes that :func:`identify` found at the
            full rate but not in the decimated data (a short record loses samples), kept
            from the full-rate pass (their damping carries the full rate's horizon bias).
        method: ``"era"`` or ``"ssi-cov"``.
        excitation: ``"free"`` or ``"ambient"``, as :func:`identify` took the record.
        excitation_check: the :class:`vgjax.excitation.ExcitationCheck` behind an
            ``excitation="auto"`` decision (None when the excitation was given).
        principal_components: with more channels than the record supports, the number of
            leading principal components :func:`identify` worked on (0: the channels).
        noise_variance: ERA's noise level per sample and channel (NaN for SSI-cov).
        n_samples: samples of the data the diagram was made from.
        rejected: the stable poles :func:`identify` did not keep, one dict each (frequency
            Hz, damping, EMAC, MPC, modal energy over the noise, reason).
    """

    orders: np.ndarray
    frequency: np.ndarray
    damping: np.ndarray
    shapes: np.ndarray
    emac: np.ndarray
    mpc: np.ndarray
    valid: np.ndarray
    stable_frequency: np.ndarray
    stable_damping: np.ndarray
    stable_shape: np.ndarray
    singular_values: np.ndarray
    fs: float
    block_rows: int
    decimation: int = 1
    kept_from_full_rate: tuple = ()
    method: str = "era"
    excitation: str = "free"
    excitation_check: ExcitationCheck | None = None
    principal_components: int = 0
    noise_variance: float = float("nan")
    n_samples: int = 0
    rejected: tuple = ()

    @property
    def horizon_s(self) -> float:
        """Time span of one Hankel block column, s: ``block_rows / fs``."""
        return self.block_rows / self.fs

    def settings(self) -> dict:
        """The ERA horizon this diagram used, for a result's settings: decimation factor,
        rate (Hz), block rows and their time span (s)."""
        out = {"era_method": self.method, "era_decimation": int(self.decimation), "era_fs_hz": float(self.fs),
               "era_block_rows": int(self.block_rows), "era_horizon_s": float(self.horizon_s),
               "era_modes_kept_from_full_rate_hz": list(self.kept_from_full_rate), "excitation": self.excitation,
               "era_principal_components": int(self.principal_components),
               "rejected_poles": [dict(r) for r in self.rejected]}
        if self.excitation_check is not None:
            out["excitation_check"] = self.excitation_check.to_dict()
        return out

    @property
    def stable(self) -> np.ndarray:
        """``(K, M)``: stable in frequency, damping and shape."""
        return self.stable_frequency & self.stable_damping & self.stable_shape

    def modes_at(self, order: int) -> Modes:
        """The valid modes identified at one model order."""
        hits = np.nonzero(self.orders == order)[0]
        if hits.size == 0:
            raise InputError(f"order {order} is not in this diagram (orders {self.orders.tolist()})")
        slots = np.nonzero(self.valid[hits[0]])[0]
        return self.modes_from(np.full(slots.size, hits[0]), slots)

    def modes_from(self, order_index, slot_index) -> Modes:
        """The poles at ``(order_index[i], slot_index[i])`` as one :class:`vgjax.Modes`."""
        at = (np.asarray(order_index, int), np.asarray(slot_index, int))
        return Modes(frequency=jnp.asarray(self.frequency[at]), damping=jnp.asarray(self.damping[at]),
                     shapes=jnp.asarray(self.shapes[at]), emac=jnp.asarray(self.emac[at]),
                     mpc=jnp.asarray(self.mpc[at]))


def _stability_flags(freq, damp, shapes, valid, tol_frequency, tol_damping, tol_mac):
    """``(K, M)`` flags: each valid pole against the previous order's pole nearest in frequency."""
    K, M = freq.shape
    flat = shapes.reshape(K, M, -1)
    cur, prev = valid[1:], valid[:-1]  # (K-1, M): this order's and the previous order's poles
    with np.errstate(invalid="ignore", divide="ignore"):
        rel = np.abs(freq[1:, :, None] - freq[:-1, None, :]) / freq[1:, :, None]  # (K-1, M [this], M [previous])
    rel = np.where(cur[:, :, None] & prev[:, None, :], rel, np.inf)
    j = np.argmin(rel, axis=2)  # (K-1, M) the previous order's nearest pole
    paired = cur & np.any(prev, axis=1)[:, None]
    take = lambda a: np.take_along_axis(a[:-1], j, axis=1)  # noqa: E731  the paired pole's value, (K-1, M)
    a, b = flat[1:], np.take_along_axis(flat[:-1], j[:, :, None], axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):  # each pair's MAC, as mac() gives it
        mac_paired = np.abs(np.sum(np.conj(a) * b, axis=2)) ** 2 / (
            np.real(np.sum(np.conj(a) * a, axis=2)) * np.real(np.sum(np.conj(b) * b, axis=2)))
        flags = (np.min(rel, axis=2) <= tol_frequency,
                 np.abs(damp[1:] - take(damp)) <= tol_damping * np.maximum(np.abs(damp[1:]), 1e-12),
                 mac_paired >= 1.0 - tol_mac)
    first = np.zeros((1, M), bool)  # the first order has none to be stable against
    return tuple(np.concatenate([first, paired & flag]) for flag in flags)


@few_blas_threads
def stabilization(y, fs: float, orders=None, *, block_rows: int | None = None, tol_frequency: float = 0.01,
                  tol_damping: float = 0.05, tol_mac: float = 0.02, method: str = "era") -> Stabilization:
    """ERA (or SSI-cov) at many model orders from one decomposition: a stabilization diagram.

    Args:
        y: ``(T, ...)`` free-decay/impulse/correlation samples (ERA) or ambient responses
            (SSI-cov); trailing axes are channels.
        fs: sampling rate, Hz.
        orders: model orders (state dimensions); default ``2, 4, ..., min(60, limit)``.
        block_rows: Hankel block rows (default from the channel count and the top order).
        tol_frequency: relative frequency change allowed between neighbouring orders.
        tol_damping: relative damping change allowed.
        tol_mac: ``1 - MAC`` allowed.
        method: ``"era"`` (:func:`vgjax.era`) or ``"ssi-cov"`` (:func:`vgjax.ssi_cov`).

    Returns:
        :class:`Stabilization`.

    Reference: Juang & Pappa 1985 (ERA); Peeters & De Roeck 1999 (SSI-cov); Peeters & De
    Roeck 2001 (stability criteria).
    """
    y2, channel_shape, fs, r, orders = check_signal(y, fs, orders, block_rows, method=method)
    out = {k: np.asarray(v) for k, v in realize(y2, fs, orders, r, method).items()}
    valid = out["valid"]
    nan = np.where(valid, 0.0, np.nan)
    K, M = valid.shape
    shapes = out["shapes"].reshape(K, M, *channel_shape)
    freq, damp = out["frequency"] + nan, out["damping"] + nan
    sf, sd, ss = _stability_flags(freq, damp, shapes, valid, tol_frequency, tol_damping, tol_mac)
    return Stabilization(orders=np.asarray(orders), frequency=freq, damping=damp, shapes=shapes,
                         emac=out["emac"] + nan, mpc=out["mpc"] + nan, valid=valid, stable_frequency=sf,
                         stable_damping=sd, stable_shape=ss, singular_values=out["singular_values"],
                         fs=float(fs), block_rows=r, method=method, noise_variance=float(out["noise_variance"]),
                         n_samples=int(y2.shape[0]))


def decimate_signal(y, q: int):
    """Zero-phase anti-aliased decimation by an integer factor along axis 0.

    A Hamming-windowed sinc low-pass FIR (``20 q + 1`` taps, cut-off at 0.8 of the new
    Nyquist frequency) applied forwards without delay, the record extended at both ends by
    point reflection (``2 y[0] - y[k]``, as ``scipy.signal.filtfilt``'s odd padding) so that
    a free decay keeps its first samples; then every ``q``-th sample from sample 0, so the
    time origin stays at the first sample.

    Args:
        y: ``(T, ...)`` samples, time along axis 0 (NaN not allowed).
        q: decimation factor (1 returns ``y`` unchanged).

    Returns:
        ``(ceil(T / q), ...)`` NumPy array at ``fs / q``.

    Reference: Oppenheim & Schafer, *Discrete-Time Signal Processing*, Sec. 4.6 and 7.5.
    """
    y = np.asarray(y, dtype=float)
    q = int(q)
    if q < 1:
        raise InputError(f"decimate must be a positive integer factor, got {q}")
    if q == 1:
        return y
    half = 10 * q
    if y.shape[0] <= half:
        raise InputError(f"y has {y.shape[0]} samples: too few to decimate by {q} (needs more than {half})")
    n = np.arange(-half, half + 1)
    taps = 0.8 / q * np.sinc(0.8 * n / q) * np.hamming(2 * half + 1)
    taps /= taps.sum()
    flat = y.reshape(y.shape[0], -1)
    ext = np.concatenate([2 * flat[:1] - flat[half:0:-1], flat, 2 * flat[-1:] - flat[-2:-half - 2:-1]])
    # filtered sample k is sum_j taps[j] ext[k + j]; only every q-th is needed
    keep = np.arange(0, y.shape[0], q)
    windows = keep[:, None] + np.arange(2 * half + 1)[None, :]
    out = np.einsum("kjc,j->kc", ext[windows], taps)
    return out.reshape(keep.size, *y.shape[1:])


def auto_decimation(fs: float, n_samples: int, f_top_hz: float) -> int:
    """The factor ``decimate="auto"`` uses: the largest that keeps the rate at least
    ``AUTO_RATE_FACTOR`` (6) times ``f_top_hz`` and ``AUTO_MIN_SAMPLES`` (300) samples."""
    if not (np.isfinite(f_top_hz) and f_top_hz > 0):
        return 1
    q = int(np.floor(fs / (AUTO_RATE_FACTOR * f_top_hz)))
    return max(1, min(q, n_samples // AUTO_MIN_SAMPLES))


@few_blas_threads
def identify(y, fs: float, *, orders=None, block_rows: int | None = None, frequency_range=None,
             damping_range=(0.0, 0.2), emac_min: float = 0.5, mpc_min: float = 0.0, tol_frequency: float = 0.01,
             tol_damping: float = 0.05, tol_mac: float = 0.02, min_fraction: float = 0.3,
             decimate: int | str | None = "auto", excitation: str = "auto", return_diagram: bool = False):
    """Automatic modal identification: the physical modes, chosen from a stabilization diagram.

    **The excitation decides the method**: a free decay (or impulse response, or NExT
    correlations) is identified by ERA, an ambient (stationary, output-only) response by
    covariance-driven SSI (:func:`vgjax.ssi_cov`). ``excitation="auto"`` (default) decides
    from the data (:func:`vgjax.excitation.classify_excitation` on the modes of a first
    ERA pass, and of an SSI-cov pass when ERA's look free: a free decay's band-passed
    envelope is a smooth exponential, an ambient response's fades at random); the diagram
    records the decision and its statistic.

    A pole is a candidate when it is stable against the previous order (frequency,
    damping and MAC) with a damping ratio inside ``damping_range``. Candidates are
    clustered (frequency within ``tol_frequency`` and MAC >= ``1 - 5 tol_mac`` to the
    cluster's first member); a cluster that holds poles from at least ``min_fraction`` of the
    orders is a mode when (ERA) its free decay carries at least ``MIN_MODAL_ENERGY`` (100)
    noise samples' energy — the noise a high order models is stable across orders too, and
    with few channels its shapes are, so this is what tells it from a mode — and its median
    EMAC >= ``emac_min`` and MPC >= ``mpc_min``. MPC is no filter by default: complex modes
    (non-proportional damping, rolling shutter, channels sampled at offsets) are physical.
    A stable cluster rejected by EMAC or MPC is named in a ``ModelWarning``; every rejected
    one is listed in ``diagram.rejected``. Each mode is reported by its member nearest the
    cluster's median frequency and damping.

    The time horizon comes first (``decimate="auto"``): the data are decimated
    (:func:`decimate_signal`) to a rate of at least 6 times the highest frequency of interest, the
    top of ``frequency_range`` or, without one, the highest mode a first pass at the full
    rate finds. The same block rows then span ``q`` times as long, which removes most of
    ERA's damping bias on slow modes (antenna preset, 150 fps, 0.21 Hz mode: ζ 0.29 % at
    the full rate, 0.03 % after decimation by 10, true 0.03 %;
    ``benchmarks/era_block_rows.py``). The diagram records the factor and the rate. A mode
    the first pass found but the decimated data do not (a record only a few periods of
    it long) is kept from the first pass, and the diagram lists it.

    Args:
        y: ``(T, ...)`` samples; trailing axes are channels. With more channels than one
            per ``SAMPLES_PER_CHANNEL`` (8) samples (a grid of tracked points on a short
            clip) the identification runs on that many leading principal components and the
            shapes are mapped back to every channel (a warning says so).
        fs: sampling rate, Hz.
        orders: as in :func:`stabilization`.
        block_rows: as in :func:`stabilization`.
        frequency_range: ``(low, high)`` Hz; default ``(0, 0.45 fs)``.
        damping_range: ``(low, high)`` damping ratios accepted.
        emac_min: lowest median EMAC of a kept mode (pyyeti's default).
        mpc_min: lowest median MPC of a kept mode (default 0: none; pyyeti's is 0.7).
        min_fraction: fraction of the orders a mode must appear in.
        decimate: ``"auto"`` (default), an integer factor, or None (1: the data as given).
        excitation: ``"auto"`` (default), ``"free"`` (ERA) or ``"ambient"`` (SSI-cov).
        return_diagram: also return the :class:`Stabilization`.

    Returns:
        :class:`vgjax.Modes` sorted by frequency (and the diagram if asked). ERA's shapes
        are the modal amplitudes at the first sample, in the data's units, whatever the
        decimation; SSI-cov's are scaled to unit peak.
    """
    options = dict(orders=orders, block_rows=block_rows, frequency_range=frequency_range,
                   damping_range=damping_range, emac_min=emac_min, mpc_min=mpc_min, tol_frequency=tol_frequency,
                   tol_damping=tol_damping, tol_mac=tol_mac, min_fraction=min_fraction)
    fs = float(fs)
    check_excitation(excitation)
    y_in = validation.array("y", y, min_ndim=1)
    T, channel_shape = y_in.shape[0], tuple(y_in.shape[1:])
    m = int(np.prod(channel_shape))
    cap = max(1, T // SAMPLES_PER_CHANNEL)
    if m > cap and not validation.is_traced(y_in):  # a grid of points on a short clip: its principal components
        flat = np.asarray(y_in, float).reshape(T, m)
        flat = flat - flat.mean(axis=0)  # the offsets are no motion (and would lead the components)
        basis = _principal_directions(flat, cap)  # (m, cap)
        warnings.warn(f"identify: {m} channels on {T} samples: identified on their {cap} principal components "
                      f"(one per {SAMPLES_PER_CHANNEL} samples); the shapes are mapped back to every channel",
                      VgjaxWarning, stacklevel=2)
        modes, diagram = identify(flat @ basis, fs, decimate=decimate, excitation=excitation, return_diagram=True,
                                  **options)
        shapes = (np.asarray(modes.shapes) @ basis.T).reshape(modes.n_modes, *channel_shape)
        modes = Modes(frequency=modes.frequency, damping=modes.damping, shapes=jnp.asarray(shapes), emac=modes.emac,
                      mpc=modes.mpc)
        diagram = replace(diagram, principal_components=cap)
        return (modes, diagram) if return_diagram else modes
    if decimate is not None and not (isinstance(decimate, str) and decimate == "auto") and (
            isinstance(decimate, (bool, str)) or not isinstance(decimate, (int, np.integer)) or decimate < 1):
        raise InputError(f"decimate must be 'auto', a positive integer or None, got {decimate!r}")
    full_rate = {}  # method -> (modes, diagram) of y as given: each computed once

    def at_full_rate(method, y=y, fs=fs):  # the data as given (bound now: y is decimated below)
        if method not in full_rate:
            full_rate[method] = _identify(y, fs, method=method, **options)
        return full_rate[method]

    first, check = None, None
    if excitation == "auto":  # ERA's modes, then (if they look free) SSI-cov's: ERA on ambient data can miss the
        first = at_full_rate("era")[0]  # strongest modes, and a free decay is free to both
        check = classify_excitation(y, fs, np.asarray(first.frequency), np.asarray(first.damping))
        if check.kind == "free":
            ssi = at_full_rate("ssi-cov")[0]
            second = classify_excitation(y, fs, np.asarray(ssi.frequency), neighbours=np.asarray(first.frequency))
            check = second if second.kind == "ambient" or not np.isfinite(check.statistic) else check
        excitation = check.kind
    method = "ssi-cov" if excitation == "ambient" else "era"
    if decimate == "auto" and (first is None or method == "ssi-cov"):
        first = at_full_rate(method)[0]
    if decimate is None:
        q = 1
    elif isinstance(decimate, str):
        if frequency_range is not None:
            f_top = float(frequency_range[1])
        else:
            f_top = float(np.max(np.asarray(first.frequency))) if first.n_modes else np.nan
        q = auto_decimation(fs, np.shape(y)[0], f_top)
    else:
        q = int(decimate)
    if not (isinstance(decimate, str) and decimate == "auto"):
        first = None  # no full-rate pass to keep modes from
    if q > 1:
        check_signal(y, fs, None, None)
        y = decimate_signal(y, q)
    modes, diagram = at_full_rate(method) if q == 1 else _identify(y, fs / q, method=method, **options)
    kept = np.zeros(0, int)
    if first is not None and q > 1 and first.n_modes:  # a mode the shorter decimated record loses stays in
        kept = np.nonzero(pair_modes(modes, first, frequency_tol=0.02) < 0)[0]
        if kept.size:
            extra = first.select(kept)
            both = [jnp.concatenate([getattr(modes, k), getattr(extra, k)]) for k in
                    ("frequency", "damping", "shapes", "emac", "mpc")]
            modes = Modes(*both).select(np.argsort(np.asarray(both[0])))
    diagram = replace(diagram, decimation=q, excitation=excitation, excitation_check=check,
                      kept_from_full_rate=tuple(float(f) for f in np.asarray(first.frequency)[kept]) if kept.size else ())
    final = np.asarray(modes.frequency)
    for r in diagram.rejected:
        if r["reason"] in ("EMAC", "MPC") and not np.any(np.abs(final - r["frequency_hz"])
                                                        <= 2 * tol_frequency * r["frequency_hz"]):
            limit = emac_min if r["reason"] == "EMAC" else mpc_min
            warnings.warn(f"identify: a stable pole at {r['frequency_hz']:.4g} Hz (damping {100 * r['damping']:.3g} %, "
                          f"in {r['orders']} orders) was not kept: its {r['reason']} {r[r['reason'].lower()]:.2f} is "
                          f"below {limit:g}; lower {r['reason'].lower()}_min to keep it", ModelWarning, stacklevel=2)
    return (modes, diagram) if return_diagram else modes


def _principal_directions(flat, k: int) -> np.ndarray:
    """``(m, k)`` orthonormal leading right singular vectors of ``flat (T, m)``: from the
    eigendecomposition of the smaller Gram matrix (``(T, T)`` or ``(m, m)``; a fraction of
    the SVD's time), or the SVD itself where it is too close to singular for the ``k`` kept."""
    T, m = flat.shape
    evals, U = np.linalg.eigh(flat @ flat.T if T < m else flat.T @ flat)
    top = np.argsort(evals)[::-1][:k]
    if evals[top[-1]] > 1e-8 * evals[top[0]] > 0:
        return flat.T @ (U[:, top] / np.sqrt(evals[top])) if T < m else U[:, top]
    return np.linalg.svd(flat, full_matrices=False)[2][:k].T


def modal_energy(diagram: Stabilization, k, j):
    """The free decay's energy of the pole at ``(k, j)`` over ERA's noise variance:
    ``sum_t ||Re(shape e^(lambda t))||^2 / sigma^2 ~ ||shape||^2 (1 - |z|^(2T)) / (2 (1 - |z|^2) sigma^2)``
    (NaN for SSI-cov)."""
    if not np.isfinite(diagram.noise_variance) or diagram.noise_variance <= 0:
        return np.nan
    z_abs = np.exp(-diagram.damping[k, j] * 2 * np.pi * diagram.frequency[k, j] / diagram.fs)
    amp2 = float(np.sum(np.abs(diagram.shapes[k, j]) ** 2))
    decay = diagram.n_samples if z_abs >= 1 else (1 - z_abs ** (2 * diagram.n_samples)) / (1 - z_abs**2)
    return 0.5 * amp2 * decay / diagram.noise_variance


def _identify(y, fs, *, orders, block_rows, frequency_range, damping_range, emac_min, mpc_min, tol_frequency,
              tol_damping, tol_mac, min_fraction, method):
    """:func:`identify` on the data as given, one method: ``(modes, diagram)``. The stable
    poles that recur over enough orders but fail the modal energy, EMAC or MPC test are
    listed in ``diagram.rejected``."""
    diagram = stabilization(y, fs, orders, block_rows=block_rows, tol_frequency=tol_frequency,
                            tol_damping=tol_damping, tol_mac=tol_mac, method=method)
    lo, hi = (0.0, 0.45 * diagram.fs) if frequency_range is None else map(float, frequency_range)
    dlo, dhi = map(float, damping_range)
    with np.errstate(invalid="ignore"):
        cand = (diagram.valid & diagram.stable & (diagram.damping >= dlo) & (diagram.damping <= dhi)
                & (diagram.frequency >= lo) & (diagram.frequency <= hi))
    ks, js = np.nonzero(cand)
    order = np.argsort(diagram.frequency[ks, js])
    ks, js = ks[order], js[order]
    freq, shapes = diagram.frequency[ks, js], diagram.shapes[ks, js]
    same_shape = mac(shapes, shapes) >= 1.0 - 5 * tol_mac  # (candidates, candidates)
    members: list[list[int]] = []  # candidates by cluster, its first member first
    for i, f in enumerate(freq):
        for cl in members:
            if abs(f - freq[cl[0]]) <= tol_frequency * f and same_shape[i, cl[0]]:
                cl.append(i)
                break
        else:
            members.append([i])
    clusters = [[(ks[i], js[i]) for i in cl] for cl in members]
    n_orders = len(diagram.orders)
    picks, rejected = [], []
    for cl in clusters:
        if len({k for k, _ in cl}) < max(2, min_fraction * n_orders):
            continue
        f = np.array([diagram.frequency[k, j] for k, j in cl])
        d = np.array([diagram.damping[k, j] for k, j in cl])
        score = np.abs(f / np.median(f) - 1) + np.abs(d / np.median(d) - 1) * tol_frequency / tol_damping
        k, j = cl[int(np.argmin(score))]
        emac = float(np.median([diagram.emac[a, b] for a, b in cl]))
        mpc = float(np.median([diagram.mpc[a, b] for a, b in cl]))
        energy = modal_energy(diagram, k, j)
        reason = ("energy" if energy < MIN_MODAL_ENERGY else "EMAC" if not emac >= emac_min
                  else "MPC" if not mpc >= mpc_min else None)
        if reason is None:
            picks.append((k, j))
        else:
            rejected.append({"frequency_hz": float(diagram.frequency[k, j]), "damping": float(diagram.damping[k, j]),
                             "emac": emac, "mpc": mpc, "energy_over_noise": None if np.isnan(energy) else energy,
                             "orders": len({a for a, _ in cl}), "reason": reason})
    picks.sort(key=lambda kj: diagram.frequency[kj])
    kept_f = np.array([diagram.frequency[kj] for kj in picks])
    rejected = [r for r in rejected  # a second cluster of a kept mode (its shape drifted over orders) is no news
                if not np.any(np.abs(kept_f - r["frequency_hz"]) <= 2 * tol_frequency * r["frequency_hz"])]
    diagram = replace(diagram, rejected=tuple(rejected))
    return diagram.modes_from([k for k, _ in picks], [j for _, j in picks]), diagram
