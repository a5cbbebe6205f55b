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


@pytest.mark.slow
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


def _two_modes(duration=60.0, phase_step=0.0, noise=0.01, seed=0):
    """Two decaying modes (1.3, 2.9 Hz) on 3 channels at 50 Hz, 1 % noise; ``phase_step``
    rad between neighbouring channels makes the shapes complex (non-proportional damping,
    or channels sampled at offsets)."""
    from vgjax.joint.motion import modal_response

    psi = np.array([[1.0, 0.7, -0.5], [0.6, -0.8, 0.9]]) * np.exp(1j * phase_step * np.arange(3))[None]
    t = np.arange(int(duration * 50.0)) / 50.0
    y = np.asarray(modal_response(np.array([1.3, 2.9]), np.array([0.01, 0.02]), psi, t))
    return y + noise * np.random.default_rng(seed).standard_normal(y.shape)


@pytest.mark.parametrize("phase_step", [0.0, 0.3, 0.6])
def test_complex_modes_are_kept_and_no_noise_pole_is_a_mode(phase_step):
    """Complex shapes (MPC 0.4) were dropped by MPC >= 0.7 (no mode at 0.6 rad); a clean
    60 s record gained a noise mode at 3.1 Hz (stable over the high orders, EMAC 0.51, MPC
    0.75): the modal energy over the noise tells it apart."""
    m, d = vgjax.identify(_two_modes(phase_step=phase_step), 50.0, return_diagram=True)
    np.testing.assert_allclose(np.asarray(m.frequency), [1.3, 2.9], rtol=2e-3)
    assert np.all(np.asarray(m.mpc) < 0.6) == (phase_step == 0.6)
    assert any(r["reason"] == "energy" for r in d.rejected) or phase_step > 0  # high-order noise was stable
    assert 0.2e-4 < d.noise_variance < 2e-4  # 1 % noise, 1e-4; decimated by 2 with a 0.8-Nyquist low-pass: 0.4e-4


def test_a_stable_pole_rejected_by_a_shape_criterion_is_reported():
    y = _two_modes(phase_step=0.6)
    with pytest.warns(vgjax.ModelWarning, match=r"stable pole at 1\.3 Hz .* MPC 0\.\d+ is below 0\.7"):
        m = vgjax.identify(y, 50.0, mpc_min=0.7)
    assert m.n_modes == 0


@pytest.mark.parametrize("flaw", ["offset", "duplicate", "dead", "drift"])
def test_sensor_flaws_give_no_spurious_mode(flaw):
    y = _two_modes(duration=30.0)
    t = np.arange(len(y)) / 50.0
    y = {"offset": y + [5.0, -3.0, 10.0], "duplicate": np.c_[y, y[:, 0]], "dead": np.c_[y, np.zeros(len(y))],
         "drift": y + np.outer(t / t[-1], [2.0, -1.0, 0.5])}[flaw]
    m = vgjax.identify(y, 50.0)
    np.testing.assert_allclose(np.asarray(m.frequency), [1.3, 2.9], rtol=2e-3)
    if flaw == "drift":
        with pytest.warns(vgjax.ModelWarning, match="residuals drift"):
            vgjax.refine_signals(y, 50.0, m)


def test_more_channels_than_a_short_clip_supports():
    """1118 channels, 300 samples (a grid of points on a short clip): identify works on
    the leading principal components, says so, and maps the shapes back."""
    rng = np.random.default_rng(4)
    y = _two_modes(duration=6.0, noise=0.0)[:, :2] @ rng.standard_normal((2, 1118)) + 0.01 * rng.standard_normal(
        (300, 1118))
    with pytest.warns(vgjax.VgjaxWarning, match="1118 channels on 300 samples: identified on their 37 principal"):
        m, d = vgjax.identify(y, 50.0, return_diagram=True)
    np.testing.assert_allclose(np.asarray(m.frequency), [1.3, 2.9], rtol=5e-3)
    assert m.shapes.shape == (2, 1118) and d.principal_components == 37


def test_warnings_number_modes_as_the_tables_do():
    from vgjax.joint.motion import modal_response

    t = np.arange(200) / 50.0  # 4 s of a 0.1 %-damped mode: its damping is not resolved
    y = np.asarray(modal_response(np.array([1.3]), np.array([0.001]), np.array([[1.0, 0.5]]) + 0j, t))
    y = y + 0.2 * np.random.default_rng(1).standard_normal(y.shape)
    start = vgjax.Modes(frequency=np.array([1.3]), damping=np.array([0.001]), shapes=np.ones((1, 2)) + 0j,
                        emac=np.ones(1), mpc=np.ones(1))
    with pytest.warns(vgjax.ResolutionWarning, match=r"mode 1 \(1\.3"):
        vgjax.refine_signals(y, 50.0, start, excitation="free")


def test_principal_directions_from_either_gram_matrix_are_the_svds():
    """identify's channel reduction: the leading right singular vectors from the smaller Gram
    matrix, whether the samples or the channels are fewer, span what the SVD's span."""
    from vgjax.stabilization_diagram import _principal_directions

    rng = np.random.default_rng(1)
    for T, m in ((60, 200), (300, 80)):
        flat = rng.normal(size=(T, 5)) @ rng.normal(size=(5, m)) * 10 + rng.normal(size=(T, m))
        V = _principal_directions(flat, 8)
        ref = np.linalg.svd(flat, full_matrices=False)[2][:8].T
        np.testing.assert_allclose(V.T @ V, np.eye(8), atol=1e-8)
        np.testing.assert_allclose(np.abs(np.sum(V * ref, axis=0)), 1.0, atol=1e-6)  # the same vectors up to sign
