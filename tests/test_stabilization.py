import numpy as np
import pytest

import vgjax
from helpers import DATA, decay_signal


def test_one_decomposition_serves_every_order():
    y, tr = decay_signal(noise=0.01)
    d = vgjax.stabilization(y, tr["fs"], orders=range(2, 31, 2), block_rows=20)
    for order in (6, 12, 30):
        direct = vgjax.era(y, tr["fs"], order, block_rows=20)
        at = d.modes_at(order)
        np.testing.assert_allclose(np.asarray(at.frequency), np.asarray(direct.frequency), rtol=1e-9)
        np.testing.assert_allclose(np.asarray(at.damping), np.asarray(direct.damping), rtol=1e-7)
    assert d.frequency.shape == (15, 15) and d.shapes.shape == (15, 15, 6)


def test_stability_flags_mark_physical_poles():
    y, tr = decay_signal(noise=0.01)
    d = vgjax.stabilization(y, tr["fs"])
    top = d.stable[-1] & d.valid[-1]
    for f in tr["frequency"]:
        assert np.any(np.abs(d.frequency[-1][top] - f) / f < 1e-3)


@pytest.mark.parametrize("n_channels", [1, 6, 120])
def test_identify_noise_free_any_channel_count(n_channels):
    y, tr = decay_signal(n_channels=n_channels, n_samples=1200)
    m = vgjax.identify(y, tr["fs"])
    assert m.n_modes == 3
    np.testing.assert_allclose(np.asarray(m.frequency), tr["frequency"], rtol=1e-6)
    np.testing.assert_allclose(np.asarray(m.damping), tr["damping"], rtol=1e-5)


def test_identify_with_noise_and_diagram():
    y, tr = decay_signal(noise=0.05, n_samples=3000)
    m, d = vgjax.identify(y, tr["fs"], return_diagram=True)
    assert isinstance(d, vgjax.Stabilization)
    assert m.n_modes == 3
    np.testing.assert_allclose(np.asarray(m.frequency), tr["frequency"], rtol=2e-3)
    np.testing.assert_allclose(np.asarray(m.damping), tr["damping"], rtol=0.3)


def test_next_koma_shear_frame():
    """Ambient data: NExT + ERA finds all 5 modes of KOMA's simulated shear frame."""
    src = DATA / "koma_shearframe_sim"
    y = np.load(src / "data_shearframe.npy")
    f_ref = np.load(src / "omega_n.npy") / (2 * np.pi)
    xi_ref = np.load(src / "xi_ref.npy")
    R = vgjax.next_correlations(y, 400)
    m = vgjax.identify(R[1:], 12.0)  # lag 0 holds the measurement noise
    assert m.n_modes == 5
    np.testing.assert_allclose(np.asarray(m.frequency), f_ref, rtol=0.05)
    ratio = np.asarray(m.damping) / xi_ref
    assert np.all((ratio > 0.5) & (ratio < 2.0))
    phi = np.asarray(m.shapes)[:, :, 0]  # correlations against reference storey 1
    assert np.all(np.diag(np.asarray(vgjax.mac(phi, np.asarray(np.load(src / "phi_ref.npy")).T))) > 0.9)


def test_next_correlations_definition():
    rng = np.random.default_rng(0)
    y = rng.standard_normal((256, 2))
    R = np.asarray(vgjax.next_correlations(y, 5, references=[1], demean=False))
    for lag in range(5):
        assert R[lag, 0, 0] == pytest.approx(np.sum(y[lag:, 0] * y[: 256 - lag, 1]) / 256)


def test_bad_input():
    y, tr = decay_signal(n_samples=300)
    with pytest.raises(vgjax.InputError, match="orders"):
        vgjax.stabilization(y, tr["fs"], orders=[0, 2])
    with pytest.raises(vgjax.InputError, match="max_lag"):
        vgjax.next_correlations(y, 300)
    with pytest.raises(vgjax.InputError, match="references"):
        vgjax.next_correlations(y, 10, references=[7])
