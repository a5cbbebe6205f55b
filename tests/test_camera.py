import cv2
import jax
import numpy as np
import pytest

import vgjax
from helpers import DATA, DIST, K2, random_points, stereo_cameras


def test_project_matches_opencv():
    cam = vgjax.Camera(K2, DIST, rvec=[0.2, -0.3, 0.1], tvec=[15.0, -20.0, 1500.0], image_size=(640, 480))
    X = random_points(2000)
    K, d, r, t, _ = cam.to_opencv()
    ref, _ = cv2.projectPoints(X, r, t, K[:, :], d)
    # OpenCV ignores skew in projectPoints; compare with a skew-free copy
    cam0 = vgjax.Camera(K2 * np.array([[1, 0, 1], [1, 1, 1], [1, 1, 1]]), DIST, cam.rvec, cam.tvec, cam.image_size)
    ref, _ = cv2.projectPoints(X, r, t, np.asarray(cam0.K), d)
    np.testing.assert_allclose(np.asarray(cam0.project(X)), ref[:, 0], atol=1e-9, rtol=0)


def test_project_batch_shapes():
    cam = stereo_cameras()[0]
    X = random_points(24).reshape(2, 3, 4, 3)
    assert cam.project(X).shape == (2, 3, 4, 2)
    assert cam.project(X[0, 0, 0]).shape == (2,)


def test_rodrigues_matches_opencv_and_is_smooth_at_zero():
    for rvec in ([0.3, -1.2, 2.0], [1e-9, 0, 0], [0.0, 0.0, 0.0]):
        np.testing.assert_allclose(np.asarray(vgjax.camera.rodrigues(np.array(rvec))),
                                   cv2.Rodrigues(np.array(rvec))[0], atol=1e-14)
    g = jax.grad(lambda r: vgjax.camera.rodrigues(r)[0, 1])(np.zeros(3))
    np.testing.assert_allclose(np.asarray(g), [0.0, 0.0, -1.0], atol=1e-12)


def test_undistort_inverts_distortion():
    cam = stereo_cameras(distorted=True)[0]
    X = random_points(500)
    uv = cam.project(X)
    x, y = cam.pixels_to_normalized(uv[:, 0], uv[:, 1])
    Xc = np.asarray(cam.to_camera(X))
    np.testing.assert_allclose(np.asarray(x), Xc[:, 0] / Xc[:, 2], atol=1e-13)
    np.testing.assert_allclose(np.asarray(y), Xc[:, 1] / Xc[:, 2], atol=1e-13)


@pytest.mark.parametrize("suffix", [".json", ".yml", ".xml"])
def test_file_round_trip(tmp_path, suffix):
    cams = stereo_cameras(distorted=True)
    path = tmp_path / f"cams{suffix}"
    vgjax.save_cameras(path, cams)
    back = vgjax.load_cameras(path)
    assert len(back) == 2
    for a, b in zip(cams, back):
        for field in ("K", "dist", "rvec", "tvec"):
            np.testing.assert_array_equal(np.asarray(getattr(a, field)), np.asarray(getattr(b, field)))
        assert a.image_size == b.image_size
    assert not list(tmp_path.glob(".*"))  # no temporary files left


def test_opencv_round_trip_through_from_opencv():
    cam = stereo_cameras(distorted=True)[1]
    back = vgjax.Camera.from_opencv(*cam.to_opencv())
    np.testing.assert_array_equal(np.asarray(back.P), np.asarray(cam.P))


def test_reads_opencv_calibration_outputs():
    left = vgjax.Camera.load(DATA / "opencv_stereo_chessboard" / "left_intrinsics.yml")
    assert left.image_size == (640, 480)
    np.testing.assert_allclose(float(left.K[0, 0]), 535.91573396163199)
    np.testing.assert_allclose(float(left.dist[4]), 0.23839153080878486)
    pair = vgjax.load_cameras(DATA / "opencv_stereo_chessboard" / "intrinsics.yml")
    assert len(pair) == 2
    np.testing.assert_allclose(float(pair[1].K[0, 2]), 334.55744527912015)


def test_bad_camera_input():
    with pytest.raises(vgjax.InputError, match="K must be a 3x3"):
        vgjax.Camera(np.eye(2))
    with pytest.raises(vgjax.InputError, match="dist"):
        vgjax.Camera(np.eye(3), dist=[1.0, 2.0])
    with pytest.raises(vgjax.InputError, match="K contains NaN"):
        vgjax.Camera(np.full((3, 3), np.nan))
    with pytest.raises(vgjax.InputError, match="unknown suffix"):
        vgjax.load_cameras("cameras.txt")


def test_corrupt_camera_files(tmp_path):
    bad = tmp_path / "cams.json"
    bad.write_text("{not json")
    with pytest.raises(vgjax.FileFormatError, match="not valid JSON"):
        vgjax.load_cameras(bad)
    bad.write_text('{"cameras": [{"K_px": [[1, 0, 0], [0, 1, 0], [0, 0, 1]]}]}')
    with pytest.raises(vgjax.FileFormatError, match="missing keys"):
        vgjax.load_cameras(bad)
    with pytest.raises(vgjax.FileFormatError, match="does not exist"):
        vgjax.load_cameras(tmp_path / "nope.yml")
