import cv2
import numpy as np
import pytest

import vgjax
from vgjax import simulate
from vgjax.errors import InputError


def test_antenna_preset_layout():
    ex = simulate.antenna(noise_px=0.0, duration=2.0)
    assert ex.uv.shape == (2, 300, 18, 2)
    assert ex.fs == 150.0 and len(ex.cameras) == 2
    np.testing.assert_allclose(ex.truth.frequency, [0.21, 1.07, 1.26, 2.21, 2.39])
    np.testing.assert_allclose(ex.truth.damping, [0.0003, 0.0014, 0.0006, 0.0038, 0.0026])
    assert ex.truth.shapes.shape == (5, 18, 3)
    np.testing.assert_allclose(np.linalg.norm(ex.truth.X0[:, :2], axis=1), 375.0)
    np.testing.assert_array_equal(np.asarray(ex.cameras[0].K), simulate.PAPER_N1)
    dist = [np.linalg.norm(np.asarray(c.center)) for c in ex.cameras]
    assert all(1400 < d < 1700 for d in dist)
    w, h = ex.cameras[0].image_size
    assert np.all((ex.uv[..., 0] > 0) & (ex.uv[..., 0] < w) & (ex.uv[..., 1] > 0) & (ex.uv[..., 1] < h))


def test_shapes_are_smooth_not_noise():
    X0 = simulate.antenna_geometry()
    S = simulate.antenna_shapes(X0)
    # smooth round the rim: nearly all energy in circumferential harmonics 0..4
    # (white noise on 18 targets would put about half there)
    spec = np.abs(np.fft.rfft(S, axis=1)) ** 2
    assert np.all(spec[:, :5].sum(axis=(1, 2)) / spec.sum(axis=(1, 2)) > 0.99)
    # the five shapes are distinct (auto-MAC off-diagonals small)
    M = np.asarray(vgjax.mac(S, S))
    assert np.all(M[~np.eye(5, dtype=bool)] < 0.5)


def test_projection_against_opencv_independent_path():
    """The simulator's pixels equal OpenCV's projection of the true motion."""
    ex = simulate.antenna(noise_px=0.0, duration=1.0)
    t = ex.truth
    X = t.X0[None] + np.real(np.einsum("rpa,rt->tpa", t.shapes, np.exp(np.outer(
        -t.damping * 2 * np.pi * t.frequency + 1j * 2 * np.pi * t.frequency * np.sqrt(1 - t.damping**2), t.time))))
    np.testing.assert_allclose(t.X0[None] + t.displacement, X, atol=1e-10)
    for c, cam in enumerate(ex.cameras):
        K, d, r, tv, _ = cam.to_opencv()
        ref, _ = cv2.projectPoints(X.reshape(-1, 3), r, tv, K, d)
        np.testing.assert_allclose(ex.uv[c].reshape(-1, 2), ref[:, 0], atol=1e-9)


def test_noise_level_missing_and_seed():
    a = simulate.antenna(noise_px=0.0, duration=4.0)
    b = simulate.antenna(noise_px=0.2, duration=4.0, missing=0.1, seed=3)
    resid = (b.uv - a.uv)[np.isfinite(b.uv)]
    assert np.std(resid) == pytest.approx(0.2, rel=0.02)
    frac = np.mean(np.isnan(b.uv[..., 0]))
    assert frac == pytest.approx(0.1, abs=0.01)
    c = simulate.antenna(noise_px=0.2, duration=4.0, missing=0.1, seed=3)
    np.testing.assert_array_equal(b.uv, c.uv)


def test_experiment_bad_input():
    cams = simulate.antenna_cameras()
    X0 = simulate.antenna_geometry(4)
    modes = {"frequency": [1.0], "damping": [0.01], "shapes": np.ones((1, 4, 3))}
    with pytest.raises(vgjax.InputError, match="shapes"):
        simulate.experiment(cams, X0, {**modes, "shapes": np.ones((1, 5, 3))}, 100.0, 1.0, 0.1)
    with pytest.raises(vgjax.InputError, match="missing"):
        simulate.experiment(cams, X0, {"frequency": [1.0]}, 100.0, 1.0, 0.1)
    with pytest.raises(vgjax.InputError, match="fs must be a positive"):
        simulate.experiment(cams, X0, modes, 0.0, 1.0, 0.1)
    with pytest.raises(vgjax.InputError, match="damping ratios"):
        simulate.experiment(cams, X0, {**modes, "damping": [1.5]}, 100.0, 1.0, 0.1)
    with pytest.raises(vgjax.InputError, match=r"occlusions\[0\]: camera"):
        simulate.experiment(cams, X0, modes, 100.0, 1.0, 0.1, occlusions=[(2, [0], 0.0, 0.5)])
    with pytest.raises(vgjax.InputError, match=r"occlusions\[0\] must be"):
        simulate.experiment(cams, X0, modes, 100.0, 1.0, 0.1, occlusions=[(0, [0])])


