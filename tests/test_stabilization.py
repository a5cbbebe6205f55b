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


def test_decimate_signal_keeps_the_band_and_the_first_samples():
    """Zero phase and unit gain in the pass band (a free decay keeps its first samples, the
    ones that carry most of its energy); a component above the new Nyquist rate is removed."""
    from vgjax.stabilization_diagram import decimate_signal

    fs, q = 150.0, 10
    t = np.arange(3000) / fs
    slow = np.exp(-0.05 * t) * np.cos(2 * np.pi * 0.21 * t + 0.3) + 0.5 * np.exp(-0.3 * t) * np.sin(2 * np.pi * 2.4 * t)
    fast = 0.2 * np.sin(2 * np.pi * 40.0 * t)  # far above the new Nyquist frequency (7.5 Hz)
    y = np.stack([slow + fast, 2 * slow], axis=1)
    out = decimate_signal(y, q)
    assert out.shape == (300, 2)
    np.testing.assert_allclose(out[:, 1], 2 * slow[::q], atol=4e-3)  # 0.2 % of the amplitude, ends included
    # the 40 Hz component is gone (its reflection about the last sample leaves a step there, as filtfilt's)
    np.testing.assert_allclose(out[:-10, 0], slow[:-10 * q:q], atol=4e-3)  # (the filter spans 10 samples)
    assert decimate_signal(y, 1) is not None and np.array_equal(decimate_signal(y, 1), y)
    with pytest.raises(vgjax.InputError, match="too few"):
        decimate_signal(y[:50], q)


def test_identify_chooses_the_time_horizon_on_the_antenna():
    """The issue's case (150 fps, 0.21 Hz mode): at the full rate ERA's damping of mode 1 is
    ten times the truth; decimate="auto" decimates 10x and brings every mode's damping
    within 10 % (benchmarks/two_stage_horizon.py: 8 seeds)."""
    ex = vgjax.simulate.antenna(noise_px=0.1, duration=60.0, seed=3)
    modes, X, diagram = vgjax.two_stage(ex.cameras, ex.uv, ex.fs, return_diagram=True)
    assert diagram.decimation == 10 and diagram.fs == 15.0 and diagram.block_rows == 29
    assert diagram.settings()["era_horizon_s"] == pytest.approx(29 / 15.0)
    pairs = vgjax.pair_modes(modes, ex.truth.modes)
    assert np.all(pairs >= 0)
    np.testing.assert_allclose(np.asarray(modes.damping)[pairs], ex.truth.damping, rtol=0.1)
    np.testing.assert_allclose(np.asarray(modes.frequency)[pairs], ex.truth.frequency, rtol=1e-3)
    full_rate = vgjax.two_stage(ex.cameras, ex.uv, ex.fs, decimate=None)[0]
    assert float(full_rate.damping[0]) > 5 * ex.truth.damping[0]
    Y = X - X.mean(0)
    by_hand = vgjax.identify(Y, ex.fs, decimate=10, frequency_range=(0.1, 2.5))
    assert by_hand.n_modes == 5
    assert vgjax.identify(Y, ex.fs, frequency_range=(0.1, 2.5), return_diagram=True)[1].decimation == 10


@pytest.mark.parametrize("bad", ["yes", 0, 2.5, True])
def test_identify_bad_decimate(bad):
    y, tr = decay_signal(noise=0.01)
    with pytest.raises(vgjax.InputError, match="decimate"):
        vgjax.identify(y, tr["fs"], decimate=bad)


def test_short_record_keeps_a_mode_the_decimated_data_lose():
    """5 s of the antenna (one period of the 0.21 Hz mode): decimated 2x, ERA no longer
    finds that mode; identify keeps it from its full-rate pass and says so."""
    ex = vgjax.simulate.antenna(noise_px=0.1, duration=5.0, seed=0)
    modes, _, diagram = vgjax.two_stage(ex.cameras, ex.uv, ex.fs, return_diagram=True)
    assert diagram.decimation == 2 and len(diagram.kept_from_full_rate) == 1
    assert abs(diagram.kept_from_full_rate[0] / 0.21 - 1) < 0.01
    assert np.all(vgjax.pair_modes(modes, ex.truth.modes) >= 0)
    assert np.all(np.diff(np.asarray(modes.frequency)) > 0)
    assert diagram.settings()["era_modes_kept_from_full_rate_hz"] == list(diagram.kept_from_full_rate)
