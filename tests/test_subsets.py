"""Target-less tracking (vgjax.tracking.subsets through vgjax.tracking.track): rendered speckle and
stripes with known motion (an image formation unlike the trackers' model), the stereo
path, and the real pyidi clips."""

import functools
from pathlib import Path

import numpy as np
import pytest

import vgjax
from vgjax import io, simulate, tracking
from vgjax.errors import InputError

DATA = Path(__file__).parent / "data" / "pyidi_beam_video"
FS, N_FRAMES, SUBSET = 100.0, 24, (15, 15)
K = np.array([[1000.0, 0.0, 80.0], [0.0, 1000.0, 32.0], [0.0, 0.0, 1.0]])


def _bending(s, t):
    """A plate 200 mm long, clamped at x = 0: in-plane sway and out-of-plane bending, mm."""
    x = s[:, 0] / 200.0
    return np.stack([0.3 * np.sin(2 * np.pi * 3 * t) * x, 0.3 * np.sin(2 * np.pi * 5 * t) * x**2,
                     2.0 * np.sin(2 * np.pi * 5 * t) * x**2], axis=1)


def _camera(dx=0.0):
    return simulate.look_at(K, center=(100.0 + dx, 25.0, 1000.0), target=(100.0, 25.0, 0.0), up=(0.0, -1.0, 0.0),
                            image_size=(160, 64))


@pytest.fixture(scope="module")
def speckle():
    return simulate.render_surface(_camera(), _bending, N_FRAMES, FS, size_mm=(200, 50), feature_mm=2.0, seed=3)


@pytest.fixture(scope="module")
def stripes():
    return simulate.render_surface(_camera(), _bending, N_FRAMES, FS, pattern="stripes", size_mm=(200, 50),
                                   feature_mm=2.5, seed=4)


def test_lk_on_speckle_reaches_its_reported_uncertainty(speckle):
    uv0 = tracking.select_points(speckle[0], subset=SUBSET, grid=12)
    tracks = tracking.track(speckle, uv0, method="lk", subset=SUBSET)
    truth = speckle.true_positions(uv0)
    assert tracks.uv.shape == (1, N_FRAMES, len(uv0), 2) and tracks.std.shape == tracks.uv.shape
    assert not np.isnan(tracks.uv).any() and np.nanmin(tracks.quality) > 0.95
    rms = np.sqrt(np.mean((tracks.uv[0] - truth) ** 2, axis=(0, 1)))
    reported = np.median(tracks.std[0, 1:], axis=(0, 1))  # frame 0 is the reference itself
    assert np.all(rms < 0.02)
    assert np.all((rms / reported > 0.6) & (rms / reported < 1.6))  # the uncertainty is honest


def test_noise_estimate_is_not_fooled_by_fine_speckle():
    """Immerkær's Laplacian read fine speckle as noise (about 2x the true level here, 5.81
    for a true 2.0 in the issue); the estimate takes the image's highest frequencies too,
    where the lens leaves only noise."""
    for feature_mm, kw in ((1.0, {}), (2.0, dict(contrast=200.0, background=50.0, electrons_per_dn=50.0,
                                                 read_noise_e=10.0))):
        video = simulate.render_surface(_camera(), _bending, 1, FS, size_mm=(200, 50), feature_mm=feature_mm, seed=3,
                                        supersample=2, **kw)
        true = np.sqrt(np.mean(video.noise_variance(0)))
        assert abs(tracking.image_noise_std(video[0]) / true - 1) < 0.12, feature_mm


