"""Tracking rendered targets through image sequences read by vgjax.io."""

import cv2
import numpy as np
import pytest

from vgjax import io, simulate, tracking
from vgjax.errors import FileFormatError, InputError

T, FS = 40, 150.0
BASE = np.array([[30.0, 40.0], [70.0, 64.0], [100.0, 90.0]])


def _motion(shift=(0.0, 0.0)):
    t = np.arange(T) / FS
    return BASE[None] + np.asarray(shift) + 1.5 * np.sin(2 * np.pi * 2.0 * t)[:, None, None] * np.array([1.0, 0.4])


def _write_sequence(folder, truth, occlude=None):
    folder.mkdir()
    for k in range(T):
        img = simulate.render_corners((128, 128), truth[k], angles=0.3, noise=1.0, radius_px=8.0, seed=k)
        if occlude is not None and occlude[0] <= k < occlude[1]:
            u, v = np.round(truth[k, 1]).astype(int)
            img[v - 9:v + 10, u - 9:u + 10] = 100.0  # target 1 covered: flat grey
        cv2.imwrite(str(folder / f"f{k:03d}.png"), np.clip(img * 200, 0, 65535).astype(np.uint16))
    return io.open_video(folder, fs=FS)


def test_tracks_two_cameras_with_an_occlusion(tmp_path):
    truth = np.stack([_motion(), _motion((3.2, -1.7))])
    videos = [_write_sequence(tmp_path / "cam0", truth[0], occlude=(12, 20)), _write_sequence(tmp_path / "cam1", truth[1])]
    done = []
    tracks = tracking.track(videos, np.round(truth[:, 0]), chunk=16, progress=lambda i, n: done.append((i, n)))
    assert tracks.uv.shape == (2, T, 3, 2) and tracks.quality.shape == (2, T, 3)
    lost = np.isnan(tracks.uv[..., 0])
    assert lost[0, 12:20, 1].all() and lost.sum() == 8  # occluded frames only; re-acquired after
    err = tracks.uv - truth
    assert np.sqrt(np.nanmean(np.sum(err**2, -1))) < 0.03
    assert np.nanmin(tracks.quality) > 20
    np.testing.assert_allclose(tracks.times, np.arange(T) / FS)
    assert done[-1] == (2 * T, 2 * T)
    tracks.save(tmp_path / "tracks.npz")
    back = tracking.Tracks.load(tmp_path / "tracks.npz")
    np.testing.assert_array_equal(back.uv, tracks.uv)
    assert back.fs == FS


def test_track_input_errors(tmp_path):
    video = _write_sequence(tmp_path / "cam", _motion())
    with pytest.raises(InputError, match="uv0 must be"):
        tracking.track([video, video], np.zeros((3, 2)))
    with pytest.raises(InputError, match="outside"):
        tracking.track(video, [[500.0, 10.0]])
    with pytest.raises(InputError, match="kind"):
        tracking.track(video, BASE, kind="blob")
    with pytest.raises(InputError, match="Video"):
        tracking.track(["not a video"], BASE)
    (tmp_path / "bad.npz").write_bytes(b"junk")
    with pytest.raises(FileFormatError, match="bad.npz"):
        tracking.Tracks.load(tmp_path / "bad.npz")


def test_dropped_frames_go_back_on_the_time_grid():
    T_, P = 10, 3
    uv = np.arange(2 * T_ * P * 2, dtype=float).reshape(2, T_, P, 2)
    keep = np.array([0, 1, 2, 4, 5, 6, 7, 9])  # frames 3 and 8 dropped by the camera
    tracks = tracking.Tracks(uv=uv[:, keep], quality=np.ones((2, len(keep), P)), times=keep / FS, fs=FS)
    np.testing.assert_array_equal(tracks.dropped_frames, [3, 8])
    reg = tracks.regularized()
    assert reg.uv.shape == (2, T_, P, 2)
    np.testing.assert_array_equal(reg.uv[:, keep], uv[:, keep])
    assert np.isnan(reg.uv[:, [3, 8]]).all()
    np.testing.assert_allclose(reg.times, np.arange(T_) / FS)
    assert tracks.regularized().regularized() is not tracks and reg.regularized() is reg
    bad = tracking.Tracks(uv=uv[:, :3], quality=np.ones((2, 3, P)), times=np.array([0.0, 1.4, 3.0]) / FS, fs=FS)
    with pytest.raises(InputError, match="grid"):
        bad.regularized()


def test_interrupted_tracking_resumes_from_the_last_chunk(tmp_path):
    truth = np.stack([_motion(), _motion((3.2, -1.7))])
    videos = [_write_sequence(tmp_path / "cam0", truth[0]), _write_sequence(tmp_path / "cam1", truth[1])]
    full = tracking.track(videos, np.round(truth[:, 0]), chunk=16)
    checkpoint = tmp_path / "tracking.ckpt.npz"

    class Interrupt(Exception):
        pass

    def stop_after(limit):
        def progress(done, total):
            if done >= limit:
                raise Interrupt
        return progress

    with pytest.raises(Interrupt):  # stopped in camera 1, after two of its chunks
        tracking.track(videos, np.round(truth[:, 0]), chunk=16, checkpoint=checkpoint, progress=stop_after(T + 32))
    assert checkpoint.exists()
    seen = []
    resumed = tracking.track(videos, np.round(truth[:, 0]), chunk=16, checkpoint=checkpoint,
                          progress=lambda d, n: seen.append(d))
    assert seen[0] == T + 32 + 8  # the first call after resuming reports camera 1's third chunk (8 frames)
    np.testing.assert_array_equal(resumed.uv, full.uv)
    assert not checkpoint.exists()
    with pytest.raises(Interrupt):
        tracking.track(videos, np.round(truth[:, 0]), chunk=16, checkpoint=checkpoint, progress=stop_after(16))
    with pytest.raises(InputError, match="another tracking run"):
        tracking.track(videos, np.round(truth[:, 0]), chunk=8, checkpoint=checkpoint)


def test_old_module_names_work_for_one_release_with_a_deprecation_warning():
    import importlib
    import sys

    import vgjax

    for name in ("track", "subsets", "detect"):
        sys.modules.pop(f"vgjax.{name}", None)
        with pytest.warns(DeprecationWarning, match=f"vgjax.{name} is deprecated"):
            old = importlib.import_module(f"vgjax.{name}")
        assert set(old.__all__) <= set(dir(old))
    assert vgjax.track.track is vgjax.tracking.track and vgjax.track.Tracks is vgjax.tracking.Tracks
    assert vgjax.subsets.match_subsets is vgjax.tracking.match_subsets
    assert vgjax.detect.harris is vgjax.tracking.detect.harris


def test_quality_is_read_by_what_it_is():
    from vgjax.tracking import Tracks

    quality = np.full((1, 3, 2), 0.9)
    targets = Tracks(uv=np.zeros((1, 3, 2, 2)), quality=quality, times=np.arange(3.0), fs=1.0)
    points = Tracks(uv=np.zeros((1, 3, 2, 2)), quality=quality, times=np.arange(3.0), fs=1.0,
                    std=np.full((1, 3, 2, 2), 0.01))
    assert targets.contrast_to_noise is quality and targets.zncc is None
    assert points.zncc is quality and points.contrast_to_noise is None
