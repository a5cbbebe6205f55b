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
