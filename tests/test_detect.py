"""Harris detection and subpixel localisation on rendered images with known truth."""

import cv2
import numpy as np
import pytest

from vgjax import simulate
from vgjax.tracking import detect
from vgjax.errors import InputError

GRID = np.stack(np.meshgrid(np.arange(20.0, 120.0, 20.0), np.arange(20.0, 120.0, 20.0)), -1).reshape(-1, 2)


def _corner_views(n_views=3, noise=1.0, seed=0):
    rng = np.random.default_rng(seed)
    for k in range(n_views):
        uv = GRID + rng.uniform(-0.5, 0.5, GRID.shape)
        img = simulate.render_corners((128, 128), uv, angles=rng.uniform(-0.4, 0.4, len(uv)), contrast=100.0,
                                      background=50.0, blur_px=0.8, noise=noise, radius_px=7.0,
                                      seed=seed + k)
        yield img, uv


def test_subpixel_corners_beat_the_accuracy_bar_and_opencv():
    """1 % image noise (of the contrast): RMS <= 0.02 px, and no worse than cornerSubPix."""
    err_vg, err_cv = [], []
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-6)
    for img, uv in _corner_views():
        start = np.round(uv)
        err_vg.append(np.asarray(detect.refine_corners(img, start, half_window=5)) - uv)
        cv = cv2.cornerSubPix(img.astype(np.float32), start.astype(np.float32).reshape(-1, 1, 2), (5, 5), (-1, -1),
                              criteria)
        err_cv.append(cv.reshape(-1, 2) - uv)
    rms_vg = np.sqrt(np.mean(np.sum(np.concatenate(err_vg) ** 2, -1)))
    rms_cv = np.sqrt(np.mean(np.sum(np.concatenate(err_cv) ** 2, -1)))
    assert rms_vg <= 0.02, rms_vg
    assert rms_vg <= rms_cv, (rms_vg, rms_cv)


def test_noise_free_corners_are_exact_and_orthogonality_matches_cornersubpix():
    img, uv = next(_corner_views(1, noise=0.0))
    start = np.round(uv)
    np.testing.assert_allclose(np.asarray(detect.refine_corners(img, start)), uv, atol=1e-3)
    ortho = np.asarray(detect.refine_corners(img, start, method="orthogonality"))
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-6)
    cv = cv2.cornerSubPix(img.astype(np.float32), start.astype(np.float32).reshape(-1, 1, 2), (5, 5), (-1, -1),
                          criteria).reshape(-1, 2)
    # the same estimator as cornerSubPix, with the same resampling bias on a blurred corner
    assert np.sqrt(np.mean((ortho - uv) ** 2)) < 1.5 * np.sqrt(np.mean((cv - uv) ** 2)) + 1e-3


def test_harris_and_find_corners_locate_every_corner():
    img, uv = next(_corner_views(1))
    R = np.asarray(detect.harris(img))
    iu, iv = np.round(uv).astype(int).T
    assert np.all(R[iv, iu] > 0) and R[64, 10] < R[iv, iu].min()  # a flat/edge pixel is far weaker
    found = detect.find_corners(img, max_corners=50, min_distance=6)
    assert len(found) == len(uv)
    dist = np.linalg.norm(found[:, None] - uv[None], axis=-1).min(axis=1)
    assert dist.max() < 1.0
    # batched response = per-frame response
    stack = np.stack([img, img[::-1]])
    np.testing.assert_allclose(np.asarray(detect.harris(stack))[1], np.asarray(detect.harris(img[::-1])))


def test_frames_and_missing_points():
    views = list(_corner_views(2))
    frames = np.stack([v[0] for v in views])
    truth = np.stack([v[1] for v in views])
    start = np.round(truth)
    start[1, 3] = np.nan
    out = np.asarray(detect.refine_corners(frames, start))
    assert out.shape == truth.shape and np.isnan(out[1, 3]).all() and np.isfinite(out[0, 3]).all()
    ok = np.isfinite(out[..., 0])
    assert np.abs(out[ok] - truth[ok]).max() < 0.1


def test_dot_centroids():
    centres = np.array([[20.3, 30.7], [44.1, 12.6], [40.5, 45.25]])
    img = simulate.render_dots((64, 64), centres, radius_px=3.0, contrast=100.0, noise=1.0)
    out = np.asarray(detect.refine_dots(img, np.round(centres), radius=6))
    assert np.sqrt(np.mean((out - centres) ** 2)) < 0.02
    dark = 200.0 - img
    np.testing.assert_allclose(np.asarray(detect.refine_dots(dark, np.round(centres), radius=6, dark=True)), out,
                               atol=1e-9)


def test_detect_input_errors():
    img = np.zeros((32, 32))
    with pytest.raises(InputError, match="uv must be"):
        detect.refine_corners(np.zeros((2, 32, 32)), np.zeros((3, 4, 2)))
    with pytest.raises(InputError, match="method"):
        detect.refine_corners(img, np.zeros((1, 2)), method="magic")
    with pytest.raises(InputError, match="image must be one"):
        detect.find_corners(np.zeros((2, 32, 32)))
    with pytest.raises(InputError, match="sigma"):
        detect.harris(img, sigma=0)
