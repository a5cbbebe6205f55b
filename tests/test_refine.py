import jax.numpy as jnp
import numpy as np
import pytest

import vgjax
from vgjax import simulate

SMALL = dict(duration=8.0, n_targets=6)


def _perturbed(truth, rel=1e-3):
    return vgjax.Modes(frequency=jnp.asarray(truth.frequency * (1 + rel)), damping=jnp.asarray(truth.damping * 1.3),
                       shapes=jnp.asarray(truth.shapes * 1.02), emac=jnp.ones(5), mpc=jnp.ones(5))


def test_noise_free_returns_truth():
    ex = simulate.antenna(noise_px=0.0, **SMALL)
    fit = vgjax.refine(ex.cameras, ex.uv, ex.fs, _perturbed(ex.truth))
    assert fit.converged
    np.testing.assert_allclose(np.asarray(fit.modes.frequency), ex.truth.frequency, rtol=1e-8)
    np.testing.assert_allclose(np.asarray(fit.modes.damping), ex.truth.damping, rtol=1e-8)
    np.testing.assert_allclose(np.asarray(fit.modes.shapes), ex.truth.shapes, atol=1e-8)
    np.testing.assert_allclose(np.asarray(fit.X0), ex.truth.X0, atol=1e-8)
    assert float(fit.cost) < 1e-12 and float(fit.rms_px) < 1e-7


def test_noise_rms_and_standard_errors_match_monte_carlo():
    seeds = range(16)
    exs = [simulate.antenna(noise_px=0.1, seed=s, **SMALL) for s in seeds]
    init = [_perturbed(ex.truth, rel=2e-4) for ex in exs]
    fit = vgjax.refine_batch(exs[0].cameras, np.stack([ex.uv for ex in exs]), exs[0].fs, init)
    assert fit.modes.frequency.shape == (16, 5)
    assert np.all(np.asarray(fit.result) == 0)
    np.testing.assert_allclose(np.asarray(fit.rms_px), 0.1, rtol=0.05)
    truth = exs[0].truth
    for what in ("frequency", "damping"):
        est = np.asarray(getattr(fit.modes, what))
        spread = np.sqrt(np.mean((est - getattr(truth, what)) ** 2, axis=0))  # (5,)
        reported = np.median(np.asarray(getattr(fit.modes, f"{what}_std")), axis=0)
        pooled = np.sqrt(np.mean((spread / reported) ** 2))
        assert 0.7 < pooled < 1.3, (what, spread / reported)


def test_batch_matches_single_refine():
    exs = [simulate.antenna(noise_px=0.1, seed=s, **SMALL) for s in (0, 1)]
    init = [_perturbed(ex.truth, rel=2e-4) for ex in exs]
    batch = vgjax.refine_batch(exs[0].cameras, np.stack([ex.uv for ex in exs]), exs[0].fs, init)
    single = vgjax.refine(exs[1].cameras, exs[1].uv, exs[1].fs, init[1])
    np.testing.assert_allclose(np.asarray(batch.modes.damping[1]), np.asarray(single.modes.damping), rtol=1e-6)


def test_crlb_matches_reported_standard_errors():
    ex = simulate.antenna(noise_px=0.1, **SMALL)
    fit = vgjax.refine(ex.cameras, ex.uv, ex.fs, _perturbed(ex.truth, rel=2e-4))
    bound = vgjax.crlb(ex.cameras, ex.truth.X0, ex.truth.modes, ex.fs, SMALL["duration"], 0.1)
    np.testing.assert_allclose(np.asarray(fit.modes.damping_std), bound["damping"], rtol=0.1)
    np.testing.assert_allclose(np.asarray(fit.modes.frequency_std), bound["frequency"], rtol=0.1)


def test_time_offset_recovered_and_missing_masked():
    offset = 0.3 / 150.0
    ex = simulate.antenna(noise_px=0.05, time_offsets=[0.0, offset], missing=0.1, **SMALL)
    fit = vgjax.refine(ex.cameras, ex.uv, ex.fs, _perturbed(ex.truth, rel=2e-4), time_offsets=True)
    assert fit.converged
    assert abs(float(fit.time_offsets[1]) - offset) * 150.0 < 0.02
    assert float(fit.time_offsets_std[1]) > 0
    np.testing.assert_allclose(np.asarray(fit.rms_px), 0.05, rtol=0.05)


def test_fixed_cameras_gauge():
    ex = simulate.antenna(noise_px=0.0, **SMALL)
    fit = vgjax.refine(ex.cameras, ex.uv, ex.fs, _perturbed(ex.truth), prior="fixed")
    np.testing.assert_allclose(np.asarray(fit.modes.damping), ex.truth.damping, rtol=1e-8)
    np.testing.assert_array_equal(np.asarray(fit.cameras[1].tvec), np.asarray(ex.cameras[1].tvec))


def test_bad_input():
    ex = simulate.antenna(noise_px=0.1, duration=2.0, n_targets=4)
    init = ex.truth.modes
    with pytest.raises(vgjax.InputError, match="C = 2 cameras"):
        vgjax.refine(ex.cameras, ex.uv[:1], ex.fs, init)
    with pytest.raises(vgjax.InputError, match="init has no modes"):
        vgjax.refine(ex.cameras, ex.uv, ex.fs, init.select(np.zeros(5, bool)))
    with pytest.raises(vgjax.InputError, match="init.shapes"):
        vgjax.refine(ex.cameras, ex.uv[:, :, :3], ex.fs, init)
    uv = ex.uv.copy()
    uv[:, :, 2] = np.nan
    with pytest.raises(vgjax.InputError, match=r"targets \[2\] have no observation"):
        vgjax.refine(ex.cameras, uv, ex.fs, init)
    with pytest.raises(vgjax.InputError, match="robust"):
        vgjax.refine(ex.cameras, ex.uv, ex.fs, init, robust="l1")
    with pytest.raises(vgjax.InputError, match="prior"):
        vgjax.refine(ex.cameras, ex.uv, ex.fs, init, prior=0.1)
