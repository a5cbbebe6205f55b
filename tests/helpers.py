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