def test_occlusion_hides_exactly_its_window():
    ex = simulate.antenna(noise_px=0.0, duration=4.0, fs=100.0, occlusions=[(1, [2, 5, 7], 1.0, 2.0)])
    hidden = np.isnan(ex.uv[..., 0])
    expected = np.zeros_like(hidden)
    expected[1, 100:200][:, [2, 5, 7]] = True
    np.testing.assert_array_equal(hidden, expected)


def test_render_experiment_tracks_to_truth_with_occlusion():
    """Rendered frames of the antenna test: tracking recovers the exact pixels, and an
    occluded target is missing exactly while it is hidden, then re-acquired."""
    from vgjax import tracking

    ex = simulate.antenna(noise_px=0.0, duration=0.8, n_targets=6, occlusions=[(0, [2], 0.2, 0.4)])
    videos = [simulate.render(ex, c, vignetting=0.2) for c in range(2)]
    assert len(videos[0]) == 120 and videos[0].shape == (480, 640) and videos[0].dtype == np.uint16
    np.testing.assert_array_equal(videos[0][7], videos[0][7])  # frames are reproducible
    assert not np.array_equal(videos[0][7], videos[0][8])
    truth = np.stack([v.uv_true for v in videos])
    np.testing.assert_allclose(truth, np.asarray([c.project(ex.truth.X0 + ex.truth.displacement)
                                                  for c in ex.cameras]), atol=1e-9)
    tracks = tracking.track(videos, np.round(truth[:, 0]), chunk=64)
    lost = np.isnan(tracks.uv[..., 0])
    np.testing.assert_array_equal(lost, np.isnan(ex.uv[..., 0]))
    err = tracks.uv - truth
    assert np.sqrt(np.nanmean(np.sum(err**2, -1))) < 0.02  # 1 % image noise
    dots = simulate.render(ex, 1, kind="dot", radius_px=3.0, bit_depth=8, background=40, contrast=200, noise=2)
    assert dots[0].dtype == np.uint8
    est = vgjax.tracking.detect.refine_dots(dots[0].astype(float), truth[1, 0] + 0.4, radius=6)
    np.testing.assert_allclose(est, truth[1, 0], atol=0.05)


def test_render_bad_input():
    ex = simulate.antenna(noise_px=0.0, duration=0.1, n_targets=3)
    with pytest.raises(InputError, match="camera"):
        simulate.render(ex, 2)
    with pytest.raises(InputError, match="kind"):
        simulate.render(ex, 0, kind="cross")
    with pytest.raises(InputError, match="bit_depth"):
        simulate.render(ex, 0, bit_depth=20)
    with pytest.raises(InputError, match="saturates"):
        simulate.render(ex, 0, bit_depth=8)
    with pytest.raises(InputError, match="experiment"):
        simulate.render(ex.uv, 0)


def test_three_cameras_track_what_each_sees():
    """A camera beyond the second that misses a target at the start (NaN in uv0, as
    match_targets gives it) tracks the others; its track of that target stays NaN, and
    two-stage then uses the two views that have it."""
    from vgjax import tracking

    cams = [simulate.look_at(simulate.PAPER_N1, c, image_size=(640, 480))
            for c in [(-400.0, 0.0, 1450.0), (400.0, 0.0, 1450.0), (0.0, 350.0, 1500.0)]]
    ex = simulate.antenna(noise_px=0.0, duration=0.8, n_targets=6, cameras=cams)
    videos = [simulate.render(ex, c) for c in range(3)]
    truth = np.stack([v.uv_true for v in videos])
    uv0 = np.round(truth[:, 0])
    uv0[2, 4] = np.nan  # camera 2 did not see target 4
    tracks = tracking.track(videos, uv0, chunk=64)
    assert np.all(np.isnan(tracks.uv[2, :, 4]))
    seen = np.ones(tracks.uv.shape[:3], bool)
    seen[2, :, 4] = False
    assert not np.isnan(tracks.uv[seen]).any()
    assert np.sqrt(np.mean(np.sum((tracks.uv[seen] - truth[seen]) ** 2, -1))) < 0.02
    with pytest.raises(vgjax.InputError, match=r"targets \[4\] have no start position"):
        tracking.track(videos, np.where(np.arange(6)[None, :, None] == 4, np.nan, uv0), chunk=64)


