import cv2
import jax.numpy as jnp
import numpy as np
import pytest

import vgjax
from helpers import K1, random_points, stereo_cameras


def _observe(cams, X, noise=0.0, seed=1):
    uv = np.stack([np.asarray(c.project(X)) for c in cams])
    return uv + noise * np.random.default_rng(seed).standard_normal(uv.shape)


def _cv_triangulate(cams, uv):
    P = [np.asarray(c.P) for c in cams]
    H = cv2.triangulatePoints(P[0], P[1], uv[0].T.copy(), uv[1].T.copy())
    return (H[:3] / H[3]).T


def test_noise_free_exact():
    cams = stereo_cameras()
    X = random_points(1000)
    np.testing.assert_allclose(np.asarray(vgjax.triangulate(cams, _observe(cams, X))), X, atol=1e-8)


def test_agrees_with_opencv_two_view():
    cams = stereo_cameras()
    X = random_points(1000)
    uv = _observe(cams, X, noise=0.3)
    ours = np.asarray(vgjax.triangulate(cams, uv))
    ref = _cv_triangulate(cams, uv)
    # both are linear solutions of the same equations (OpenCV: homogeneous SVD in pixels);
    # they differ only by the algebraic weighting, far below the error itself
    err = np.linalg.norm(ref - X, axis=1)
    diff = np.linalg.norm(ours - ref, axis=1)
    assert np.median(diff) < 0.02 * np.median(err)
    np.testing.assert_allclose(np.asarray(vgjax.triangulate(cams, _observe(cams, X))),
                               _cv_triangulate(cams, _observe(cams, X)), atol=1e-7)


def test_distortion_is_removed_inside():
    cams = stereo_cameras(distorted=True, n=3)
    X = random_points(500)
    np.testing.assert_allclose(np.asarray(vgjax.triangulate(cams, _observe(cams, X))), X, atol=1e-8)


def test_gauss_newton_lowers_reprojection_error():
    cams = stereo_cameras(n=3)
    X = random_points(2000)
    uv = _observe(cams, X, noise=0.5)

    def rms(Xh):
        return np.sqrt(np.mean((np.stack([np.asarray(c.project(Xh)) for c in cams]) - uv) ** 2))

    lin = vgjax.triangulate(cams, uv)
    gn = vgjax.triangulate(cams, uv, refine_steps=3)
    assert rms(gn) < rms(lin)
    assert rms(gn) == pytest.approx(rms(vgjax.triangulate(cams, uv, refine_steps=6)), rel=1e-9)


def test_missing_views_and_batch_shape():
    cams = stereo_cameras(n=3)
    X = random_points(12).reshape(3, 4, 3)
    uv = np.stack([np.asarray(c.project(X)) for c in cams])  # (3, 3, 4, 2)
    uv[0, 0, 0] = np.nan  # still two views
    uv[0, 1, 1] = np.nan
    uv[1, 1, 1, 0] = np.nan  # only one view left
    Xh = np.asarray(vgjax.triangulate(cams, uv))
    assert Xh.shape == (3, 4, 3)
    np.testing.assert_allclose(Xh[0, 0], X[0, 0], atol=1e-8)
    assert np.all(np.isnan(Xh[1, 1]))
    assert np.isfinite(np.delete(Xh.reshape(-1, 3), 5, axis=0)).all()


def test_jittable_and_differentiable():
    import jax

    cams = stereo_cameras()
    X = random_points(5)
    uv = jnp.asarray(_observe(cams, X))
    g = jax.grad(lambda uv: vgjax.triangulate(cams, uv)[0, 2])(uv)
    assert np.isfinite(np.asarray(g)).all() and np.abs(np.asarray(g)).sum() > 0


def test_triangulation_angle():
    cams = stereo_cameras()
    ang = float(vgjax.triangulation_angle(cams, np.zeros(3)))
    assert ang == pytest.approx(np.degrees(2 * np.arctan(400 / 1450)), rel=1e-9)


def test_bad_input():
    cams = stereo_cameras()
    uv = np.zeros((2, 5, 2))
    with pytest.raises(vgjax.InputError, match="at least 2 cameras"):
        vgjax.triangulate(cams[:1], uv[:1])
    with pytest.raises(vgjax.InputError, match=r"uv must have shape \(C, \.\.\., 2\)"):
        vgjax.triangulate(cams, np.zeros((3, 5, 2)))
    with pytest.raises(vgjax.InputError, match="last axis of length 2"):
        vgjax.triangulate(cams, np.zeros((2, 5, 3)))
    uv[0, 0, 0] = np.inf
    with pytest.raises(vgjax.InputError, match="uv contains Inf"):
        vgjax.triangulate(cams, uv)
    with pytest.raises(vgjax.InputError, match="vgjax.Camera"):
        vgjax.triangulate([cams[0], "cam"], np.zeros((2, 5, 2)))


