import numpy as np
import pytest

import vgjax
from vgjax import simulate


def test_two_stage_antenna_frequencies():
    ex = simulate.antenna(noise_px=0.05)
    modes, X = vgjax.two_stage(ex.cameras, ex.uv, ex.fs)
    assert X.shape == (9000, 18, 3)
    assert modes.shapes.shape == (5, 18, 3)
    np.testing.assert_allclose(np.asarray(modes.frequency), ex.truth.frequency, rtol=5e-3)
    macs = np.diag(np.asarray(vgjax.mac(modes.shapes, ex.truth.shapes)))
    assert np.all(macs > 0.99)


@pytest.mark.parametrize("seed", [0, 1])
def test_two_stage_damping_per_mode(seed):
    """Two-stage damping against the truth, mode by mode (30 s, 0.1 px), with the default
    ERA horizon (decimated 10x: 29 block rows span 1.9 s). Modes 2-5 come out within 5 %;
    the 0.21 Hz mode, six periods long here, within 50 % (60 s over 8 seeds: mean within
    1.2 %, benchmarks/two_stage_horizon.py). At the full rate (0.19 s of its 4.8 s
    period) it is biased several times high."""
    ex = simulate.antenna(noise_px=0.1, duration=30.0, seed=seed)
    modes, _ = vgjax.two_stage(ex.cameras, ex.uv, ex.fs)
    assert modes.n_modes == 5
    np.testing.assert_allclose(np.asarray(modes.frequency), ex.truth.frequency, rtol=1e-3)
    ratio = np.asarray(modes.damping) / ex.truth.damping
    assert np.all(np.abs(ratio[1:] - 1) < 0.05), ratio
    assert abs(ratio[0] - 1) < 0.5, ratio
    full_rate, _ = vgjax.two_stage(ex.cameras, ex.uv, ex.fs, decimate=None)
    assert float(full_rate.damping[0]) / ex.truth.damping[0] > 3


def test_two_stage_survives_outliers_by_default():
    """1 % of the observations moved by 5-50 px: the default Hampel pass drops them (with
    a warning), and two-stage finds every mode with its damping within 30 %. Without it the
    decimation's low-pass still keeps the modes, but mode 1's damping comes out 4x the
    truth (and at the full rate only 2 modes are found)."""
    ex = simulate.antenna(noise_px=0.1, duration=30.0, seed=3)
    uv, _ = simulate.mistracks(ex.uv, 7, fraction=0.01)
    with pytest.warns(vgjax.VgjaxWarning, match="dropped as spikes"):
        modes, _ = vgjax.two_stage(ex.cameras, uv, ex.fs)
    np.testing.assert_allclose(np.asarray(modes.frequency), ex.truth.frequency, rtol=1e-3)
    assert np.all(np.abs(np.asarray(modes.damping) / ex.truth.damping - 1) < 0.3)
    undefended, _ = vgjax.two_stage(ex.cameras, uv, ex.fs, despike_tracks=False)
    pairs = vgjax.pair_modes(undefended, ex.truth.modes)
    assert np.any(pairs < 0) or np.max(np.abs(np.asarray(undefended.damping)[pairs] / ex.truth.damping - 1)) > 1.0


def test_two_stage_with_gaps_drops_unusable_targets():
    ex = simulate.antenna(noise_px=0.05, duration=20.0, missing=0.05, seed=2)
    uv = ex.uv.copy()
    uv[:, :, 5] = np.nan  # target 6 never seen
    with pytest.warns(UserWarning, match=r"targets \[5\] dropped"):
        modes, X = vgjax.two_stage(ex.cameras, uv, ex.fs)
    assert np.all(np.isnan(np.asarray(modes.shapes)[:, 5]))
    np.testing.assert_allclose(np.asarray(modes.frequency), ex.truth.frequency, rtol=5e-3)


def test_two_stage_bad_input():
    ex = simulate.antenna(noise_px=0.05, duration=1.0)
    with pytest.raises(vgjax.InputError, match=r"uv must have 4 dimensions"):
        vgjax.two_stage(ex.cameras, ex.uv[:, :, 0], ex.fs)
    with pytest.raises(vgjax.InputError, match="C = 2"):
        vgjax.two_stage(ex.cameras, ex.uv[:1], ex.fs)
    with pytest.raises(vgjax.InputError, match="fs"):
        vgjax.two_stage(ex.cameras, ex.uv, -150.0)
    with pytest.raises(vgjax.InputError, match="no target"):
        vgjax.two_stage(ex.cameras, np.full_like(ex.uv, np.nan), ex.fs)


