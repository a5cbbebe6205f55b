"""Structures with known modes, and their responses by exact discretisation (a test and
benchmark tool, like :mod:`vgjax.simulate`, which re-exports these names; nothing in the
estimator imports it).

A linear structure ``M u'' + C u' + K u = f(t)`` in state form ``x = (u, u')``,
``x' = A_c x + B_c f``. Sampled at ``fs`` with the force a continuous white noise of
intensity ``W`` (``E[f(t) f(s)^T] = W delta(t - s)``), the states follow exactly
``x_(k+1) = A_d x_k + w_k``, ``A_d = exp(A_c / fs)``, ``w_k ~ N(0, Q_d)`` with
``Q_d = int_0^(1/fs) exp(A_c s) B_c W B_c^T exp(A_c^T s) ds`` (Van Loan 1978, IEEE TAC
23(3)). No integration error: the modal truth (the eigenvalues of ``A_c``) is the truth of
the samples. A free decay from an initial state uses ``A_d`` alone.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import numpy as np

from vgjax.eigensystem import Modes
from vgjax.errors import InputError

__all__ = ["Structure", "shear_frame", "ambient_response", "free_response", "StructuralRecord", "modal_ambient_motion"]


@dataclass(frozen=True)
class Structure:
    """Mass, damping and stiffness matrices ``(n, n)`` (any consistent units; the shear
    frame's: kg, N s/m, N/m)."""

    M: np.ndarray
    C: np.ndarray
    K: np.ndarray

    @property
    def state_matrix(self) -> np.ndarray:
        """``A_c (2n, 2n)`` of ``x = (u, u')``."""
        n = self.M.shape[0]
        Minv = np.linalg.inv(self.M)
        return np.block([[np.zeros((n, n)), np.eye(n)], [-Minv @ self.K, -Minv @ self.C]])

    def modes(self) -> Modes:
        """The exact modes: eigenvalues ``lambda`` of ``A_c`` (upper half plane), frequency
        ``|lambda| / 2 pi`` Hz, damping ``-Re lambda / |lambda|``, shapes the displacement
        part of the eigenvectors scaled to unit peak; sorted by frequency."""
        lam, V = np.linalg.eig(self.state_matrix)
        keep = lam.imag > 0
        lam, V = lam[keep], V[: self.M.shape[0], keep]
        order = np.argsort(np.abs(lam))
        lam, V = lam[order], V[:, order]
        peak = V[np.argmax(np.abs(V), axis=0), np.arange(V.shape[1])]
        shapes = (V / peak).T
        n = lam.size
        return Modes(frequency=np.abs(lam) / (2 * np.pi), damping=-lam.real / np.abs(lam), shapes=shapes,
                     emac=np.ones(n), mpc=np.ones(n))


def shear_frame(n_storeys: int = 5, *, mass: float = 500.0, stiffness: float = 8000.0,
                damping: float = 50.0) -> Structure:
    """The shear frame of KOMA's Cov-SSI example (the shared ``koma_shearframe_sim`` set):
    ``n`` storeys of mass ``mass`` (kg) joined by storey stiffness ``stiffness`` (N/m),
    each storey with a damper ``damping`` (N s/m) to the ground (mass-proportional
    damping: real modes, ``zeta_r = damping / (2 mass omega_r)``)."""
    if n_storeys < 1:
        raise InputError(f"n_storeys must be at least 1, got {n_storeys}")
    n = int(n_storeys)
    K = np.diag(np.full(n, 2 * stiffness)) - np.diag(np.full(n - 1, stiffness), 1) - np.diag(np.full(n - 1, stiffness), -1)
    K[-1, -1] = stiffness
    return Structure(M=mass * np.eye(n), C=damping * np.eye(n), K=K)


@dataclass(frozen=True)
class StructuralRecord:
    """A simulated record: ``y (T, n)`` measured displacements (noise included), ``clean``
    the noise-free ones, ``fs`` Hz, ``truth`` the exact :class:`vgjax.Modes`, ``noise_std``
    ``(n,)`` the measurement noise per channel."""

    y: np.ndarray
    clean: np.ndarray
    fs: float
    truth: Modes
    noise_std: np.ndarray


def _discretize(A, B, W, fs: float):
    """``(A_d, Q_d)`` by Van Loan's matrix exponential."""
    n = A.shape[0]
    F = np.block([[-A, B @ W @ B.T], [np.zeros((n, n)), A.T]]) / fs
    E = np.asarray(jax.scipy.linalg.expm(F))
    Ad = E[n:, n:].T
    Qd = Ad @ E[:n, n:]
    return Ad, 0.5 * (Qd + Qd.T)


def _stationary(Ad, Qd):
    """Stationary covariance ``P = A_d P A_d^T + Q_d`` (Kronecker solve; small systems)."""
    n = Ad.shape[0]
    P = np.linalg.solve(np.eye(n * n) - np.kron(Ad, Ad), Qd.reshape(-1)).reshape(n, n)
    return 0.5 * (P + P.T)


def ambient_response(structure: Structure, fs: float, duration: float, *, force_intensity=1000.0**2 / 12.0,
                     noise_ratio: float = 0.6, seed: int = 0) -> StructuralRecord:
    """Stationary displacement response to white-noise forces at every degree of freedom.

    Args:
        structure: the structure. fs: sampling rate, Hz. duration: s.
        force_intensity: ``W`` of each force, N^2 s (a scalar: independent forces; or an
            ``(n, n)`` matrix). The default matches KOMA's ``randn * 1000`` per sample at
            12 Hz (``1000^2 / 12``).
        noise_ratio: measurement noise standard deviation per channel as a fraction of that
            channel's response standard deviation (KOMA's example: 0.6).
        seed: random seed.

    Returns:
        :class:`StructuralRecord`; the first sample is drawn from the stationary distribution.
    """
    n = structure.M.shape[0]
    W = np.asarray(force_intensity, float)
    W = W * np.eye(n) if W.ndim == 0 else W
    B = np.vstack([np.zeros((n, n)), np.linalg.inv(structure.M)])
    Ad, Qd = _discretize(structure.state_matrix, B, W, fs)
    P = _stationary(Ad, Qd)
    rng = np.random.default_rng(seed)
    T = int(round(duration * fs))
    Lq = np.linalg.cholesky(Qd + 1e-18 * np.trace(Qd) * np.eye(2 * n))
    w = rng.standard_normal((T, 2 * n)) @ Lq.T
    x = np.empty((T, 2 * n))
    x[0] = np.linalg.cholesky(P) @ rng.standard_normal(2 * n)
    for k in range(1, T):
        x[k] = Ad @ x[k - 1] + w[k]
    clean = x[:, :n]
    noise_std = noise_ratio * np.sqrt(np.diag(P)[:n])
    y = clean + rng.standard_normal(clean.shape) * noise_std
    return StructuralRecord(y=y, clean=clean, fs=float(fs), truth=structure.modes(), noise_std=noise_std)


def free_response(structure: Structure, fs: float, duration: float, u0, *, v0=None, noise_std=0.0,
                  seed: int = 0) -> StructuralRecord:
    """Free decay from displacement ``u0 (n,)`` (and velocity ``v0``), sampled exactly; white
    measurement noise of standard deviation ``noise_std`` (scalar or ``(n,)``)."""
    n = structure.M.shape[0]
    Ad = np.asarray(jax.scipy.linalg.expm(structure.state_matrix / fs))
    T = int(round(duration * fs))
    x = np.empty((T, 2 * n))
    x[0] = np.r_[np.asarray(u0, float), np.zeros(n) if v0 is None else np.asarray(v0, float)]
    for k in range(1, T):
        x[k] = Ad @ x[k - 1]
    rng = np.random.default_rng(seed)
    noise = np.broadcast_to(np.asarray(noise_std, float), (n,))
    clean = x[:, :n]
    return StructuralRecord(y=clean + rng.standard_normal(clean.shape) * noise, clean=clean, fs=float(fs),
                            truth=structure.modes(), noise_std=np.array(noise))


def modal_ambient_motion(frequency, damping, shapes, fs: float, duration: float, rms, *, seed: int = 0):
    """Stationary motion of independent modes, each a single-degree-of-freedom oscillator
    ``q'' + 2 zeta omega q' + omega^2 q = w(t)`` driven by white noise and sampled exactly.

    Args:
        frequency: ``(n,)`` Hz.
        damping: ``(n,)`` ratio.
        shapes: ``(n, ...)`` real mode shapes.
        fs: Hz. duration: s. rms: ``(n,)`` each modal coordinate's standard deviation (the
            motion of mode ``r`` is ``shapes[r] q_r(t)`` with ``std(q_r) = rms[r]``).
        seed: random seed.

    Returns:
        ``(T, ...)`` displacement (the units of ``shapes`` × ``rms``).
    """
    f, z = np.atleast_1d(np.asarray(frequency, float)), np.atleast_1d(np.asarray(damping, float))
    shapes = np.real(np.asarray(shapes))
    rms = np.broadcast_to(np.asarray(rms, float), f.shape)
    T = int(round(duration * fs))
    rng = np.random.default_rng(seed)
    q = np.empty((T, f.size))
    for r in range(f.size):
        w = 2 * np.pi * f[r]
        A = np.array([[0.0, 1.0], [-w**2, -2 * z[r] * w]])
        Ad, Qd = _discretize(A, np.array([[0.0], [1.0]]), np.eye(1), fs)
        P = _stationary(Ad, Qd)
        scale = rms[r] / np.sqrt(P[0, 0])
        L = np.linalg.cholesky(Qd + 1e-18 * np.trace(Qd) * np.eye(2))
        noise = rng.standard_normal((T, 2)) @ L.T
        x = np.linalg.cholesky(P) @ rng.standard_normal(2)
        for k in range(T):
            if k:
                x = Ad @ x + noise[k]
            q[k, r] = x[0]
        q[:, r] *= scale
    return np.einsum("tr,r...->t...", q, shapes)