def test_missing_value_check_tells_overflow_from_nan_and_inf():
    from vgjax import validation

    huge = np.full((2, 3, 2), 1e308)  # finite, but its sum overflows
    assert validation.with_missing("uv", huge)[1] is True
    huge[0, 1, 0] = np.nan
    assert validation.with_missing("uv", huge)[1] is False
    huge[0, 1, 0] = np.inf
    with pytest.raises(vgjax.InputError, match="uv contains Inf"):
        validation.with_missing("uv", huge)


def _one_d(cams, X, seed=2, across_px=5.0):
    """1-D observations (Tracks in the 1-D mode): exact along a random direction per camera
    and point, the component across it frozen at a wrong value (up to ``across_px``)."""
    rng = np.random.default_rng(seed)
    uv = _observe(cams, X)
    angle = rng.uniform(0, np.pi, uv.shape[:-1])
    n = np.stack([np.cos(angle), np.sin(angle)], axis=-1)
    across = np.stack([-n[..., 1], n[..., 0]], axis=-1)
    uv_frozen = uv + rng.uniform(-across_px, across_px, uv.shape[:-1])[..., None] * across
    std = np.stack([np.full(uv.shape[:-1], 0.05), np.full(uv.shape[:-1], np.inf)], axis=-1)
    return uv_frozen, std, n


def test_one_d_observations_are_one_equation_each():
    """A point tracked in the 1-D mode is measured along its direction only: three such
    cameras determine it whatever the frozen component across says; two leave a direction
    free, and the coordinates it moves are NaN, never the frozen component's answer."""
    cams = stereo_cameras(distorted=True, n=3)
    X = random_points(40)
    uv, std, n = _one_d(cams, X)
    assert np.abs(np.asarray(vgjax.triangulate(cams, uv, refine_steps=3)) - X).max() > 1.0  # unweighted: wrong
    Xh = np.asarray(vgjax.triangulate(cams, uv, uv_std=std, directions=n, refine_steps=3))
    np.testing.assert_allclose(Xh, X, atol=1e-6)
    two = np.asarray(vgjax.triangulate(cams[:2], uv[:2], uv_std=std[:2], directions=n[:2], refine_steps=3))
    assert np.isnan(two).all(axis=-1).mean() > 0.9 and np.all(np.isnan(two) | (np.abs(two - X) < 1e-6))
    # stripes along the world x axis seen by cameras one above the other (no roll): the
    # image gradient is vertical in both, x is free and NaN, y and z are measured
    vertical = [vgjax.simulate.look_at(K1, (0.0, dy, 1450.0)) for dy in (-400.0, 400.0)]
    uv = _observe(vertical, X)
    uv_frozen = uv.copy()
    uv_frozen[..., 0] += 3.0  # the frozen component along the stripes: not measured
    std = np.stack([np.full(uv.shape[:-1], 0.05), np.full(uv.shape[:-1], np.inf)], axis=-1)
    down = np.broadcast_to([0.0, 1.0], uv.shape)
    Xs = np.asarray(vgjax.triangulate(vertical, uv_frozen, uv_std=std, directions=down, refine_steps=2))
    assert np.isnan(Xs[:, 0]).all()
    np.testing.assert_allclose(Xs[:, 1:], X[:, 1:], atol=1e-6)


def test_weights_follow_the_per_observation_uncertainty():
    """Camera 0 twenty times noisier than the others in one axis: the weighted solution is
    the maximum-likelihood one (lower error than the unweighted); equal weights give the
    least squares in pixels (the unweighted steps' objective, to the focal lengths' ratio)."""
    cams = stereo_cameras(n=3)
    X = random_points(400)
    uv = _observe(cams, X)
    rng = np.random.default_rng(5)
    std = np.full(uv.shape, 0.1)
    std[0, :, 0] = 2.0
    noisy = uv + std * rng.standard_normal(uv.shape)
    plain = np.asarray(vgjax.triangulate(cams, noisy, refine_steps=3))
    weighted = np.asarray(vgjax.triangulate(cams, noisy, uv_std=std, refine_steps=3))
    assert np.sqrt(np.mean((weighted - X) ** 2)) < 0.6 * np.sqrt(np.mean((plain - X) ** 2))
    same = np.asarray(vgjax.triangulate(cams, noisy, uv_std=np.full(uv.shape, 0.3), refine_steps=3))

    def reprojection(Xh):
        return np.sum((np.stack([np.asarray(c.project(Xh)) for c in cams]) - noisy) ** 2)

    assert reprojection(same) <= reprojection(plain) < 1.001 * reprojection(same)
    with pytest.raises(vgjax.InputError, match="uv_std must be positive"):
        vgjax.triangulate(cams, uv, uv_std=np.zeros(uv.shape))
    with pytest.raises(vgjax.InputError, match="uv_std must have the shape of uv"):
        vgjax.triangulate(cams, uv, uv_std=std[:, :3])
    with pytest.raises(vgjax.InputError, match="directions needs uv_std"):
        vgjax.triangulate(cams, uv, directions=np.zeros(uv.shape))
