"""Calibration on OpenCV's real stereo chessboard pairs, ChArUco on rendered views, DLT extrinsics."""

import cv2
import numpy as np
import pytest
from helpers import DATA

import vgjax
from vgjax import calibrate
from vgjax.errors import FileFormatError, InputError

BOARD_DIR = DATA / "opencv_stereo_chessboard"
LEFT = sorted(str(p) for p in BOARD_DIR.glob("left*.jpg"))
RIGHT = sorted(str(p) for p in BOARD_DIR.glob("right*.jpg"))


@pytest.fixture(scope="module")
def stereo():
    return calibrate.chessboard([LEFT, RIGHT], board=(9, 6), square=30.0)


def test_left_camera_matches_opencv_published_intrinsics():
    # the published reference: OpenCV's left_intrinsics.yml, made with flags = CALIB_FIX_ASPECT_RATIO
    fs = cv2.FileStorage(str(BOARD_DIR / "left_intrinsics.yml"), cv2.FILE_STORAGE_READ)
    K_ref = fs.getNode("camera_matrix").mat()
    assert int(fs.getNode("flags").real()) == cv2.CALIB_FIX_ASPECT_RATIO
    fs.release()
    cal = calibrate.chessboard(LEFT, board=(9, 6), square=30.0, fix_aspect_ratio=True)
    K = np.asarray(cal.cameras[0].K)
    for (i, j) in [(0, 0), (0, 2), (1, 2)]:  # fx, cx, cy
        assert abs(K[i, j] / K_ref[i, j] - 1) < 0.005, (i, j, K[i, j], K_ref[i, j])
    assert cal.rms[0] <= 0.45
    assert len(cal.views[0]) == 13 and cal.skipped == [[]]
    assert cal.per_view_rms[0].shape == (13,)
    # the overall RMS is the root mean square of the per-view ones (equal corner counts)
    np.testing.assert_allclose(np.sqrt(np.mean(cal.per_view_rms[0] ** 2)), cal.rms[0], rtol=1e-6)


def test_stereo_baseline_is_100_mm(stereo):
    left, right = stereo.cameras
    np.testing.assert_allclose(np.asarray(left.rvec), 0.0)
    np.testing.assert_allclose(np.asarray(left.tvec), 0.0)
    baseline = float(np.linalg.norm(np.asarray(right.center)))
    assert abs(baseline / 100.0 - 1) < 0.01, baseline
    assert stereo.stereo_rms[0] <= 0.5 and all(r <= 0.5 for r in stereo.rms)
    assert "baseline" in stereo.summary()


def test_stereo_cameras_triangulate_the_board(stereo):
    """The calibrated pair puts the board's corners 30 mm apart in 3D."""
    img_l, img_r = (cv2.imread(LEFT[0], cv2.IMREAD_GRAYSCALE), cv2.imread(RIGHT[0], cv2.IMREAD_GRAYSCALE))
    uv = np.stack([calibrate._find_chessboard(img, (9, 6), (11, 11)) for img in (img_l, img_r)])
    X = np.asarray(vgjax.triangulate(stereo.cameras, uv, refine_steps=2)).reshape(6, 9, 3)
    spacing = np.linalg.norm(np.diff(X, axis=1), axis=-1)
    assert abs(np.median(spacing) - 30.0) < 0.3


def test_saved_cameras_round_trip(stereo, tmp_path):
    for name in ("cams.json", "cams.yml"):
        stereo.save(tmp_path / name)
        back = vgjax.load_cameras(tmp_path / name)
        for a, b in zip(stereo.cameras, back):
            np.testing.assert_allclose(np.asarray(a.K), np.asarray(b.K), rtol=1e-12)
            np.testing.assert_allclose(np.asarray(a.tvec), np.asarray(b.tvec), rtol=1e-12)


def test_images_without_a_board_are_listed_not_fatal(tmp_path):
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((480, 640), 128, np.uint8))
    cal = calibrate.chessboard(LEFT[:5] + [str(blank)], board=(9, 6), square=30.0)
    assert cal.skipped == [[str(blank)]] and len(cal.views[0]) == 5
    with pytest.raises(InputError, match="found in 2 of 3 images.*blank.png"):
        calibrate.chessboard(LEFT[:2] + [str(blank)], board=(9, 6), square=30.0)


def test_calibration_input_errors(tmp_path):
    with pytest.raises(FileFormatError, match="no such image"):
        calibrate.chessboard([str(tmp_path / "missing.png")] * 3)
    bad = tmp_path / "bad.jpg"
    bad.write_bytes(b"not a jpeg")
    with pytest.raises(FileFormatError, match="bad.jpg"):
        calibrate.chessboard([str(bad)] * 3)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(InputError, match="folder .* holds no images"):
        calibrate.chessboard([str(empty)])
    with pytest.raises(InputError, match="same number of images"):
        calibrate.chessboard([LEFT, RIGHT[:5]])
    with pytest.raises(InputError, match="board"):
        calibrate.chessboard(LEFT, board=(9,))
    with pytest.raises(InputError, match="square"):
        calibrate.chessboard(LEFT, square=-1)