def test_predicted_precision_is_the_trackers(speckle, stripes):
    """select_points predicts the std the tracker then reports (one formula, the tracker's
    gradients): it was 2-4x pessimistic, and max_std_px rejected good points; a perfectly
    flat (saturated) subset has no precision, not a perfect one."""
    for video, direction in ((speckle, None), (stripes, "gradient")):
        uv0, predicted = tracking.select_points(video[0], subset=SUBSET, grid=24, direction=direction, return_std=True)
        tracks = tracking.track(video, uv0, method="lk", subset=SUBSET, direction=direction, stop=6)
        with np.errstate(invalid="ignore"):  # inf / inf across the 1-D direction
            ratio = np.median(tracks.std[0, 1:], axis=0) / predicted
        measured = np.isfinite(ratio)
        assert np.all(measured == np.isfinite(predicted)) and np.all((ratio[measured] > 0.7) & (ratio[measured] < 1.4))
    frame = np.asarray(speckle[0], dtype=float)
    frame[:, :70] = 4095.0  # saturated: perfectly flat
    uv0, predicted = tracking.select_points(frame, subset=SUBSET, grid=12, return_std=True)
    assert np.all(uv0[:, 0] > 70 - SUBSET[1] // 2) and np.all(np.isfinite(predicted))


def test_affine_warp_and_bicubic_interpolation_also_track(speckle):
    uv0 = tracking.select_points(speckle[0], subset=SUBSET, grid=24)
    truth = speckle.true_positions(uv0)
    for kw in ({"warp": "affine"}, {"interpolation": "bicubic"}):
        tracks = tracking.track(speckle, uv0, method="lk", subset=SUBSET, **kw)
        assert np.sqrt(np.mean((tracks.uv[0] - truth) ** 2)) < 0.03, kw


def test_select_points_keeps_subsets_away_from_the_frame_edges(showcase):
    """No subset comes within EDGE_MARGIN_PX of the frame's edges (nearer, content from
    beyond the edge moves in and the std no longer holds: benchmarks/lk_std_coverage.py);
    the grid keeps its place (the rows a 1-px margin put it on, less the outer ones), and
    an roi whose grid has no point inside the margin is a clear error."""
    from vgjax.tracking import subsets

    frame = showcase[0]
    H, W = frame.shape
    pts = tracking.select_points(frame, subset=(9, 9), direction="gradient")
    e = subsets.EDGE_MARGIN_PX
    assert e == 4 and pts[:, 1].min() - 4 >= e and H - 1 - (pts[:, 1].max() + 4) >= e
    assert pts[:, 0].min() - 4 >= e and W - 1 - (pts[:, 0].max() + 4) >= e
    assert set(np.unique(pts[:, 1])) == set(range(10, 31, 5))  # the 5-px grid from row 5, as before, less 5 and 35
    corners = tracking.select_points(frame, subset=(9, 9), method="shi-tomasi", grid=5, max_std_px=1.0)
    assert len(corners) and corners[:, 1].min() - 4 >= e and H - 1 - (corners[:, 1].max() + 4) >= e
    assert corners[:, 0].min() - 4 >= e and W - 1 - (corners[:, 0].max() + 4) >= e
    with pytest.raises(InputError, match="EDGE_MARGIN_PX"):
        tracking.select_points(frame, subset=(11, 11), direction="gradient", grid=40, roi=(20, 8, 600, 28))


def test_stripes_need_the_1d_mode(stripes):
    with pytest.raises(InputError, match="direction='gradient'"):
        tracking.select_points(stripes[0], subset=SUBSET, max_std_px=0.05)  # no 2-D precision on stripes
    uv0 = tracking.select_points(stripes[0], subset=SUBSET, grid=12, direction="gradient")
    truth = stripes.true_positions(uv0)
    for method in ("lk", "sof"):
        tracks = tracking.track(stripes, uv0, method=method, subset=SUBSET, direction="gradient")
        along = np.abs(tracks.uv[0, ..., 1] - truth[..., 1])  # stripes along x: the gradient is vertical
        assert np.sqrt(np.mean(along**2)) < (0.02 if method == "lk" else 0.06), method
        # only along each subset's gradient (here within a degree of vertical): no drift along the stripes
        assert np.max(np.abs(tracks.uv[0, ..., 0] - uv0[:, 0])) < 2e-3


def test_1d_std_is_honest_at_edges(stripes):
    """ZNSSD estimates a subset's mean and gain with its translation: the information about
    the translation is that of its residual's Jacobian, the gradients less their mean and
    their part along the template, less than the gradients' own where they have a mean (an
    edge in the subset). On the rendered stripes with 9 x 9 subsets, those whose Jacobian
    keeps under half the gradients' squared norm reported a std 7 times below their scatter
    about the truth (the gradients' Hessian); now as close to it as the others'."""
    from vgjax.tracking import subsets

    size = (9, 9)
    # the rendered stripes' single edges lie in the grid's first row, 1 px from the frame's edge:
    # kept here (the std's formula is under test, not select_points' margin)
    uv0 = tracking.select_points(stripes[0], subset=size, grid=4, direction="gradient", max_std_px=1.0,
                                 edge_margin_px=1)
    tracks = tracking.track(stripes, uv0, method="lk", subset=size, direction="gradient")
    n = tracks.directions[0]
    err = np.einsum("tpk,pk->tp", tracks.uv[0] - stripes.true_positions(uv0), n)[1:]
    ratio = np.std(err, axis=0) / np.median(tracks.std[0, 1:, :, 0], axis=0)  # scatter / reported
    setup = subsets.SubsetSetup(np.asarray(stripes[0], dtype=float), uv0, size, "gradient", 0, "bspline")
    g = np.einsum("pnk,pk->pn", setup.grad, n)  # along the gradient direction
    t = setup.templ - setup.templ.mean(axis=1, keepdims=True)
    jac = g - g.mean(axis=1, keepdims=True)
    jac -= t * (np.sum(t * jac, axis=1) / np.sum(t * t, axis=1))[:, None]
    share = np.sum(jac**2, axis=1) / np.sum(g**2, axis=1)
    kept, edge = np.isfinite(ratio), share < 0.5
    assert kept.mean() > 0.9 and (edge & kept).sum() >= 10
    for group in (edge & kept, ~edge & kept):
        assert 0.6 < np.median(ratio[group]) < 1.4


def test_1d_mode_marks_the_across_component_unmeasured(stripes):
    """The 1-D mode measures along the gradient only: the std across is inf (it was a
    finite ~5e-6 px, read downstream as a measurement of zero motion), along it is finite,
    and the reference frame is no more certain than the others (its residual is 0)."""
    uv0 = tracking.select_points(stripes[0], subset=SUBSET, grid=24, direction="gradient")
    for method in ("lk", "sof"):
        tracks = tracking.track(stripes, uv0, method=method, subset=SUBSET, direction="gradient", stop=8)
        along, across = tracks.std[0, ..., 0], tracks.std[0, ..., 1]
        assert np.all(np.isposinf(across)), method
        assert np.all(np.isfinite(along) & (along > 0)), method
        assert np.all(along[0] >= 0.5 * np.median(along[1:], axis=0)), method


def _diagonal_stripes(seed):
    """Frames of stripes running down to the right (gradient at -45°, the sign convention's
    boundary), moving slightly, with white noise."""
    rng = np.random.default_rng(seed)
    v, u = np.mgrid[0:48, 0:64].astype(float)
    frames = [100 + 60 * np.sin(2 * np.pi * ((u - 0.2 * k) - v) / 9.0) + rng.normal(0, 1.0, u.shape) for k in range(3)]
    return io.ArrayVideo(np.stack(frames), FS)


def test_1d_direction_signs_can_be_kept_across_recordings():
    """Near -45° the gradient's sign convention flips with the noise: track warns, and an
    earlier recording's directions, given back, keep every sign."""
    uv0 = np.stack(np.meshgrid(np.arange(12.0, 53.0, 8.0), np.arange(12.0, 37.0, 8.0)), -1).reshape(-1, 2)
    with pytest.warns(UserWarning, match="sign convention"):
        first = tracking.track(_diagonal_stripes(1), uv0, method="lk", subset=SUBSET, direction="gradient")
    again = tracking.track(_diagonal_stripes(2), uv0, method="lk", subset=SUBSET, direction=first.directions)
    np.testing.assert_allclose(again.directions, first.directions, atol=1e-12)
    y1, y2 = first.channels()[0], again.channels()[0]
    assert np.all(np.sign(y1[-1]) == np.sign(y2[-1]))  # the same motion reads with the same sign
    with pytest.raises(InputError, match="per point"):
        tracking.track(_diagonal_stripes(2), uv0, method="lk", subset=SUBSET, direction=first.directions[:, :3])


def test_sof_rereferences_large_motion():
    """Motion of several px: the one-step flow re-references and still follows."""
    def sway(s, t):
        return np.stack([np.zeros(len(s)), 6.0 * np.sin(2 * np.pi * 2 * t) * np.ones(len(s)), np.zeros(len(s))], 1)

    video = simulate.render_surface(_camera(), sway, 30, FS, pattern="stripes", size_mm=(200, 50), feature_mm=4.0,
                                    seed=5)
    uv0 = tracking.select_points(video[0], subset=SUBSET, grid=20, direction="gradient", roi=(20, 12, 120, 40))
    truth = video.true_positions(uv0)
    tracks = tracking.track(video, uv0, method="sof", subset=SUBSET, rereference_px=0.5)
    assert np.ptp(truth[..., 1]) > 8
    assert np.sqrt(np.nanmean((tracks.uv[0, ..., 1] - truth[..., 1]) ** 2)) < 0.3


def test_affine_start_off_the_pixel_grid_follows_the_strain():
    """A point a fraction of a pixel off its subset's centre moves with the subset's affine
    warp, not only with its centre (under a 4 % strain the unwarped offset cost up to 0.03 px)."""
    def strain(s, t):
        e = 0.04 * min(t * FS, 1.0)  # 4 % from frame 1 on
        return np.stack([e * (s[:, 0] - 100.0), e * (s[:, 1] - 25.0), np.zeros(len(s))], axis=1)

    video = simulate.render_surface(_camera(), strain, 2, FS, size_mm=(200, 50), feature_mm=2.0, seed=8)
    grid = tracking.select_points(video[0], subset=SUBSET, grid=14, roi=(20, 12, 120, 40))
    uv0 = grid + np.array([0.45, -0.45])  # off the pixel grid
    tracks = tracking.track(video, uv0, method="lk", subset=SUBSET, warp="affine")
    bias = np.mean(tracks.uv[0, 1] - video.true_positions(uv0)[1], axis=0)
    assert np.all(np.abs(bias) < 0.006), bias  # (0.018, -0.018) before


def test_sof_gain_and_large_motion():
    """The simplified flow's gradient is the B-spline's exact derivative: central
    differences overstated small displacements (by 27 % here against Lucas–Kanade on the
    same frames; the renderer's own staircase of ±0.015 px at 4x supersampling makes both
    read 13 % high at 0.1 px). Its reference follows larger motion by shifting the first
    reference (no error accumulates): 1.5 px is tracked to 0.015 px with the default
    rereference_px (before: 43 % of the observations lost, 0.07 px on the rest)."""
    def sway(amplitude, hz):
        def f(s, t):
            return np.stack([np.zeros(len(s)), amplitude * np.sin(2 * np.pi * hz * t) * np.ones(len(s)),
                             np.zeros(len(s))], 1)
        return f

    small = simulate.render_surface(_camera(), sway(0.1, 7.0), 16, FS, pattern="stripes", size_mm=(200, 50),
                                    feature_mm=2.5, seed=5)
    uv0 = tracking.select_points(small[0], subset=SUBSET, grid=20, direction="gradient", roi=(20, 12, 120, 40))
    lk, sof = (tracking.track(small, uv0, method=m, subset=SUBSET, direction="gradient").uv[0, ..., 1] - uv0[:, 1]
               for m in ("lk", "sof"))
    assert abs(np.sum(sof * lk) / np.sum(lk**2) - 1) < 0.02
    large = simulate.render_surface(_camera(), sway(1.5, 2.5), 24, FS, pattern="stripes", size_mm=(200, 50),
                                    feature_mm=2.5, seed=5)
    truth = large.true_positions(uv0)[..., 1] - uv0[:, 1]
    d = tracking.track(large, uv0, method="sof", subset=SUBSET).uv[0, ..., 1] - uv0[:, 1]
    assert np.isfinite(d).all() and np.sqrt(np.mean((d - truth) ** 2)) < 0.025


def test_coarse_search_recovers_a_jump():
    """A sudden 4 px jump: Gauss-Newton alone loses it, the coarse ZNCC search finds it."""
    def jump(s, t):
        return np.stack([np.where(t >= 0.1, 4.0, 0.0) * np.ones(len(s)), np.zeros(len(s)), np.zeros(len(s))], 1)

    video = simulate.render_surface(_camera(), jump, 16, FS, size_mm=(200, 50), feature_mm=2.0, seed=6)
    uv0 = tracking.select_points(video[0], subset=SUBSET, grid=30, roi=(20, 12, 120, 40))
    truth = video.true_positions(uv0)
    tracks = tracking.track(video, uv0, method="lk", subset=SUBSET, search_px=6)
    assert not np.isnan(tracks.uv).any()
    assert np.max(np.abs(tracks.uv[0] - truth)) < 0.05


def test_stereo_subsets_match_track_and_triangulate():
    cameras = [_camera(-150.0), _camera(150.0)]
    videos = [simulate.render_surface(c, _bending, 8, FS, size_mm=(200, 50), feature_mm=2.0, seed=3) for c in cameras]
    pts = tracking.select_points(videos[0][0], subset=SUBSET, grid=12)
    uv0 = tracking.match_subsets(cameras, [v[0] for v in videos], pts, subset=(21, 21))
    seen = np.isfinite(uv0[1, :, 0])
    assert seen.mean() > 0.5
    material = videos[0]._material(videos[0]._rays_of(pts[seen]), 0.0, iterations=12)
    tracks = tracking.track(videos, uv0[:, seen], method="lk", subset=SUBSET)
    truth = np.stack([v.true_positions(u) for v, u in zip(videos, uv0[:, seen])])
    assert np.sqrt(np.nanmean((tracks.uv - truth) ** 2)) < 0.02
    X = np.asarray(vgjax.triangulate(cameras, tracks.uv))  # (T, P, 3)
    u = np.stack([_bending(material, k / FS) for k in range(8)])
    X_true = np.concatenate([material[None] + u[..., :2], u[..., 2:]], axis=-1)
    assert np.sqrt(np.mean((X - X_true) ** 2)) < 0.1  # mm, at 1 m with a 300 mm baseline


def _still(s, t):
    return np.zeros((len(s), 3))


def _stripes_pair(cameras):
    """One frame per camera of the still striped plate (a coarse render: only the match is tested)."""
    return [simulate.render_surface(c, _still, 1, FS, pattern="stripes", size_mm=(200, 50), feature_mm=2.5, seed=4,
                                    supersample=2)[0] for c in cameras]


def _true_match(cameras, pts):
    """Camera 1's pixels of the still plate's material points seen at ``pts`` in camera 0."""
    origin = np.asarray(-cameras[0].R.T @ cameras[0].tvec)
    x, y = (np.asarray(a) for a in cameras[0].pixels_to_normalized(pts[:, 0], pts[:, 1]))
    rays = np.stack([x, y, np.ones_like(x)], axis=1) @ np.asarray(cameras[0].R)
    X = origin + (-origin[2] / rays[:, 2:3]) * rays  # on the plate z = 0
    return np.asarray(cameras[1].project(X))


def test_stereo_matching_on_stripes_is_unique_or_nan():
    """Stripes along the epipolar lines (a horizontal baseline): every depth looks alike,
    so no point has a unique match; across them (a vertical baseline) the stripes repeat
    along the curve: ambiguous, until a depth range leaves one stripe period."""
    cameras = [_camera(-150.0), _camera(150.0)]
    frames = _stripes_pair(cameras)
    pts = tracking.select_points(frames[0], subset=SUBSET, grid=12, direction="gradient")
    with pytest.warns(UserWarning, match="ambiguous"):
        uv0 = tracking.match_subsets(cameras, frames, pts, subset=(21, 21))
    err = np.linalg.norm(uv0[1] - _true_match(cameras, pts), axis=1)
    assert np.all(err[np.isfinite(err)] < 0.5)  # no confident wrong match (before: 14 of 21 were 24-128 px off)
    vertical = [simulate.look_at(K, center=(100.0, 25.0 + dy, 1000.0), target=(100.0, 25.0, 0.0), up=(0.0, -1.0, 0.0),
                                 image_size=(160, 64)) for dy in (-30.0, 30.0)]
    frames = _stripes_pair(vertical)
    pts = tracking.select_points(frames[0], subset=SUBSET, grid=12, direction="gradient", roi=(30, 12, 100, 40))
    with pytest.warns(UserWarning, match="ambiguous"):
        uv0, reasons = tracking.match_subsets(vertical, frames, pts, subset=(21, 21), return_reasons=True)
    assert np.all(np.isnan(uv0[1]) == (reasons[1] != "")[:, None]) and "ambiguous" in set(reasons[1])
    err = np.linalg.norm(uv0[1] - _true_match(vertical, pts), axis=1)
    assert np.all(err[np.isfinite(err)] < 0.5)
    uv0 = tracking.match_subsets(vertical, frames, pts, subset=(21, 21), depth_range_mm=(995.0, 1005.0))
    err = uv0[1] - _true_match(vertical, pts)
    ok = np.isfinite(err[:, 1])
    # across the stripes (v) the match is sharp; along them (u) only the epipolar curve holds it
    # (the affine refinement may slide along the stripes by a fraction of a pixel)
    assert ok.mean() > 0.8 and np.all(np.abs(err[ok, 1]) < 0.1) and np.all(np.abs(err[ok, 0]) < 0.25)


@pytest.fixture(scope="module")
def showcase():
    return io.open_video(DATA / "data_showcase.cih")


def test_real_striped_beam_lk_and_sof_agree(showcase):
    """The pyidi showcase clip (real, 640x40 px, 75 frames): the 1-D LK and the SOF give the
    same vertical displacements, point by point."""
    uv0 = tracking.select_points(showcase[0], subset=(11, 11), direction="gradient", grid=40, roi=(20, 9, 600, 27))
    lk = tracking.track(showcase, uv0, method="lk", subset=(11, 11), direction="gradient")
    sof = tracking.track(showcase, uv0, method="sof", subset=(11, 11))
    d_lk, d_sof = (t.uv[0, :, :, 1] - t.uv[0, :1, :, 1] for t in (lk, sof))
    ok = ~np.isnan(d_lk).any(0) & ~np.isnan(d_sof).any(0)
    assert ok.mean() > 0.9
    r = [np.corrcoef(a, b)[0, 1] for a, b in zip(d_lk[:, ok].T, d_sof[:, ok].T)]
    assert np.median(r) > 0.95
    assert 0.1 < np.nanmax(np.abs(d_lk)) < 2.0  # sub-pixel vibration, as pyidi shows


def _float32_and_float64_tracks(showcase, monkeypatch, direction):
    """Lucas–Kanade on the real clip with its image arithmetic in float32 (the default) and in float64."""
    import jax.numpy as jnp

    from vgjax.tracking import subsets

    assert subsets.LK_IMAGE_DTYPE == jnp.float32
    uv0 = tracking.select_points(showcase[0], subset=(9, 9), direction="gradient", grid=4, roi=(20, 8, 600, 28))
    runs = []
    for dtype in (jnp.float32, jnp.float64):
        monkeypatch.setattr(subsets, "LK_IMAGE_DTYPE", dtype)
        runs.append(tracking.track(showcase, uv0, method="lk", subset=(9, 9), direction=direction, stop=40))
    single, double = runs
    assert 0 < np.nanmax(np.abs(single.uv - double.uv))  # float32 did run
    lost_single, lost_double = np.isnan(single.uv[..., 0]), np.isnan(double.uv[..., 0])
    if direction is None:
        # the same observations lost, but for 2-D subsets on the stripes that measure nothing
        # along them (std inf where kept; one of 42 000 observations here): they stop on
        # steps along the stripes, where float32 and float64 differ
        kept_std = np.max(np.where(lost_single[..., None], double.std, single.std), axis=-1)
        assert np.all(kept_std[lost_single != lost_double] > 0.1)
        assert np.mean(lost_single != lost_double) < 1e-4
    else:
        np.testing.assert_array_equal(lost_single, lost_double)  # the same observations lost
    both = ~lost_single & ~lost_double
    np.testing.assert_array_equal(np.isinf(single.std[both]), np.isinf(double.std[both]))  # singular stays singular
    assert np.isfinite(double.uv).mean() > 0.5
    return single, double


def test_lk_in_float32_images_stays_within_1e3_px_of_float64(showcase, monkeypatch):
    """Lucas–Kanade's image arithmetic in float32 (its default) against float64 on the real
    clip in the 1-D mode: the same observations lost and the same singular subsets (std
    inf), displacements within 1e-3 px (issue 28's bound), standard errors within 1e-3
    relative (along the gradient; across: inf). The 2-D mode: the next test."""
    single, double = _float32_and_float64_tracks(showcase, monkeypatch, "gradient")
    np.testing.assert_allclose(single.std[..., 0], double.std[..., 0], rtol=1e-3)
    np.testing.assert_allclose(single.uv, double.uv, rtol=0, atol=1e-3)


@pytest.mark.slow
def test_lk_2d_in_float32_images_stays_within_its_stopping_tolerance_of_float64(showcase, monkeypatch):
    """The same in 2-D: displacements within the solver's own stopping tolerance, standard
    errors within 1e-2 relative below 0.5 px."""
    from vgjax.tracking import subsets

    single, double = _float32_and_float64_tracks(showcase, monkeypatch, None)
    # a near-singular 2-D subset on the stripes reports 7-130 px along them: no measurement
    kept = np.isfinite(single.uv[..., 0]) & np.isfinite(double.uv[..., 0])
    # (a few at 0.6-0.7 px move by up to 4 %: the noise floor taken off a near-singular Hessian)
    measured = kept & (np.max(double.std, axis=-1) < 0.5)
    np.testing.assert_allclose(single.std[measured], double.std[measured], rtol=1e-2)
    # each run stops once its step is below max(TOL_PX, a quarter of the subset's std)
    # (subsets._converged): the two agree to twice that, which for a 2-D subset on the
    # stripes (0.2-0.5 px along them, or inf) is more than 1e-3 px
    both = np.isfinite(single.uv) & np.isfinite(double.uv)
    d = np.abs(single.uv - double.uv)[both]
    std = np.broadcast_to(np.max(double.std, axis=-1, keepdims=True), double.uv.shape)[both]
    assert np.all(d <= 2 * np.maximum(subsets.TOL_PX, 0.25 * std))
    assert np.mean(d <= 1e-3) > 0.999


def test_second_pass_in_rounds_gives_each_observation_one_long_pass(showcase, monkeypatch):
    """The observations the first pass loses go on in rounds, each round with those still
    running only: every one gets the iterations of a single call with ``max_iterations``;
    both end within the solver's tolerance of the converged displacement (each round
    predicts its steps afresh, :func:`vgjax.tracking.subsets._next_step_size`). 1-D
    translation on the real clip, from a first pass of one iteration, so that some need more
    than a round."""
    import jax.numpy as jnp

    from vgjax.tracking import subsets

    frames = np.asarray(showcase[:16], dtype=np.float64)
    size, kw = (9, 9), dict(size=(9, 9), warp="translation", interpolation="bspline")
    pad = subsets.frame_pad(size, 2)
    uv0 = tracking.select_points(frames[0], subset=size, direction="gradient", roi=(20, 8, 300, 28))
    setup = subsets.SubsetSetup(frames[0], uv0, size, "gradient", pad, "bspline")
    arrays = (jnp.asarray(subsets.padded_coefficients(frames, "bspline", pad)),
              jnp.asarray(setup.corners, dtype=jnp.int32), jnp.asarray(setup.templ), jnp.asarray(setup.grad),
              jnp.asarray(setup.directions), jnp.asarray(setup.offset))
    state = (jnp.zeros((len(uv0), 2)), jnp.zeros((len(uv0), 2)))
    out, _ = subsets._lk_chunk(*arrays, state, 0.5, subsets.TOL_PX, search=0, max_iterations=1, **kw)
    d, zncc, std, good, _ = (np.array(x) for x in out)
    t_lost, p_lost = np.nonzero(~good & (zncc >= 0.5))
    assert t_lost.size > 20
    results = [x.copy() for x in (d, zncc, std, good)]
    running = subsets._refit_observations(arrays, t_lost, p_lost, d[t_lost, p_lost], results, 0.5, 0, 1, kw)
    assert 0 < running.sum() < running.size  # a second round is needed by some, not all
    subsets._refit_observations(arrays, t_lost[running], p_lost[running], results[0][t_lost[running], p_lost[running]],
                                results, 0.5, 0, 19, kw)
    once = [x.copy() for x in (d, zncc, std, good)]
    subsets._refit_observations(arrays, t_lost, p_lost, d[t_lost, p_lost], once, 0.5, 0, 20, kw)
    converged, tol = [x.copy() for x in (d, zncc, std, good)], subsets.TOL_PX
    monkeypatch.setattr(subsets, "TOL_PX", 1e-8)
    subsets._refit_observations(arrays, t_lost, p_lost, d[t_lost, p_lost], converged, 0.5, 0, 40, kw)
    np.testing.assert_array_equal(results[3], once[3])
    refit = np.zeros_like(good)
    refit[t_lost, p_lost] = True
    kept = once[3] & refit
    assert kept[t_lost, p_lost].mean() > 0.9
    for run in (results, once):
        np.testing.assert_allclose(run[0][kept], converged[0][kept], rtol=0, atol=tol)
        np.testing.assert_allclose(run[2][kept][:, 0], converged[2][kept][:, 0], rtol=1e-2)


def _first_pass_inputs(frames, uv0, size, pad):
    """subsets._lk_chunk's point arrays for 1-D points ``uv0`` on ``frames`` (float32 images,
    as track makes them) and a state at rest."""
    import jax.numpy as jnp

    from vgjax.tracking import subsets

    setup = subsets.SubsetSetup(frames[0], uv0, size, "gradient", pad, "bspline")
    image = subsets.LK_IMAGE_DTYPE
    arrays = (jnp.asarray(subsets.padded_coefficients(frames, "bspline", pad, image)),
              jnp.asarray(setup.corners, dtype=jnp.int32), jnp.asarray(setup.templ, image),
              jnp.asarray(setup.grad, image), jnp.asarray(setup.directions, image), jnp.asarray(setup.offset))
    return arrays, (jnp.zeros((len(uv0), 2)), jnp.zeros((len(uv0), 2)))


def _first_pass(arrays, state, size, tol, max_iterations, one_d):
    """subsets._lk_chunk's per-frame outputs ``(d, zncc, std, good, start)`` as NumPy arrays."""
    from vgjax.tracking import subsets

    out, _ = subsets._lk_chunk(*arrays, state, 0.5, tol, size=size, warp="translation", interpolation="bspline",
                               search=0, max_iterations=max_iterations, one_d=one_d)
    return [np.asarray(x) for x in out]


def test_rank_one_step_of_the_1d_mode_equals_its_2d_form(showcase):
    """In the 1-D mode the Gauss-Newton step H^-1 sd^T e is n (g_n . e) / |g_n|^2: the first
    pass with the rank-one step (one_d=True, what track runs) converged far below its
    tolerance gives the 2-D form's displacements, correlations and std (its correlation and
    residual come from its last step's start, less the step's linear reduction; the 2-D
    form's are taken at d)."""
    from vgjax.tracking import subsets

    frames = np.asarray(showcase[:12], dtype=np.float64)
    size, pad = (9, 9), subsets.frame_pad((9, 9), 2)
    uv0 = tracking.select_points(frames[0], subset=size, direction="gradient", roi=(20, 8, 300, 28))
    arrays, state = _first_pass_inputs(frames, uv0, size, pad)
    (d1, z1, s1, g1, _), (d2, z2, s2, g2, _) = (_first_pass(arrays, state, size, 1e-5, 20, one_d)
                                                for one_d in (True, False))
    np.testing.assert_array_equal(g1, g2)
    assert g1.mean() > 0.9
    np.testing.assert_allclose(d1[g1], d2[g1], rtol=0, atol=1e-5)
    np.testing.assert_allclose(z1[g1], z2[g1], rtol=0, atol=1e-5)
    # (the reference frame's std is the rounding of a zero residual, about 1e-7 px: left out)
    noisy = g1 & (s2[..., 0] > 1e-5)
    assert noisy.mean() > 0.8
    np.testing.assert_allclose(s1[noisy][:, 0], s2[noisy][:, 0], rtol=1e-3)


@pytest.mark.parametrize("one_d", [True, False])
def test_first_pass_ends_within_its_tolerance_of_the_converged_displacement(showcase, one_d):
    """The solvers stop once the next step, predicted from the last two, is below TOL_PX
    (subsets._next_step_size): on the real clip in 1-D points (the rank-one step, and its 2-D
    form) every kept displacement of the first pass (TOL_PX, its 5 iterations, float32
    images as track makes them) is within TOL_PX of the same solve converged to 1e-7 px, its
    std within 2 % and its ``1 - zncc`` (the residual's share) within 4 % (1.4 % and 2.8 % at
    most, seen: the 1-D mode's come from its last step's start, less the step's linear
    reduction; the std's own sampling error is about 8 %)."""
    from vgjax.tracking import subsets

    frames = np.asarray(showcase[:12], dtype=np.float64)
    size, pad = (9, 9), subsets.frame_pad((9, 9), 2)
    uv0 = tracking.select_points(frames[0], subset=size, direction="gradient", roi=(20, 8, 300, 28))
    arrays, state = _first_pass_inputs(frames, uv0, size, pad)
    d, zncc, std, good, _ = _first_pass(arrays, state, size, subsets.TOL_PX, subsets._FIRST_PASS_ITERATIONS, one_d)
    d_c, zncc_c, std_c, good_c, _ = _first_pass(arrays, state, size, 1e-7, 40, one_d)
    both = good & good_c
    assert both.mean() > 0.9 and good.mean() > 0.9
    np.testing.assert_allclose(d[both], d_c[both], rtol=0, atol=subsets.TOL_PX)
    noisy = both & (std_c[..., 0] > 1e-5)
    np.testing.assert_allclose(1 - zncc[noisy], 1 - zncc_c[noisy], rtol=4e-2)
    np.testing.assert_allclose(std[noisy][:, 0], std_c[noisy][:, 0], rtol=2e-2)


def test_frames_stacked_in_one_image_give_the_frame_by_frame_first_pass():
    """The first pass taking K frames at a time (stacked in one image, every frame of a block
    started from the last good displacement before it: what track does for few points)
    converges to the frame-by-frame displacements, correlations and std on the real Phantom
    clip (its motion is slow: the blocks are kept), here K = 4; track's K is 8 up to 128
    points, halving as they double, 1 from 513 on."""

    from vgjax.tracking import subsets

    assert ([subsets.frames_per_step(p) for p in (1, 128, 129, 256, 257, 512, 513, 2000)]
            == [8, 8, 4, 4, 2, 2, 1, 1])
    with pytest.warns(UserWarning, match="time stamps"):  # the clip's last stamp is corrupt
        frames = np.asarray(io.open_video(DATA / "data_small_cine.cine")[:16], dtype=np.float64)
    size, pad = (9, 9), subsets.frame_pad((9, 9), 2)
    uv0 = tracking.select_points(frames[0], subset=size, direction="gradient", max_points=40)
    arrays, state = _first_pass_inputs(frames, uv0, size, pad)
    runs = [subsets._lk_chunk(*arrays, state, 0.5, subsets.TOL_PX, size=size, warp="translation",
                              interpolation="bspline", search=0, max_iterations=20, one_d=True, frames_per_step=k)
            for k in (1, 4)]
    (d1, z1, s1, g1, _), (d4, z4, s4, g4, start4) = ([np.asarray(x) for x in run[0]] for run in runs)
    np.testing.assert_array_equal(g1, g4)
    assert g1.mean() > 0.9
    np.testing.assert_allclose(d4[g1], d1[g1], rtol=0, atol=subsets.TOL_PX)
    np.testing.assert_allclose(z4[g1], z1[g1], rtol=0, atol=1e-5)
    # (frame 0 is the template's own: a std of rounding, floored later by track)
    np.testing.assert_allclose(s4[1:][g1[1:]][:, 0], s1[1:][g1[1:]][:, 0], rtol=1e-2)
    # each block's starts: the last good displacement of the block before, or (where a subset
    # matched far from its start) the frame-by-frame starts of a block solved again
    kept = 0
    for b in range(4, len(d4), 4):
        last = np.array([d4[np.nonzero(g4[:b, p])[0][-1], p] if g4[:b, p].any() else start4[b - 1, p]
                         for p in range(d4.shape[1])])
        here = np.allclose(start4[b:b + 4], last[None], rtol=0, atol=1e-12)
        frame_by_frame = np.stack([2 * d4[t - 1] - d4[t - 2] for t in range(b, b + 4)])
        assert here or np.allclose(start4[b:b + 4], frame_by_frame, rtol=0, atol=1e-12)
        kept += here
    assert kept >= 2
    for (last1, last4) in zip(runs[0][1], runs[1][1]):  # the state handed to the next chunk
        np.testing.assert_allclose(np.asarray(last4), np.asarray(last1), rtol=0, atol=2 * subsets.TOL_PX)


def _phantom_blanked(n_frames, blanked):
    """The first pass's inputs (:func:`_first_pass_inputs`) for 40 1-D points on the real
    Phantom clip's first ``n_frames`` frames, with point 0's subset (and its neighbours')
    made flat in the frames ``blanked`` (a slice): no match there. Returns ``(size, arrays,
    state)``."""
    from vgjax.tracking import subsets

    with pytest.warns(UserWarning, match="time stamps"):  # the clip's last stamp is corrupt
        frames = np.asarray(io.open_video(DATA / "data_small_cine.cine")[:n_frames], dtype=np.float64)
    size = (9, 9)
    uv0 = tracking.select_points(frames[0], subset=size, direction="gradient", max_points=40)
    u, v = np.round(uv0[0]).astype(int)
    frames[blanked, v - 6:v + 7, u - 6:u + 7] = frames[0].mean()
    return (size, *_first_pass_inputs(frames, uv0, size, subsets.frame_pad(size, 2)))


def test_a_block_starts_each_point_from_its_last_good_displacement():
    """Points lost in the last two frames of a block of 4 (their subsets blanked there: no
    match) start the next block from their displacement in the last frame they matched;
    the others from the block's last frame; every frame of the next block from there (the
    clip's motion is slow: the block is kept)."""
    from vgjax.tracking import subsets

    size, arrays, state = _phantom_blanked(8, slice(2, 4))
    out, _ = subsets._lk_chunk(*arrays, state, 0.5, subsets.TOL_PX, size=size, warp="translation",
                               interpolation="bspline", search=0, max_iterations=20, one_d=True, frames_per_step=4)
    d, zncc, _, good, start = (np.asarray(x) for x in out)
    lost = good[:2].all(axis=0) & ~good[2:4].any(axis=0)
    assert lost[0] and good[:4].all(axis=0).sum() > 20
    np.testing.assert_array_equal(start[4, lost], d[1, lost])
    np.testing.assert_array_equal(start[4, good[3]], d[3, good[3]])
    np.testing.assert_array_equal(start[4:], np.broadcast_to(start[4], start[4:].shape))


def test_the_first_pass_gives_up_a_subset_that_does_not_match():
    """Subsets blanked in a frame (no match) stop after the first steps in the first pass
    (``give_up``: not running, unmatched) where without the rule they run out their
    iterations; the matching subsets end where they would without it."""
    import jax

    from vgjax.tracking import subsets

    size, (coeffs, corners, templ, grad, directions, offsets), _ = _phantom_blanked(2, slice(1, 2))
    runs = {}
    for give_up in (False, True):
        point = functools.partial(subsets._lk_point, size=size, warp="translation", interpolation="bspline",
                                  search=0, max_iterations=5, tol=subsets.TOL_PX, min_correlation=0.8, one_d=True,
                                  give_up=give_up)
        runs[give_up] = [np.asarray(x) for x in jax.vmap(point, in_axes=(None, 0, 0, 0, 0, 0, 0))(
            coeffs[1], corners.astype(coeffs.dtype), templ, grad, directions, offsets, np.zeros((len(corners), 2)))]
    (d0, z0, _, g0, run0), (d1, z1, _, g1, run1) = runs[False], runs[True]
    lost = z0 < 0.8
    stuck = lost & run0  # without the rule: unmatched, and still iterating after 5 steps
    assert stuck.any() and (~lost).sum() > 20
    assert not run1[stuck].any() and (z1[lost] < 0.8).all() and not g1[lost].any()
    np.testing.assert_array_equal(g1[~lost], g0[~lost])
    np.testing.assert_array_equal(d1[~lost], d0[~lost])


def test_only_the_1d_mode_takes_frames_several_at_a_time(showcase, monkeypatch):
    """A few points in the 2-D mode go frame by frame (on stripes a 2-D solve drifts along
    them, and a block's frames would drift from its start); in the 1-D mode they take several frames
    at a time, to the same displacements within the solver's tolerance."""
    from vgjax.tracking import subsets

    video = io.ArrayVideo(np.asarray(showcase[:24]), showcase.fs)
    uv0 = tracking.select_points(video[0], subset=(9, 9), direction="gradient", max_points=30)
    runs = {}
    for k in (None, 1):
        if k is not None:
            monkeypatch.setattr(subsets, "frames_per_step", lambda n: 1)
        runs[k] = [tracking.track(video, uv0, method="lk", direction=d, subset=(9, 9)).uv for d in (None, "gradient")]
    np.testing.assert_array_equal(runs[None][0], runs[1][0])  # 2-D: the same program
    ok = np.isfinite(runs[1][1])
    np.testing.assert_array_equal(ok, np.isfinite(runs[None][1]))
    assert not np.array_equal(runs[None][1], runs[1][1])  # 1-D: several frames at a time
    np.testing.assert_allclose(runs[None][1][ok], runs[1][1][ok], rtol=0, atol=subsets.TOL_PX)


@pytest.mark.parametrize("frames_per_step", [4, 8])
def test_blocks_on_fast_stripes_fall_back_to_frame_by_frame(frames_per_step, monkeypatch):
    """Stripes of a 12 px period moving 6 px at up to 1.6 px/frame: a frame a few frames
    after its block's start can lie in the next stripe's basin (a whole period off; with
    either K and no reach check, BLOCK_REACH_PX, the test fails). The block is then solved
    frame by frame again, so a few points (8 frames at a time, track's default, or 4) track
    as frame by frame."""
    from vgjax.tracking import subsets

    if frames_per_step != subsets.frames_per_step(40):
        monkeypatch.setattr(subsets, "frames_per_step", lambda n: frames_per_step)

    rng = np.random.default_rng(1)
    u = 6.0 * np.sin(2 * np.pi * np.arange(48) / 24)
    xs = np.arange(260, dtype=float)
    frames = np.stack([np.repeat((128 + 80 * np.sin(2 * np.pi * (xs - ut) / 12.0))[None], 40, 0) for ut in u])
    video = io.ArrayVideo(np.clip(frames + rng.normal(0, 1, frames.shape), 0, 255).astype(np.uint8), 1000.0)
    uv0 = np.stack([np.linspace(40, 220, 40), np.full(40, 20.0)], 1)
    tracks = tracking.track(video, uv0, method="lk", direction="gradient", subset=(9, 9))
    error = tracks.uv[0, :, :, 0] - uv0[None, :, 0] - u[:, None]
    assert np.all(np.isfinite(error)) and np.abs(error).max() < 0.1


def test_float32_coefficients_are_filtered_from_the_frames_own_type():
    """Lucas–Kanade's float32 coefficients (LK_IMAGE_DTYPE) from 8-bit, 16-bit and float64
    frames (the last two converted first) equal the float64 ones to float32's rounding, and come
    aligned for an aliasing jax.device_put; "bicubic" pads the frames as they are."""
    from vgjax.host_transfer import ALIGNMENT
    from vgjax.tracking import subsets

    rng = np.random.default_rng(3)
    pad = 6
    for frames in (rng.integers(0, 256, (3, 20, 31)).astype(np.uint8), rng.integers(0, 4096, (2, 17, 24)).astype(np.uint16),
                   rng.normal(100.0, 30.0, (2, 15, 19))):
        double = subsets.padded_coefficients(frames, "bspline", pad)
        single = subsets.padded_coefficients(frames, "bspline", pad, np.float32)
        assert double.dtype == np.float64 and single.dtype == np.float32
        assert single.shape == double.shape == (frames.shape[0], frames.shape[1] + 2 * pad, frames.shape[2] + 2 * pad)
        assert single.ctypes.data % ALIGNMENT == 0 and double.ctypes.data % ALIGNMENT == 0
        np.testing.assert_allclose(single, double, rtol=0, atol=2e-6 * np.abs(double).max())
        plain = subsets.padded_coefficients(frames, "bicubic", pad, np.float32)
        np.testing.assert_array_equal(plain[:, pad:-pad, pad:-pad], frames.astype(np.float32))
        np.testing.assert_array_equal(plain[:, :pad, pad:-pad], np.repeat(plain[:, pad:pad + 1, pad:-pad], pad, axis=1))


def test_few_points_in_a_large_frame_track_its_region_only(monkeypatch):
    """A few points in a large frame: the trackers prefilter and pad only the points' region
    (and a margin), with the displacements and std of the whole frame's."""
    import cv2

    from vgjax.tracking import subsets

    rng = np.random.default_rng(5)
    spectrum = np.fft.fft2(cv2.GaussianBlur(rng.normal(0.0, 300.0, (240, 320)), (0, 0), 1.5))
    ky, kx = np.meshgrid(np.fft.fftfreq(240), np.fft.fftfreq(320), indexing="ij")
    shifts = 0.4 * np.sin(np.arange(12) / 2.0)  # u moves by s, v by -s/2: exact (Fourier) translations
    frames = np.stack([128.0 + np.fft.ifft2(spectrum * np.exp(-2j * np.pi * (kx * s - ky * s / 2))).real
                       + rng.normal(0.0, 0.5, (240, 320)) for s in shifts])
    video = io.ArrayVideo(frames, 100.0)
    uv0 = tracking.select_points(frames[0], subset=(9, 9), roi=(60, 90, 40, 30))
    rows, cols = subsets.tracked_region(uv0, video.shape, (9, 9), subsets.frame_pad((9, 9), 2))
    assert (rows.stop - rows.start) * (cols.stop - cols.start) < 0.5 * 240 * 320
    cropped = [tracking.track(video, uv0, method=m, subset=(9, 9)) for m in ("lk", "sof")]
    monkeypatch.setattr(subsets, "tracked_region",
                        lambda uv0, shape, subset, pad: (slice(0, shape[0]), slice(0, shape[1])))
    whole = [tracking.track(video, uv0, method=m, subset=(9, 9)) for m in ("lk", "sof")]
    # LK's float32 coefficients: the filter rounds a crop's columns otherwise (its vector lanes
    # fall elsewhere), so Gauss-Newton may stop a step apart, below its tolerance TOL_PX
    for a, b, (uv_tol, std_tol) in zip(cropped, whole, ((subsets.TOL_PX, 1e-3), (1e-10, 1e-10))):
        assert np.isfinite(a.uv).all()
        np.testing.assert_allclose(a.uv, b.uv, rtol=0, atol=uv_tol)
        np.testing.assert_allclose(a.std, b.std, rtol=std_tol)
    np.testing.assert_allclose(cropped[0].uv[0, :, :, 0] - uv0[None, :, 0], shifts[:, None] * np.ones(len(uv0)),
                               atol=0.02)


def test_tracks_with_std_round_trip_and_default_points(tmp_path, showcase):
    tracks = tracking.track(showcase, method="sof", subset=(11, 11), stop=10)  # default: a grid of good points
    assert tracks.uv.shape[2] > 50 and tracks.std is not None
    tracks.save(tmp_path / "t.npz")
    back = tracking.Tracks.load(tmp_path / "t.npz")
    assert np.array_equal(back.std, tracks.std, equal_nan=True)


@pytest.mark.parametrize("kw, message", [
    ({"method": "dic"}, "method must be"),
    ({"method": "lk", "subset": (10, 11)}, "odd sizes"),
    ({"method": "sof", "warp": "affine"}, "warp is a setting of method 'lk', not of 'sof'"),
    ({"method": "lk", "half_window": 7}, "half_window is a setting of method 'targets'"),
    ({"method": "targets", "subset": 21}, "subset is a setting of the target-less methods"),
    ({"method": "lk", "options": tracking.TargetOptions()}, "options must be a vgjax.tracking.SubsetOptions"),
    ({"method": "lk", "warp": "affine", "direction": "gradient"}, "warp='translation' only"),
    ({"method": "lk", "checkpoint": "c.npz"}, "does not resume"),
    ({"method": "lk", "search_px": 1.5}, "whole number"),
])
def test_bad_arguments_are_named(showcase, kw, message):
    with pytest.raises(InputError, match=message):
        tracking.track(showcase, [[100.0, 20.0]], **kw)


def test_options_object_and_keywords_are_one_setting(showcase):
    """track(options=SubsetOptions(...)) is track(**fields); keywords at their defaults leave
    the options as they are, keywords away from them replace their fields."""
    opts = tracking.SubsetOptions(subset=15, search_px=0)
    a = tracking.track(showcase, [[100.0, 20.0]], method="lk", options=opts, stop=6)
    b = tracking.track(showcase, [[100.0, 20.0]], method="lk", subset=(15, 15), search_px=0, stop=6)
    np.testing.assert_array_equal(a.uv, b.uv)
    assert tracking.method_options("lk", opts, subset=(11, 11)).subset == (15, 15)  # at the default: kept
    assert tracking.method_options("lk", opts, subset=21).subset == (21, 21)
    # what a user wrote (CLI flags, project keys) counts whatever its value
    with pytest.raises(InputError, match="subset is a setting of the target-less methods"):
        tracking.method_options("targets", explicit=True, subset=(11, 11))
    with pytest.raises(InputError, match="search_px is a setting of method 'lk'"):
        tracking.method_options("sof", explicit=True, search_px=2)
    assert tracking.method_options("lk", kind=np.str_("corner")).subset == (11, 11)  # a NumPy string is a string


def test_points_near_the_border_are_refused(showcase):
    with pytest.raises(InputError, match="too near the border"):
        tracking.track(showcase, [[3.0, 20.0]], method="lk", subset=(11, 11))
    with pytest.raises(InputError, match="roi"):
        tracking.select_points(showcase[0], roi=(600, 0, 100, 40))


@pytest.mark.slow
def test_cli_one_view_target_less_track_then_identify(tmp_path, capsys):
    """``vgjax track --method lk --direction gradient`` on the real Phantom clip, then
    ``vgjax identify`` without cameras: the image-plane displacements as signals."""
    import vgjax.cli

    out = tmp_path / "t.npz"
    clip = str(DATA / "data_small_cine.cine")
    assert vgjax.cli.main(["track", clip, "--method", "lk", "--direction", "gradient", "--quiet", "-o", str(out)]) == 0
    tracks = tracking.Tracks.load(out)
    y, names = tracks.channels()
    assert tracks.directions is not None and all(n.endswith("_n") for n in names) and y.shape[1] == len(names) > 5
    assert vgjax.cli.main(["identify", str(out), "--out", str(tmp_path / "id")]) == 0
    results = vgjax.Results.load(tmp_path / "id" / "joint.json")
    assert results.observation == "signals" and results.modes.n_modes >= 1
    assert vgjax.cli.main(["track", clip, "--method", "lk", "--roi", "1,2,3", "-o", str(out)]) == 2
    assert "--roi must be X,Y,W,H" in capsys.readouterr().err


@pytest.mark.slow
def test_project_one_view_subsets_needs_no_calibration(tmp_path):
    from vgjax.project import run_project

    (tmp_path / "p.toml").write_text(
        f'output = "out"\n[calibration]\n[tracking]\nvideos = ["{(DATA / "data_showcase.cih").as_posix()}"]\n'
        'method = "sof"\nroi = [20, 9, 600, 27]\ngrid = 40\nsubset = [11, 11]\n')
    result = run_project(tmp_path / "p.toml", progress=False, echo=lambda *a: None)
    assert result["tracks"].uv.shape[:2] == (1, 75) and result["joint"].observation == "signals"
    assert (tmp_path / "out" / "tracks.npz").exists() and (tmp_path / "out" / "joint.json").exists()
