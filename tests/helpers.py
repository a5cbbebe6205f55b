"""Shared problems for the tests (small sizes; compiled functions are reused across tests)."""

import functools
from pathlib import Path

import numpy as np

import vgjax
from vgjax import simulate

DATA = Path(__file__).parent / "data"

K1 = np.array([[700.0, 0.0, 320.0], [0.0, 690.0, 240.0], [0.0, 0.0, 1.0]])
K2 = np.array([[710.0, 0.5, 330.0], [0.0, 705.0, 250.0], [0.0, 0.0, 1.0]])
DIST = np.array([-0.21, 0.08, 0.0012, -0.0009, -0.01])


def stereo_cameras(distorted: bool = False, n: int = 2):
    """Cameras 1.5 m in front of the origin, on a horizontal arc."""
    centres = [(-400.0, 0.0, 1450.0), (400.0, 0.0, 1450.0), (0.0, 350.0, 1500.0), (0.0, -350.0, 1500.0)]
    Ks = [K1, K2, K1, K2]
    return [simulate.look_at(Ks[i], centres[i], dist=DIST if distorted else None) for i in range(n)]


def random_points(n: int, seed: int = 0):
    return np.random.default_rng(seed).uniform(-250, 250, size=(n, 3)) * np.array([1, 1, 0.5])


def decay_signal(n_samples=1500, fs=50.0, n_channels=6, seed=0, noise=0.0):
    """Free decay of 3 modes on ``n_channels`` channels; returns (y, truth dict)."""
    rng = np.random.default_rng(seed)
    f = np.array([1.3, 2.9, 4.4])
    z = np.array([0.004, 0.012, 0.02])
    psi = rng.standard_normal((3, n_channels)) + 0.05j * rng.standard_normal((3, n_channels))
    t = np.arange(n_samples) / fs
    y = np.asarray(vgjax.joint.motion.modal_response(f, z, psi, t))
    y = y + noise * rng.standard_normal(y.shape)
    return y, {"frequency": f, "damping": z, "shapes": psi, "fs": fs}


@functools.lru_cache(maxsize=None)
def small_identification():
    """A short antenna run identified both ways: ``(experiment, two-stage Results, joint Results)``.

    Same sizes as ``tests/test_refine.py``'s ``SMALL`` so that the compiled solver is shared.
    """
    from vgjax.results import Results

    ex = simulate.antenna(noise_px=0.1, duration=8.0, n_targets=6)
    modes, X = vgjax.two_stage(ex.cameras, ex.uv, ex.fs)
    fit = vgjax.refine(ex.cameras, ex.uv, ex.fs, modes)
    return (ex, Results.from_two_stage(ex.cameras, ex.uv, ex.fs, modes, X, settings={"preset": "antenna"}),
            Results.from_fit(fit, ex.uv, ex.fs, settings={"preset": "antenna"}))


def cantilever_beam():
    """``(X0 (12, 3) mm, frequency (3,) Hz, damping (3,), shapes (3, 12, 3) mm)``: the 1.2 m
    steel cantilever of ``benchmarks/design.py`` (10 Hermite elements, 40 x 8 mm; its two
    lowest weak-axis modes and lowest strong-axis mode at 12 targets on both face edges)."""
    E, rho, L, b, h, n_el = 210e3, 7.85e-9, 1200.0, 40.0, 8.0, 10  # N/mm^2, t/mm^3, mm
    le = L / n_el

    def modes(I):
        k = E * I / le**3 * np.array([[12, 6 * le, -12, 6 * le], [6 * le, 4 * le**2, -6 * le, 2 * le**2],
                                      [-12, -6 * le, 12, -6 * le], [6 * le, 2 * le**2, -6 * le, 4 * le**2]])
        m = rho * b * h * le / 420 * np.array([[156, 22 * le, 54, -13 * le],
                                               [22 * le, 4 * le**2, 13 * le, -3 * le**2],
                                               [54, 13 * le, 156, -22 * le],
                                               [-13 * le, -3 * le**2, -22 * le, 4 * le**2]])
        K, M = np.zeros((2 * n_el + 2,) * 2), np.zeros((2 * n_el + 2,) * 2)
        for e in range(n_el):
            K[2 * e:2 * e + 4, 2 * e:2 * e + 4] += k
            M[2 * e:2 * e + 4, 2 * e:2 * e + 4] += m
        w2, V = np.linalg.eig(np.linalg.solve(M[2:, 2:], K[2:, 2:]))  # clamped at x = 0
        order = np.argsort(w2.real)
        return np.sqrt(w2.real[order]) / (2 * np.pi), V[0::2, order].real  # deflections at the free nodes

    (f_w, V_w), (f_s, V_s) = modes(b * h**3 / 12), modes(h * b**3 / 12)
    targets = np.linspace(1, n_el, 12).round().astype(int) - 1
    X0 = np.stack([np.linspace(0, L, n_el + 1)[1:][targets] - L / 2, 30.0 * (np.arange(12) % 2 - 0.5),
                   np.zeros(12)], axis=1)
    shapes, freqs = [], []
    for f, V, axis, amp in ((f_w[0], V_w[:, 0], 1, 5.0), (f_w[1], V_w[:, 1], 1, 2.0), (f_s[0], V_s[:, 0], 2, 1.5)):
        s = np.zeros((12, 3), complex)
        s[:, axis] = amp * V[targets] / np.abs(V[targets]).max()
        shapes.append(s)
        freqs.append(f)
    order = np.argsort(freqs)
    return X0, np.asarray(freqs)[order], np.array([0.005, 0.003, 0.004])[order], np.asarray(shapes)[order]
