"""Ambient (output-only) maximum likelihood: the stochastic modal model of a stationary
response, fitted to the record's Fourier transform in bands around the modes.

Under ambient excitation the response is a stationary process, not a free decay: its
modal content is in its spectral density. For a band around one mode (or a few close
ones) the FFT ordinates ``Y_k`` of the record are, to a good approximation, independent
zero-mean complex Gaussian vectors with covariance

    ``E[Y_k Y_k^H] = Phi H_k S H_k^H Phi^T + diag(s_e)``,

``H_k = diag(h_r(omega_k))`` the modal transfer functions
``h_r = (i omega)^q / (omega_r^2 - omega^2 + 2 i zeta_r omega_r omega)`` (``q`` = 0, 1, 2
for displacement, velocity, acceleration), ``Phi`` the real mode shapes, ``S`` the
Hermitian spectral density of the modal forces (constant over the band) and ``s_e`` the
measurement noise density per channel (or per channel group). The negative
log-likelihood of the band is the Whittle likelihood

    ``sum_k [log det E_k + Y_k^H E_k^-1 Y_k]``

(Whittle 1953; for modal identification the fast Bayesian FFT method, Au 2011, MSSP
25(7), and Au 2012, MSSP 26, for close modes). Each band is its own small problem: the
frequencies, damping ratios, shapes, ``S`` and ``s_e`` of its modes, minimised by a damped
Newton method (the Hessian by central differences of the exact JAX gradient; each noise
density held above ``NOISE_FLOOR`` of its band power), ``Phi`` normalised by fixing its
largest start component to 1. The covariance is the inverse Hessian (the Fisher information of a
correct model); the robust one is the sandwich with the per-ordinate scores (the
ordinates are independent, so no lag window is needed), times ``K / (K - p)`` for the
band's ``K`` ordinates and ``p`` parameters (MacKinnon & White 1985's HC1). ``Sigma`` is evaluated through
``D^-1/2 Phi = Q R`` so that each ordinate costs an ``n_b x n_b`` Hermitian factorisation
(plain XLA loops, no LAPACK call).

For several cameras the channels are pixels and ``Phi = J Psi``, ``J`` the projection
Jacobian of each target at its rest position (``Psi`` the 3D shapes, mm): the same band
likelihood with the camera projection as the measurement model.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from vgjax.camera import project_points
from vgjax.errors import InputError

__all__ = ["AmbientBand", "fourier_ordinates", "bands_from_modes", "fit_band", "BAND_HALF_WIDTH", "RESPONSES"]

#: A mode's band spans ``f (1 ± BAND_HALF_WIDTH zeta)`` (at least ``MIN_BAND_ORDINATES`` ordinates).
BAND_HALF_WIDTH = 5.0
MIN_BAND_ORDINATES = 16
#: Lowest noise density of a channel group in a band, relative to its channels' mean band power
#: (their mean ``|Y_k|^2``), -60 dB: where a band's modes explain a channel (a Heywood case; three
#: channels of the Heritage Court Tower's second setup) its density would otherwise fall without
#: end, ever more slowly, for dozens of Newton steps.
NOISE_FLOOR = 1e-6
#: The measured quantity: the power of ``i omega`` in the modal transfer function.
RESPONSES = {"displacement": 0, "velocity": 1, "acceleration": 2}
_MAX_NEWTON_STEPS = 200


@dataclass(frozen=True)
class AmbientBand:
    """One frequency band of the ambient fit: ``lo_hz .. hi_hz`` and the modes it holds
    (indices into the start's modes)."""

    lo_hz: float
    hi_hz: float
    modes: tuple


def fourier_ordinates(y, fs: float):
    """FFT ordinates scaled so that ``E[Y_k Y_k^H]`` is the two-sided spectral density.

    Args:
        y: ``(T, m)`` samples (demeaned here), time first. fs: Hz.

    Returns:
        ``(freq (K,) Hz, Y (K, m) complex)`` for ``k = 1 .. ceil(T / 2) - 1`` (no DC, no Nyquist).
    """
    y = np.asarray(y, float)
    T = y.shape[0]
    F = np.fft.rfft(y - y.mean(axis=0), axis=0) / np.sqrt(fs * T)
    K = (T + 1) // 2
    return np.arange(1, K) * fs / T, F[1:K]


def bands_from_modes(frequency, damping, fs: float, duration: float, *, half_width: float = BAND_HALF_WIDTH):
    """Bands around each mode, ``f (1 ± half_width zeta)`` widened to at least
    ``MIN_BAND_ORDINATES / duration`` Hz, inside ``(0, fs / 2)``; overlapping bands merge
    (close modes are fitted together). Returns a list of :class:`AmbientBand`."""
    f = np.asarray(frequency, float)
    z = np.clip(np.nan_to_num(np.asarray(damping, float), nan=0.01), 0.002, 0.3)
    half = np.maximum(half_width * z * f, 0.5 * MIN_BAND_ORDINATES / duration)
    lo, hi = np.maximum(f - half, 1.0 / duration), np.minimum(f + half, 0.5 * fs * (1 - 1e-9))
    order = np.argsort(f)
    bands = []
    for r in order:
        if bands and lo[r] <= bands[-1][1]:
            bands[-1] = (bands[-1][0], max(bands[-1][1], hi[r]), bands[-1][2] + (int(r),))
        else:
            bands.append((lo[r], hi[r], (int(r),)))
    return [AmbientBand(float(a), float(b), m) for a, b, m in bands]


# -- the band likelihood ------------------------------------------------------------------

def _unpack(theta, nb: int, d: int, groups: int, ref):
    """``theta`` → ``(f (nb,), zeta (nb,), psi (nb, d), S (nb, nb) complex, s_e (groups,))``;
    ``ref (nb,)`` the coordinate of each mode's shape held at 1."""
    i = 0
    logf = theta[i:i + nb]; i += nb  # noqa: E702
    logz = theta[i:i + nb]; i += nb  # noqa: E702
    free = theta[i:i + nb * (d - 1)].reshape(nb, d - 1); i += nb * (d - 1)  # noqa: E702
    rows = jnp.arange(nb)
    others = (jnp.arange(d)[None, :] != ref[:, None])  # (nb, d)
    cols = jnp.argsort(~others, axis=1, stable=True)[:, : d - 1]  # the free coordinates, in order
    psi = jnp.zeros((nb, d)).at[rows[:, None], cols].set(free).at[rows, ref].set(1.0)
    ldiag = theta[i:i + nb]; i += nb  # noqa: E702
    n_off = nb * (nb - 1) // 2
    off = theta[i:i + n_off] + 1j * theta[i + n_off:i + 2 * n_off]; i += 2 * n_off  # noqa: E702
    L = jnp.diag(jnp.exp(ldiag)).astype(complex)
    if n_off:
        rows, cols = np.tril_indices(nb, -1)
        L = L.at[rows, cols].set(off)
    loge = theta[i:i + groups]
    return jnp.exp(logf), jnp.exp(logz), psi, L @ jnp.conj(L).T, jnp.exp(loge)


def _pack(f, z, psi, S, s_e, ref):
    """Inverse of :func:`_unpack` (NumPy in, NumPy out)."""
    nb = len(f)
    free = np.stack([np.delete(psi[r], ref[r]) for r in range(nb)]).reshape(-1)
    L = np.linalg.cholesky(S + 1e-12 * np.trace(S).real / nb * np.eye(nb))
    rows, cols = np.tril_indices(nb, -1)
    off = L[rows, cols]
    return np.concatenate([np.log(f), np.log(z), free, np.log(np.real(np.diag(L))), off.real, off.imag, np.log(s_e)])


def _transfer(f, z, omega, q: int):
    """``(K, nb)`` modal transfer functions at circular frequencies ``omega (K,)`` (NumPy
    in, NumPy out; JAX arrays traced)."""
    wr = 2 * np.pi * f
    return (1j * omega[:, None]) ** q / (wr**2 - omega[:, None] ** 2 + 2j * z * wr * omega[:, None])


def _cholesky_small(B):
    """Lower Cholesky factor of a (Hermitian) positive definite ``B (..., n, n)``, ``n``
    small: unrolled, as nested lists of ``(...,)`` entries (cheap to differentiate twice)."""
    n = B.shape[-1]
    L = [[None] * n for _ in range(n)]
    for j in range(n):
        s = B[..., j, j] - sum(L[j][k] * jnp.conj(L[j][k]) for k in range(j))
        L[j][j] = jnp.sqrt(jnp.real(s))
        for i in range(j + 1, n):
            L[i][j] = (B[..., i, j] - sum(L[i][k] * jnp.conj(L[j][k]) for k in range(j))) / L[j][j]
    return L


def _forward(L, b):
    """Solve ``L x = b`` for the lower triangular ``L`` of :func:`_cholesky_small`, ``b (..., n)``."""
    n = len(L)
    x = []
    for i in range(n):
        x.append((b[..., i] - sum(L[i][k] * x[k] for k in range(i))) / L[i][i])
    return jnp.stack(x, axis=-1)


def _ordinate_nll(theta, Y, omega, weight, Jmap, group, ref, q: int, nb: int, groups: int):
    """Per-ordinate negative log-likelihood ``(K,)`` (weight 0: padding)."""
    f, z, psi, S, s_e = _unpack(theta, nb, Jmap.shape[1], groups, ref)
    D = s_e[group]  # (m,)
    Phi = (Jmap @ psi.T) / jnp.sqrt(D)[:, None]  # D^-1/2 Phi, (m, nb)
    Lr = _cholesky_small(Phi.T @ Phi)  # Phi~^T Phi~ = Lr Lr^T, R = Lr^T
    Yt = Y / jnp.sqrt(D)[None, :]  # (K, m)
    v = _forward(Lr, Yt @ Phi)  # Q^T y~ = R^-T Phi~^T y~
    h = _transfer(f, z, omega, q)  # (K, nb)
    G = h[:, :, None] * S[None] * jnp.conj(h)[:, None, :]  # (K, nb, nb)
    R = jnp.array([[Lr[j][i] if j >= i else 0.0 for j in range(nb)] for i in range(nb)])  # Lr^T
    B = jnp.eye(nb) + R[None] @ G @ R.T[None]
    LB = _cholesky_small(B)
    w = _forward(LB, v)
    logdet = jnp.sum(jnp.log(D)) + 2 * sum(jnp.log(jnp.real(LB[i][i])) for i in range(nb))
    quad = jnp.sum(jnp.abs(Yt) ** 2, axis=1) - jnp.sum(jnp.abs(v) ** 2, axis=1) + jnp.sum(jnp.abs(w) ** 2, axis=1)
    return weight * (logdet + quad)


def _band_value(theta, data, q: int, nb: int, groups: int):
    return jnp.sum(_ordinate_nll(theta, *data, q, nb, groups))


def _band_values(thetas, data, q: int, nb: int, groups: int):
    """``(B, K)`` per-ordinate negative log-likelihoods at ``B`` parameter vectors."""
    return jax.vmap(lambda th: _ordinate_nll(th, *data, q, nb, groups))(thetas)


def _band_grads(thetas, data, q: int, nb: int, groups: int):
    """``(B,)`` values and ``(B, p)`` gradients at ``B`` parameter vectors."""
    return jax.vmap(lambda th: jax.value_and_grad(_band_value)(th, data, q, nb, groups))(thetas)


_static = ("q", "nb", "groups")
_unpack_jit = jax.jit(_unpack, static_argnums=(1, 2, 3))
_band_value_jit = jax.jit(_band_value, static_argnames=_static)
_band_values_jit = jax.jit(_band_values, static_argnames=_static)
_band_grads_jit = jax.jit(_band_grads, static_argnames=_static)


def _steps(theta):
    """Central-difference steps: the cube root of the rounding level, relative."""
    return 1e-5 * np.maximum(1.0, np.abs(theta))


def _value_grad_hessian(theta, data, statics):
    """Value, gradient and Hessian (central differences of the exact gradient: one compiled
    vmapped gradient, far cheaper to compile than forward-over-reverse; relative error ~1e-9)."""
    h = _steps(theta)
    E = np.diag(h)
    pts = np.concatenate([theta[None], theta + E, theta - E])
    values, grads = (np.asarray(a) for a in _band_grads_jit(jnp.asarray(pts), data, **statics))
    p = theta.size
    H = (grads[1:1 + p] - grads[1 + p:]) / (2 * h[:, None])
    return float(values[0]), grads[0], 0.5 * (H + H.T)


def _ordinate_scores(theta, data, statics, K: int):
    """``(K, p)`` each ordinate's score, by central differences of the per-ordinate values."""
    h = _steps(theta)
    E = np.diag(h)
    vals = np.asarray(_band_values_jit(jnp.asarray(np.concatenate([theta + E, theta - E])), data, **statics))
    p = theta.size
    return ((vals[:p] - vals[p:]) / (2 * h[:, None])).T[:K]


def _newton(theta, data, q: int, nb: int, groups: int, lower):
    """Damped Newton with the Hessian (Levenberg's damping on its diagonal) inside the lower
    bounds ``lower (p,)`` (``-inf``: none): a step is taken when it lowers the negative
    log-likelihood, the damping falls after a success and grows after a failure. A parameter
    at its bound whose gradient points out of the box is held there (the active set; Bertsekas
    1982's projected Newton), the others take the Newton step, clipped at their bounds.
    Converged when the Newton decrement ``-g^T step`` is below 1e-8 with little damping, or the
    step no longer moves the value, or no step lowers it after a step of decrement below 1e-6
    with little damping (the optimum to the rounding of a sum over the band's ordinates; a
    log-likelihood within 1e-6 of its maximum). Returns ``(theta, value, hessian, steps, converged,
    active (p,) bool)``."""
    statics = dict(q=q, nb=nb, groups=groups)
    mu, steps, converged, decrement, mu_taken = 1e-3, 0, False, np.inf, np.inf
    theta = np.maximum(np.asarray(theta, float), lower)
    value, g, H = _value_grad_hessian(theta, data, statics)
    while steps < _MAX_NEWTON_STEPS and not converged:
        steps += 1
        free = np.nonzero(~_held(theta, g, lower))[0]
        Hf, gf = H[np.ix_(free, free)], g[free]
        scale = np.maximum(np.abs(np.diag(Hf)), 1e-12 * np.max(np.abs(np.diag(Hf))))
        while mu < 1e16:
            try:
                L = np.linalg.cholesky(Hf + mu * np.diag(scale))
            except np.linalg.LinAlgError:
                mu *= 8.0
                continue
            step = np.zeros_like(theta)
            step[free] = -np.linalg.solve(L.T, np.linalg.solve(L, gf))
            trial = np.maximum(theta + step, lower)  # exactly at a bound it reaches
            new = float(_band_value_jit(jnp.asarray(trial), data, **statics))
            if np.isfinite(new) and new <= value:
                break
            mu *= 8.0
        else:  # no step lowers the value: at the optimum to rounding if the last step was converging
            converged = decrement < 1e-6 and mu_taken < 1e-2
            break
        decrement, mu_taken = -float(g @ (trial - theta)), mu
        change = value - new
        theta = trial
        value, g, H = _value_grad_hessian(theta, data, statics)
        converged = (decrement < 1e-8 and mu < 1e-2) or change <= 1e-13 * max(1.0, abs(value))
        mu = max(mu / 4.0, 1e-12)
    return theta, value, H, steps, converged, _held(theta, g, lower)


def _group_means(values, group, groups: int) -> np.ndarray:
    """``(groups,)`` mean of ``values (K, m)`` over the ordinates and the channels of each group."""
    return np.array([np.mean(values[:, group == g]) for g in range(groups)])


def _held(theta, g, lower):
    """The parameters at their lower bound whose gradient points out of the box."""
    return (theta <= lower) & (g > 0)


def _bucket(K: int) -> int:
    """Padded ordinate count: the next power of two from 64 (few compilations; padded
    ordinates weigh 0)."""
    return max(64, 2 ** int(np.ceil(np.log2(max(K, 1)))))


def fit_band(Y, freq, band: AmbientBand, f0, z0, psi0, *, Jmap, group, groups: int, response: str):
    """Maximum-likelihood fit of one band.

    Args:
        Y: ``(K, m)`` FFT ordinates of the whole record (:func:`fourier_ordinates`);
            freq: ``(K,)`` their frequencies, Hz. band: the band.
        f0, z0: ``(nb,)`` start frequencies (Hz) and damping ratios of the band's modes.
        psi0: ``(nb, d)`` real start shapes in the shape coordinates.
        Jmap: ``(m, d)`` linear map from shape coordinates to channels (identity for
            signals, the projection Jacobian for cameras). group: ``(m,)`` int, the noise
            group of each channel; groups: their number.
        response: a key of :data:`RESPONSES`.

    Returns:
        dict: ``frequency``, ``damping`` (nb,), ``shapes (nb, d)`` (unit peak),
        ``S (nb, nb)`` modal force density, ``noise_density (groups,)``, ``cov`` and
        ``cov_robust`` of ``(log f, log zeta)`` per mode ``(2 nb, 2 nb)``, ``nll``,
        ``n_steps``, ``converged``, ``condition_number``, ``standardized (K_b, m)`` the
        band's ordinates standardised channel by channel by the fitted spectrum, and
        ``ordinates`` (how many).
    """
    if response not in RESPONSES:
        raise InputError(f"response must be one of {tuple(RESPONSES)}, got {response!r}")
    q = RESPONSES[response]
    sel = (freq >= band.lo_hz) & (freq <= band.hi_hz)
    Yb, fb = Y[sel], freq[sel]
    K = int(sel.sum())
    nb = len(f0)
    m, d = Jmap.shape
    if K < 2 * nb + 2:
        raise InputError(f"the band {band.lo_hz:.4g}-{band.hi_hz:.4g} Hz holds {K} FFT ordinates: too few for "
                         f"{nb} mode(s) (a longer record is needed)")
    psi0 = np.asarray(psi0, float)
    ref = np.argmax(np.abs(psi0), axis=1)
    psi0 = psi0 / psi0[np.arange(nb), ref][:, None]
    f0 = np.asarray(f0, float)
    z0 = np.clip(np.nan_to_num(np.asarray(z0, float), nan=0.01), 1e-4, 0.3)
    # start: modal coordinates by least squares, their density against |h|^2, the rest as noise
    Phi = Jmap @ psi0.T
    eta = np.linalg.lstsq(Phi, Yb.T, rcond=None)[0].T  # (K, nb)
    h = _transfer(f0, z0, 2 * np.pi * fb, q)
    S0 = np.sum(np.abs(eta) ** 2 * np.abs(h) ** 2, axis=0) / np.sum(np.abs(h) ** 4, axis=0)
    resid = np.abs(Yb - eta @ Phi.T) ** 2  # (K, m)
    level = np.mean(np.abs(Yb) ** 2)
    s_e0 = _group_means(resid, group, groups) * m / max(m - nb, 1)
    s_e0 = np.maximum(s_e0, 1e-6 * level)
    theta0 = _pack(f0, z0, psi0, np.diag(np.maximum(S0, 1e-12 * S0.max() + 1e-300)).astype(complex), s_e0, ref)
    Kp = _bucket(K)
    pad = Kp - K
    Yp = np.concatenate([Yb, np.zeros((pad, m))])
    omega = 2 * np.pi * np.concatenate([fb, np.full(pad, fb[-1])])
    weight = np.r_[np.ones(K), np.zeros(pad)]
    data = (jnp.asarray(Yp), jnp.asarray(omega), jnp.asarray(weight), jnp.asarray(Jmap, float), jnp.asarray(group),
            jnp.asarray(ref))
    # each noise density stays above NOISE_FLOOR of its channels' mean band power (a Heywood case)
    lower = np.full(theta0.size, -np.inf)
    lower[-groups:] = np.log(NOISE_FLOOR * np.maximum(_group_means(np.abs(Yb) ** 2, group, groups), 1e-300))
    theta, value, H, steps, converged, held = _newton(theta0, data, q, nb, groups, lower)
    scores = _ordinate_scores(theta, data, dict(q=q, nb=nb, groups=groups), K)
    if held.any():  # a density held at its floor is no free parameter: its row and column leave the information
        H = np.where(held[:, None] | held[None, :], 0.0, H) + np.diag(held.astype(float))
        scores = np.where(held[None, :], 0.0, scores)
    Hs = H / np.sqrt(np.outer(np.abs(np.diag(H)), np.abs(np.diag(H))))
    eig = np.linalg.eigvalsh(0.5 * (Hs + Hs.T))
    cond = eig[-1] / max(eig[0], eig[-1] * np.finfo(float).eps) if eig[0] > 0 else np.inf
    cov = np.linalg.pinv(H, hermitian=True)
    p_free = theta.size - int(held.sum())
    cov_r = cov @ (scores.T @ scores) @ cov * K / max(K - p_free, 1)  # sandwich, small-sample factor (HC1)
    f, z, psi, S, s_e = (np.asarray(a) for a in _unpack_jit(jnp.asarray(theta), nb, d, groups, jnp.asarray(ref)))
    idx = np.ravel(np.stack([np.arange(nb), nb + np.arange(nb)], axis=1))  # (log f, log zeta) of each mode
    # standardised ordinates: |Y_c|^2 / E_cc per channel, the model's diagonal
    hh = _transfer(f, z, 2 * np.pi * fb, q)
    Phi = Jmap @ psi.T
    E_diag = np.real(np.einsum("cr,kr,rs,ks,cs->kc", Phi, hh, S, np.conj(hh), Phi)) + s_e[group][None]
    peak = np.abs(psi).max(axis=1, keepdims=True)
    return {"frequency": f, "damping": z, "shapes": psi / np.where(peak > 0, peak, 1.0), "S": S,
            "noise_density": s_e, "cov": cov[np.ix_(idx, idx)],
            "cov_robust": cov_r[np.ix_(idx, idx)], "nll": float(value),
            "n_steps": int(steps), "converged": bool(converged), "condition_number": float(cond),
            "standardized": np.abs(Yb) ** 2 / E_diag, "ordinates": K, "frequencies_hz": fb}


# -- the fit of a record --------------------------------------------------------------------
def real_shapes(shapes):
    """Complex shapes ``(n, d)`` → real ones: each rotated by the phase of its largest
    component, the real part kept (NaN → 0)."""
    s = np.nan_to_num(np.asarray(shapes, complex))
    peak = s[np.arange(s.shape[0]), np.argmax(np.abs(s), axis=1)]
    return np.real(s * np.conj(np.where(peak == 0, 1.0, peak / np.abs(np.where(peak == 0, 1.0, peak))))[:, None])


def _band_start_shapes(Y, freq, band, f0, z0, shapes0, Jmap):
    """Start shapes ``(nb, d)`` of a band: for one mode, the principal direction of the real
    part of its spectral matrix near the peak (the ML shape of a well-separated mode, Au
    2011), mapped to the shape coordinates; for close modes the start's own shapes."""
    if len(f0) > 1 and np.all(np.abs(shapes0).max(axis=1) > 0):
        return shapes0
    out = []
    for r in range(len(f0)):
        core = np.abs(freq - f0[r]) <= max(f0[r] * max(z0[r], 1e-3), 2 * (freq[1] - freq[0]))
        core &= (freq >= band.lo_hz) & (freq <= band.hi_hz)
        Sm = np.real(Y[core].T @ np.conj(Y[core]))
        v = np.linalg.eigh(Sm)[1][:, -1 - r if len(f0) > 1 else -1]
        out.append(np.linalg.lstsq(Jmap, v, rcond=None)[0])
    return np.stack(out)


def fit_record(y2, fs: float, init_frequency, init_damping, init_shapes, *, Jmap, group, groups: int,
               response: str = "displacement", max_rounds: int = 2) -> dict:
    """Maximum-likelihood fit of an ambient record, band by band (:func:`fit_band`).

    Args:
        y2: ``(T, m)`` channels (no NaN). fs: Hz.
        init_frequency, init_damping: ``(n,)`` start modes (e.g. SSI-cov), Hz and ratio.
        init_shapes: ``(n, d)`` start shapes in the shape coordinates (complex allowed).
        Jmap, group, groups, response: as :func:`fit_band`.
        max_rounds: the bands are re-centred on the fitted modes and the fit repeated while a
            damping ratio moved by more than 30 % (which changes the band), at most this often.

    Returns:
        dict of ``(n,)`` arrays in the start's order: ``frequency``, ``damping``,
        ``frequency_std``/``damping_std`` (inverse Hessian) and ``_robust`` (sandwich),
        ``shapes (n, d)``; per band lists ``bands``, ``fits``; ``nll``, ``n_steps``,
        ``converged``, ``condition_number``.
    """
    T = y2.shape[0]
    freq, Y = fourier_ordinates(y2, fs)
    f = np.asarray(init_frequency, float).copy()
    z = np.clip(np.nan_to_num(np.asarray(init_damping, float), nan=0.01), 1e-4, 0.3)
    shapes0 = real_shapes(init_shapes)
    n = f.size
    for _ in range(max(1, int(max_rounds))):
        bands = bands_from_modes(f, z, fs, T / fs)
        fits = []
        for band in bands:
            idx = list(band.modes)
            psi0 = _band_start_shapes(Y, freq, band, f[idx], z[idx], shapes0[idx], Jmap)
            fits.append(fit_band(Y, freq, band, f[idx], z[idx], psi0, Jmap=Jmap, group=group, groups=groups,
                                 response=response))
        z_new = np.empty(n)
        f_new = np.empty(n)
        for band, fit in zip(bands, fits):
            f_new[list(band.modes)], z_new[list(band.modes)] = fit["frequency"], fit["damping"]
        moved = np.any(np.abs(np.log(z_new / z)) > np.log(1.3))
        f, z = f_new, z_new
        if not moved:
            break
    out = {k: np.empty(n) for k in ("frequency", "damping", "frequency_std", "damping_std", "frequency_std_robust",
                                    "damping_std_robust")}
    out["shapes"] = np.empty((n, Jmap.shape[1]))
    for band, fit in zip(bands, fits):
        idx = list(band.modes)
        var, var_r = np.diag(fit["cov"]).reshape(-1, 2), np.diag(fit["cov_robust"]).reshape(-1, 2)
        out["frequency"][idx], out["damping"][idx] = fit["frequency"], fit["damping"]
        out["frequency_std"][idx] = fit["frequency"] * np.sqrt(np.maximum(var[:, 0], 0))
        out["damping_std"][idx] = fit["damping"] * np.sqrt(np.maximum(var[:, 1], 0))
        out["frequency_std_robust"][idx] = fit["frequency"] * np.sqrt(np.maximum(var_r[:, 0], 0))
        out["damping_std_robust"][idx] = fit["damping"] * np.sqrt(np.maximum(var_r[:, 1], 0))
        out["shapes"][idx] = fit["shapes"]
    out.update(bands=bands, fits=fits, nll=float(sum(b["nll"] for b in fits)),
               n_steps=int(sum(b["n_steps"] for b in fits)), converged=all(b["converged"] for b in fits),
               condition_number=float(max(b["condition_number"] for b in fits)),
               low_frequency_density=np.mean(np.abs(Y[: max(1, min(8, len(Y)))]) ** 2, axis=0))
    return out


def fill_missing(y2):
    """``(T, m)`` with NaN runs linearly interpolated per channel (ends held); the count filled."""
    y2 = np.array(y2, float)
    bad = ~np.isfinite(y2)
    if bad.any():
        t = np.arange(len(y2))
        for c in np.nonzero(bad.any(axis=0))[0]:
            ok = ~bad[:, c]
            y2[bad[:, c], c] = np.interp(t[bad[:, c]], t[ok], y2[ok, c])
    return y2, int(bad.sum())


def refine_channels(y, fs: float, init, *, shared_noise: bool, observation: str, cameras, units: str,
                    response: str = "displacement"):
    """The ambient fit of channels ``y (T, ...)`` (signals, or one camera's undistorted
    pixels with one noise level): a :class:`vgjax.Fit` with ``layout.excitation == "ambient"``.

    The reported standard errors are the likelihood's own (inverse Hessian: Au's posterior
    covariance), which covered the truth as they should over independent records where the
    per-ordinate sandwich (``Fit.robust_std``, from tens of ordinates per band) did not
    quite (``benchmarks/results/uncertainty.md``).
    ``X0`` are the channel means (standard errors from the spectrum near 0 Hz), ``noise``
    and ``rms_px`` the fitted measurement-noise standard deviation per channel (the
    band-averaged density times ``fs``), shapes real and scaled to unit peak, ``cost`` the
    negative log-likelihood summed over the bands."""
    import warnings

    import jax.numpy as jnp

    from vgjax.eigensystem import Modes
    from vgjax.joint.diagnostics import spectral_diagnostics
    from vgjax.joint.fit import Fit, Layout
    from vgjax.joint.observe import channel_blocks

    T, cs = y.shape[0], tuple(y.shape[1:])
    y2, filled = fill_missing(np.asarray(y, float).reshape(T, -1))
    if filled:
        warnings.warn(f"refine: {filled} missing samples were interpolated for the ambient (spectral) fit",
                      stacklevel=4)
    m = y2.shape[1]
    shapes0 = np.asarray(init.shapes).reshape(init.n_modes, -1)
    if shapes0.shape[1] != m:
        shapes0 = np.zeros((init.n_modes, m))  # the start's shapes are of other channels: from the spectra
    group = np.zeros(m, int) if shared_noise else np.arange(m)
    groups = 1 if shared_noise else m
    out = fit_record(y2, fs, np.asarray(init.frequency), np.asarray(init.damping), shapes0, Jmap=np.eye(m),
                     group=group, groups=groups, response=response)
    n = init.n_modes
    density = np.mean([b["noise_density"] for b in out["fits"]], axis=0)[group]  # (m,)
    noise = np.sqrt(density * fs).reshape(cs)
    X0 = y2.mean(axis=0).reshape(cs)
    X0_std = np.sqrt(out["low_frequency_density"] * fs / T).reshape(cs)
    f, z = out["frequency"], out["damping"]
    modes = Modes(frequency=jnp.asarray(f), damping=jnp.asarray(z), shapes=jnp.asarray(out["shapes"].reshape(n, *cs) + 0j),
                  emac=jnp.full(n, jnp.nan), mpc=jnp.full(n, jnp.nan),
                  frequency_std=jnp.asarray(out["frequency_std"]),
                  damping_std=jnp.asarray(out["damping_std"]))
    standardized = np.concatenate([b["standardized"] for b in out["fits"]]).reshape(-1, *cs)
    diagnostics = spectral_diagnostics(standardized, y2.reshape(T, *cs), fs, f, z)
    P, k = channel_blocks(cs)
    C = len(cameras)
    layout = Layout(n_modes=n, n_cameras=C, drift_degree=0, time_offsets=False, free_cameras=False, duration=T / fs,
                    observation=observation, channel_shape=cs, units=units, standard_errors="model",
                    excitation="ambient", bands_hz=tuple((b.lo_hz, b.hi_hz) for b in out["bands"]))
    return Fit(modes=modes, cameras=list(cameras), X0=jnp.asarray(X0), X0_std=jnp.asarray(X0_std),
               drift=jnp.zeros((P, 0, k)), time_offsets=jnp.zeros(C), time_offsets_std=jnp.zeros(C),
               pose_std=jnp.zeros((C, 6)), intrinsics_std=jnp.zeros((C, 9)), rms_px=jnp.asarray(noise),
               noise=jnp.asarray(noise), cost=jnp.asarray(out["nll"]), condition_number=jnp.asarray(out["condition_number"]),
               n_steps=jnp.asarray(out["n_steps"]), result=jnp.asarray(0 if out["converged"] else 1),
               model_std={"frequency": jnp.asarray(out["frequency_std"]), "damping": jnp.asarray(out["damping_std"])},
               robust_std={"frequency": jnp.asarray(out["frequency_std_robust"]),
                           "damping": jnp.asarray(out["damping_std_robust"])},
               diagnostics=diagnostics, layout=layout)


def _projection_residuals(x, target, weight, K, dist, pose0, sqrt_info, n_points: int, free: bool):
    """Weighted residuals of the targets' mean pixels and of the pose prior, flat."""
    X0 = x[: 3 * n_points].reshape(n_points, 3)
    pose = x[3 * n_points:].reshape(pose0.shape) if free else pose0
    uv = jax.vmap(lambda k, d, p: project_points(k, d, p[:3], p[3:], X0))(K, dist, pose)  # (C, P, 2)
    return jnp.concatenate([((target - uv) * weight).reshape(-1), ((pose - pose0) * sqrt_info).reshape(-1)])


_projection_jacobian = jax.jit(lambda x, *a, n_points, free: (_projection_residuals(x, *a, n_points, free),
                                                              jax.jacfwd(_projection_residuals)(x, *a, n_points, free)),
                               static_argnames=("n_points", "free"))


def _static_adjustment(cameras, uv_mean, uv_mean_std, X0_start, prior):
    """Rest positions and camera poses from the tracks' means: Gauss–Newton on the mean
    pixels (weighted by their standard errors) under the prior on the poses.

    Returns ``(X0 (P, 3) mm, X0_std (P, 3), pose (C, 6), pose_std (C, 6), converged)``."""
    from vgjax.joint.observe import camera_params

    pose0, _ = camera_params(cameras)
    P = X0_start.shape[0]
    seen = np.isfinite(uv_mean).all(-1)
    std = np.where(np.isfinite(uv_mean_std) & (uv_mean_std > 0), uv_mean_std, 1.0)
    free = prior is not None
    args = (jnp.asarray(np.where(seen[..., None], uv_mean, 0.0)), jnp.asarray(np.where(seen[..., None], 1.0 / std, 0.0)),
            jnp.stack([c.K for c in cameras]), jnp.stack([c.dist for c in cameras]), pose0,
            jnp.asarray(prior.sqrt_info()[0] if free else np.zeros(6)))
    x = np.concatenate([np.asarray(X0_start, float).reshape(-1), np.asarray(pose0).reshape(-1) if free else []])
    converged = False
    for _ in range(50):
        r, J = (np.asarray(a) for a in _projection_jacobian(jnp.asarray(x), *args, n_points=P, free=free))
        step = np.linalg.lstsq(J, -r, rcond=None)[0]
        x = x + step
        if np.max(np.abs(step) / np.maximum(1.0, np.abs(x))) < 1e-12:
            converged = True
            break
    r, J = (np.asarray(a) for a in _projection_jacobian(jnp.asarray(x), *args, n_points=P, free=free))
    var = np.maximum(np.diag(np.linalg.pinv(J.T @ J)), 0)
    pose = x[3 * P:].reshape(-1, 6) if free else np.asarray(pose0)
    pose_std = np.sqrt(var[3 * P:]).reshape(-1, 6) if free else np.zeros_like(pose)
    return x[:3 * P].reshape(P, 3), np.sqrt(var[:3 * P]).reshape(P, 3), pose, pose_std, converged


def refine_cameras(cameras, uv, fs: float, init, *, prior, response: str = "displacement"):
    """The ambient joint fit of several cameras' pixel tracks ``uv (C, T, P, 2)``.

    The rest positions and the camera poses come from the tracks' means (a bundle
    adjustment under the poses' prior, the means weighted by their standard errors from the
    tracks' spectra near 0 Hz); the modes from the pixel fluctuations by the band
    likelihood with ``Phi = J Psi``, ``J (2 C P, 3 P)`` the projection Jacobian of every
    target at its rest position and ``Psi`` the 3D shapes (mm), one noise density per camera
    and band. Returns a :class:`vgjax.Fit` (``layout.excitation == "ambient"``; shapes
    ``(n, P, 3)`` real, unit peak)."""
    import warnings

    from vgjax.camera import Camera
    from vgjax.eigensystem import Modes
    from vgjax.joint.diagnostics import spectral_diagnostics
    from vgjax.joint.fit import Fit, Layout
    from vgjax.triangulation import triangulate

    C, T, P, _ = uv.shape
    seen = np.isfinite(uv).all(-1)  # (C, T, P)
    with np.errstate(invalid="ignore"):
        uv_mean = np.nanmean(np.where(seen[..., None], uv, np.nan), axis=1)  # (C, P, 2)
    observed = seen.mean(axis=1) >= 0.5  # (C, P): a channel the spectral fit uses
    flat = np.moveaxis(uv, 1, 0).reshape(T, C * P * 2)
    use = np.repeat(observed.reshape(-1), 2)
    y2, filled = fill_missing(flat[:, use])
    if filled:
        warnings.warn(f"refine: {filled} missing observations were interpolated for the ambient (spectral) fit",
                      stacklevel=3)
    _, Yall = fourier_ordinates(y2, fs)
    low = np.mean(np.abs(Yall[: max(1, min(8, len(Yall)))]) ** 2, axis=0)  # spectral density near 0 Hz
    mean_std = np.full(C * P * 2, np.nan)
    mean_std[use] = np.sqrt(low * fs / T)
    X_start = np.nanmedian(np.asarray(triangulate(cameras, uv, refine_steps=1)), axis=0)
    X0, X0_std, pose, pose_std, static_ok = _static_adjustment(cameras, uv_mean, mean_std.reshape(C, P, 2), X_start,
                                                               prior)
    K = jnp.stack([c.K for c in cameras])
    dist = jnp.stack([c.dist for c in cameras])
    Jp = np.asarray(jax.vmap(lambda k, d, p: jax.vmap(jax.jacfwd(lambda x: project_points(k, d, p[:3], p[3:], x)))(
        jnp.asarray(X0)))(K, dist, jnp.asarray(pose)))  # (C, P, 2, 3)
    Jmap = np.zeros((C, P, 2, P, 3))
    Jmap[:, np.arange(P), :, np.arange(P), :] = np.moveaxis(Jp, 1, 0)
    Jmap = Jmap.reshape(C * P * 2, P * 3)[use]
    group = np.repeat(np.arange(C), P * 2)[use]
    shapes0 = np.asarray(init.shapes).reshape(init.n_modes, -1)
    out = fit_record(y2, fs, np.asarray(init.frequency), np.asarray(init.damping), shapes0, Jmap=Jmap, group=group,
                     groups=C, response=response)
    n = init.n_modes
    density = np.mean([b["noise_density"] for b in out["fits"]], axis=0)  # (C,)
    noise_px = float(np.sqrt(np.mean(density) * fs))
    modes = Modes(frequency=jnp.asarray(out["frequency"]), damping=jnp.asarray(out["damping"]),
                  shapes=jnp.asarray(out["shapes"].reshape(n, P, 3) + 0j), emac=jnp.full(n, jnp.nan),
                  mpc=jnp.full(n, jnp.nan), frequency_std=jnp.asarray(out["frequency_std"]),
                  damping_std=jnp.asarray(out["damping_std"]))
    standardized = np.concatenate([b["standardized"] for b in out["fits"]])  # (K, used channels)
    std_full = np.full((len(standardized), C * P * 2), np.nan)
    std_full[:, use] = standardized
    data = np.full((T, C * P * 2), np.nan)
    data[:, use] = y2
    diagnostics = spectral_diagnostics(std_full.reshape(-1, C, P, 2)[:, :, :, :],
                                       np.moveaxis(data.reshape(T, C, P, 2), 0, 0), fs, out["frequency"],
                                       out["damping"])
    refined = [Camera(K=c.K, dist=c.dist, rvec=jnp.asarray(pose[i, :3]), tvec=jnp.asarray(pose[i, 3:]),
                      image_size=c.image_size) for i, c in enumerate(cameras)]
    layout = Layout(n_modes=n, n_cameras=C, drift_degree=0, time_offsets=False, free_cameras=prior is not None,
                    duration=T / fs, standard_errors="model", excitation="ambient",
                    bands_hz=tuple((b.lo_hz, b.hi_hz) for b in out["bands"]))
    converged = out["converged"] and static_ok
    return Fit(modes=modes, cameras=refined, X0=jnp.asarray(X0), X0_std=jnp.asarray(X0_std),
               drift=jnp.zeros((P, 0, 3)), time_offsets=jnp.zeros(C), time_offsets_std=jnp.zeros(C),
               pose_std=jnp.asarray(pose_std), intrinsics_std=jnp.zeros((C, 9)), rms_px=jnp.asarray(noise_px),
               noise=jnp.asarray(noise_px), cost=jnp.asarray(out["nll"]),
               condition_number=jnp.asarray(out["condition_number"]), n_steps=jnp.asarray(out["n_steps"]),
               result=jnp.asarray(0 if converged else 1),
               model_std={"frequency": jnp.asarray(out["frequency_std"]), "damping": jnp.asarray(out["damping_std"])},
               robust_std={"frequency": jnp.asarray(out["frequency_std_robust"]),
                           "damping": jnp.asarray(out["damping_std_robust"])},
               diagnostics=diagnostics, layout=layout)