def test_near_parallel_rays_warn_with_the_angle():
    cams = [simulate.look_at(simulate.PAPER_N1, (-20.0, 0.0, 1500.0)), simulate.look_at(simulate.PAPER_N2, (20.0, 0.0, 1500.0))]
    ex = simulate.antenna(noise_px=0.05, duration=8.0, n_targets=6, cameras=cams)
    with pytest.warns(vgjax.GeometryWarning, match=r"triangulation angle 1\.\d+ deg"):
        vgjax.two_stage(ex.cameras, ex.uv, ex.fs)


def test_despike_keeps_a_mode_ringing_near_nyquist():
    """A 3 px mode at 25 Hz filmed at 100 fps (4 samples per period, phase 0: every other
    sample on the running median) departs from any 7-frame median by its amplitude; it is
    vibration, not mis-tracks. Spikes of 20 px inside the ringing (8 x its amplitude) and of
    2 px where the track is quiet are still dropped, and nothing else."""
    rng = np.random.default_rng(1)
    t = np.arange(3000) / 100.0
    uv = np.zeros((1, t.size, 2, 2))
    uv[0, :, :, 0] = (3.0 * np.exp(-0.5 * t) * np.sin(2 * np.pi * 25.0 * t))[:, None]
    uv[0, :, :, 1] = (1.5 * np.exp(-0.7 * t) * np.sin(2 * np.pi * 23.3 * t + 0.4))[:, None]
    uv += 0.05 * rng.standard_normal(uv.shape)
    hit = np.zeros(uv.shape[:3], bool)
    hit[0, [40, 75], 0] = True  # while it rings (amplitude ~2.4 px)
    hit[0, [2000, 2600], 1] = True  # where the track is quiet
    spiked = uv.copy()
    spiked[0, [40, 75], 0, 0] += 20.0
    spiked[0, [2000, 2600], 1, 1] -= 2.0
    _, dropped = vgjax.pipeline.despike(uv)
    assert not dropped.any()
    _, dropped = vgjax.pipeline.despike(spiked)
    np.testing.assert_array_equal(dropped, hit)
    with pytest.raises(vgjax.InputError, match="block"):
        vgjax.pipeline.despike(uv, block=2)


def test_sort_based_order_statistics_are_numpys():
    """The sort-based median and upper quartile (the Hampel filter's, the tracker's noise
    floor's) and the running median equal np.nanmedian and np.nanpercentile(method="lower"),
    NaNs, infinities and all-NaN rows included."""
    import warnings

    from vgjax.order_statistics import nan_upper_quartile, nanmedian, running_nanmedian

    rng = np.random.default_rng(0)
    for shape, axis in [((3, 50, 4, 2, 7), -1), ((2, 101, 5, 2), 1), ((4, 6), 0), ((1, 75, 40, 2), 1)]:
        x = rng.standard_normal(shape)
        x[rng.random(shape) < 0.3] = np.nan
        x[rng.random(shape) < 0.05] = np.inf
        x[0] = np.nan
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN slices
            np.testing.assert_array_equal(nanmedian(x, axis), np.nanmedian(x, axis=axis))
            np.testing.assert_array_equal(nan_upper_quartile(x, axis),
                                          np.nanpercentile(x, 75, axis=axis, method="lower"))
            for window in [w for w in (3, 7, 13) if w <= shape[axis]]:  # the network's; np.sort's beyond 11
                windows = np.lib.stride_tricks.sliding_window_view(x, window, axis=axis)
                np.testing.assert_array_equal(running_nanmedian(x, window, axis), np.nanmedian(windows, axis=-1))


def test_despike_drops_mistracks_only():
    ex = simulate.antenna(noise_px=0.1, duration=8.0, n_targets=6)
    uv = ex.uv.copy()
    rng = np.random.default_rng(0)
    hit = rng.random(uv.shape[:3]) < 0.01
    uv[hit] += rng.choice([-1.0, 1.0], (hit.sum(), 2)) * rng.uniform(5, 50, (hit.sum(), 1))
    clean, dropped = vgjax.pipeline.despike(uv)
    np.testing.assert_array_equal(dropped, hit)  # every mis-track, and nothing else
    assert np.isnan(clean[hit]).all() and np.array_equal(clean[~hit], uv[~hit])
    with pytest.warns(UserWarning, match="dropped as spikes"):
        modes, _ = vgjax.two_stage(ex.cameras, uv, ex.fs, despike_tracks=True)
    ref, _ = vgjax.two_stage(ex.cameras, ex.uv, ex.fs)
    assert modes.n_modes == ref.n_modes
    np.testing.assert_allclose(np.asarray(modes.frequency), np.asarray(ref.frequency), rtol=1e-3)