def _charuco_views(K, n_views=12, seed=0):
    """Render a ChArUco board (5 × 7 squares of 30 mm) through a pinhole camera ``K``."""
    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
    board = cv2.aruco.CharucoBoard((5, 7), 30.0, 22.5, dictionary)
    px_per_mm = 8.0
    art = board.generateImage((int(150 * px_per_mm), int(210 * px_per_mm)), marginSize=0)
    art = cv2.GaussianBlur(art, (0, 0), 2.0)  # anti-aliasing: the view shrinks the art about 5 times
    rng = np.random.default_rng(seed)
    images = []
    for _ in range(n_views):
        rvec = rng.uniform(-0.6, 0.6, 3)  # board x right, y down, facing the camera
        R = cv2.Rodrigues(rvec)[0]
        t = np.array([-75.0, -105.0, 0.0]) @ R.T + np.array([rng.uniform(-20, 20), rng.uniform(-20, 20),
                                                            rng.uniform(330, 400)])
        # board pixel (a, b) -> board point (a, b, 0) / px_per_mm -> image: a homography
        H = K @ np.column_stack([R[:, 0] / px_per_mm, R[:, 1] / px_per_mm, t])
        img = cv2.warpPerspective(art, H, (640, 480), flags=cv2.INTER_LINEAR, borderValue=255)
        images.append(img)
    return images


def test_charuco_recovers_focal_length(tmp_path):
    K = np.array([[600.0, 0, 322.0], [0, 600.0, 238.0], [0, 0, 1]])
    paths = []
    for i, img in enumerate(_charuco_views(K)):
        paths.append(str(tmp_path / f"view{i}.png"))
        cv2.imwrite(paths[-1], img)
    cal = calibrate.charuco(paths, board=(5, 7), square=30.0, marker=22.5, fix_aspect_ratio=True)
    K_est = np.asarray(cal.cameras[0].K)
    assert abs(K_est[0, 0] / 600.0 - 1) < 0.002 and abs(K_est[0, 2] - 322.0) < 1 and abs(K_est[1, 2] - 238.0) < 1
    assert cal.rms[0] < 0.1
    with pytest.raises(InputError, match="dictionary"):
        calibrate.charuco(paths, dictionary="DICT_NOPE")


def test_control_points_dlt_matches_solvepnp(stereo):
    cam = stereo.cameras[0]
    rng = np.random.default_rng(0)
    X = rng.uniform(-200, 200, (12, 3)) + [0, 0, 1000]
    truth = vgjax.Camera(cam.K, cam.dist, [0.1, -0.2, 0.05], [10.0, 20.0, 30.0], cam.image_size)
    uv = np.asarray(truth.project(X)) + 0.1 * rng.standard_normal((12, 2))
    est, rms = calibrate.control_points(X, uv, cam)
    ok, rvec, tvec = cv2.solvePnP(X, uv, np.asarray(cam.K), np.asarray(cam.dist), flags=cv2.SOLVEPNP_ITERATIVE)
    np.testing.assert_allclose(np.asarray(est.rvec), rvec.ravel(), atol=1e-7)
    np.testing.assert_allclose(np.asarray(est.tvec), tvec.ravel(), atol=1e-5)
    assert 0.05 < rms < 0.2
    # noise-free: the linear solution alone is exact
    exact, rms0 = calibrate.control_points(X, np.asarray(truth.project(X)), cam, refine=False)
    np.testing.assert_allclose(np.asarray(exact.tvec), [10.0, 20.0, 30.0], atol=1e-6)
    assert rms0 < 1e-6


def test_control_points_input_errors(stereo):
    cam = stereo.cameras[0]
    with pytest.raises(InputError, match="at least 6"):
        calibrate.control_points(np.ones((5, 3)), np.ones((5, 2)), cam)
    planar = np.column_stack([np.random.default_rng(1).uniform(0, 100, (8, 2)), np.zeros(8)])
    with pytest.raises(InputError, match="coplanar"):
        calibrate.control_points(planar, np.ones((8, 2)), cam)
    with pytest.raises(InputError, match="same points"):
        calibrate.control_points(np.ones((8, 3)), np.ones((7, 2)), cam)


def test_vgjax_corner_refinement_on_real_boards():
    """refine="vgjax" (OpenCV's detection, then the X-junction fit) on OpenCV's real stereo
    pairs: a lower reprojection RMS than cornerSubPix, for every camera and the stereo pair
    (benchmarks/calibration_opencv.py: 0.159 / 0.158 / 0.175 px against 0.409 / 0.459 / 0.448)."""
    import glob

    from helpers import DATA

    left = sorted(glob.glob(str(DATA / "opencv_stereo_chessboard" / "left*.jpg")))
    right = sorted(glob.glob(str(DATA / "opencv_stereo_chessboard" / "right*.jpg")))
    ours = vgjax.calibrate.chessboard([left, right], board=(9, 6), square=30.0, refine="vgjax")
    theirs = vgjax.calibrate.chessboard([left, right], board=(9, 6), square=30.0)
    assert all(len(v) == 13 for v in ours.views)
    for a, b in zip(ours.rms + ours.stereo_rms, theirs.rms + theirs.stereo_rms):
        assert a < 0.8 * b, (a, b)
    assert abs(float(np.linalg.norm(np.asarray(ours.cameras[1].center))) - 100.0) < 0.5
    with pytest.raises(vgjax.InputError, match="refine"):
        vgjax.calibrate.chessboard(left, refine="sharp")