def test_render_corners_optical_is_another_image_formation_with_exact_truth():
    """Sharp checker, area-integrated, PSF, photon/read noise, quantised: integer grey levels
    inside the ADC's range, and the corner fit (which assumes an erf X-junction) still finds
    the exact positions to a few hundredths of a pixel."""
    from vgjax.tracking import detect

    rng = np.random.default_rng(1)
    uv = np.stack(np.meshgrid([20.0, 45.0, 70.0], [20.0, 45.0, 70.0]), -1).reshape(-1, 2) + rng.uniform(-0.5, 0.5, (9, 2))
    img = simulate.render_corners_optical((90, 90), uv, angles=0.2, radius_px=7.0, bit_depth=12, seed=2)
    assert img.dtype == np.float64 and np.all(img == np.round(img)) and 0 <= img.min() and img.max() <= 4095
    quiet = simulate.render_corners_optical((90, 90), uv, angles=0.2, radius_px=7.0, electrons_per_dn=1e4,
                                            read_noise_e=0.0, bit_depth=16, seed=2)  # nearly noise-free
    assert len(np.unique(simulate.render_corners_optical((90, 90), uv, bit_depth=8, contrast=40.0,
                                                         background=10.0))) <= 256
    err = np.asarray(detect.refine_corners(quiet, np.round(uv))) - uv
    assert np.sqrt(np.mean(np.sum(err**2, -1))) < 0.02
    err = np.asarray(detect.refine_corners(img, np.round(uv))) - uv
    assert np.sqrt(np.mean(np.sum(err**2, -1))) < 0.05
    with pytest.raises(vgjax.InputError, match="bit_depth"):
        simulate.render_corners_optical((20, 20), uv[:1], bit_depth=4)


def test_calibrated_cameras_carry_a_board_calibrations_error():
    """Camera 0 keeps its true pose; the board RMS comes out as asked; the errors left in
    the intrinsics and the relative pose grow with it."""
    ex = simulate.antenna(duration=0.2)
    errors = []
    for rms in (0.03, 0.3):
        cams, info = simulate.calibrated_cameras(ex.cameras, rms, seed=4)
        assert abs(info["stereo_rms"][0] / rms - 1) < 0.3 and all(abs(r / rms - 1) < 0.3 for r in info["rms"])
        np.testing.assert_allclose(np.asarray(cams[0].R), np.asarray(ex.cameras[0].R), atol=1e-12)
        np.testing.assert_allclose(np.asarray(cams[0].tvec), np.asarray(ex.cameras[0].tvec), atol=1e-9)
        errors.append(float(np.linalg.norm(np.asarray(cams[1].center) - np.asarray(ex.cameras[1].center))))
        assert cams[1].image_size == ex.cameras[1].image_size
    assert errors[0] < errors[1] and errors[0] < 5.0


def test_surface_rays_are_interpolated_from_the_pixel_centres_within_their_tolerance():
    """render_surface solves where the rays meet the deformed plate at the pixel centres and
    interpolates to its 4 x 4 rays per pixel: against the fixed point on every ray, under
    1e-3 texel (2.5e-4 px here; float32 alone rounds to 6e-5 texel) for a plate that bends,
    strains and moves out of plane."""
    K = np.array([[1000.0, 0.0, 80.0], [0.0, 1000.0, 32.0], [0.0, 0.0, 1.0]])
    camera = simulate.look_at(K, center=(100.0, 25.0, 1000.0), target=(100.0, 25.0, 0.0), up=(0.0, -1.0, 0.0),
                              image_size=(160, 64))

    def bend(s, t):
        x = s[:, 0] / 200.0
        return np.stack([0.3 * np.sin(np.pi * x), 0.8 * x**2 * (3 - x) + 0.01 * s[:, 1], 5.0 * np.sin(2 * x)], 1) * t

    video = simulate.render_surface(camera, bend, 2, 1.0, size_mm=(200, 50), feature_mm=2.0)
    (H, W), n = video.shape, video.n
    rays = video._supersample_rays()
    exact = (video._material(rays, 1.0) / video.texel_mm - 0.5).reshape(H * n, W * n, 2)
    moved = np.abs(exact - (rays[0] / video.texel_mm - 0.5).reshape(exact.shape)).max()
    assert moved > 5.0  # texels: the plate moved
    assert np.abs(video._texel_maps(1.0) - exact).max() < 1e-3
