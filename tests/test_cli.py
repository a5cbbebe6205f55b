import json
import subprocess
import sys

import pytest

import vgjax
import vgjax.cli


@pytest.mark.slow
def test_demo_writes_results(tmp_path, capsys):
    out = tmp_path / "demo"
    assert vgjax.cli.main(["demo", "--out", str(out), "--duration", "5"]) == 0
    text = capsys.readouterr().out
    assert "2-stage" in text and "joint" in text and "[5/5]" in text
    doc = json.loads((out / "comparison.json").read_text())
    assert len(doc["table"]) == 5 and "joint_damping_ratio" in doc["table"][0]
    joint = vgjax.Results.load(out / "joint.json")
    assert joint.method == "joint" and joint.n_modes == 5
    assert vgjax.Results.load(out / "two_stage.json").method == "two-stage"
    for name in ("displacement_point4.png", "stabilization.png", "mode_shapes.png", "auto_mac.png",
                 "mac_two_stage_vs_joint.png", "two_stage_vs_joint.png", "mode_1.gif", "mode_5.gif",
                 "modes.uff", "joint.csv", "two_stage.csv", "joint.npz"):
        assert (out / name).stat().st_size > 300, name
    assert not list(out.glob(".*"))


def test_user_error_one_line_exit_2(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    proc = subprocess.run([sys.executable, "-m", "vgjax.cli", "demo", "--out", str(blocker)],
                          capture_output=True, text=True)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "--out" in proc.stderr
    proc = subprocess.run([sys.executable, "-m", "vgjax.cli", "demo", "--duration", "-1"],
                          capture_output=True, text=True)
    assert proc.returncode == 2 and proc.stderr.startswith("vgjax: error:")


def test_calibrate_command(tmp_path, capsys):
    from helpers import DATA

    folder = DATA / "opencv_stereo_chessboard"
    out = tmp_path / "cams.json"
    argv = ["calibrate", str(folder / "left*.jpg"), str(folder / "right*.jpg"), "--square", "3cm", "-o", str(out)]
    assert vgjax.cli.main(argv) == 0
    text = capsys.readouterr().out
    assert "camera 1" in text and "baseline 100." in text
    cams = vgjax.load_cameras(out)
    assert len(cams) == 2 and cams[1].image_size == (640, 480)
    assert vgjax.cli.main(["calibrate", str(folder / "left*.jpg"), "--square", "thirty", "-o", str(out)]) == 2
    assert "--square" in capsys.readouterr().err


@pytest.mark.slow
def test_demo_from_images(tmp_path, capsys):
    """Calibration on rendered board views, rendered frames, detection, matching, tracking, both fits."""
    out = tmp_path / "demo"
    assert vgjax.cli.main(["demo", "--from-images", "--out", str(out), "--duration", "3"]) == 0
    text = capsys.readouterr().out
    assert "[7/7]" in text and "18 targets matched" in text and "baseline 800." in text
    cams = vgjax.load_cameras(out / "cameras.json")
    assert len(cams) == 2 and len(list((out / "board_views").glob("*.png"))) == 24
    tracks = vgjax.tracking.Tracks.load(out / "tracks.npz")
    assert tracks.uv.shape == (2, 450, 18, 2) and not (out / "tracks.checkpoint.npz").exists()
    joint = vgjax.Results.load(out / "joint.json")
    assert joint.n_modes >= 2 and joint.settings["from_images"]


def _cli(*argv, cwd=None):
    return subprocess.run([sys.executable, "-m", "vgjax.cli", *argv], capture_output=True, text=True, cwd=cwd)


def _main_in_process(capsys, *argv):
    """``vgjax.cli.main(argv)``'s exit status (argparse's errors exit) and its stderr."""
    capsys.readouterr()
    try:
        code = vgjax.cli.main(list(argv))
    except SystemExit as exc:
        code = exc.code
    return code, capsys.readouterr().err


def test_cli_failures_are_one_line_exit_2_before_any_work(tmp_path, capsys):
    """Each user error: one line on stderr, exit 2, and nothing written."""
    import numpy as np

    from helpers import DATA

    folder = DATA / "opencv_stereo_chessboard"
    corrupt = tmp_path / "clip.mp4"
    corrupt.write_bytes(b"\x00\x00\x00\x18ftypmp42" + bytes(300))
    cases = [
        (("demo", "--duration", "1", "--out", str(tmp_path / "d")), "--duration must be at least"),
        (("calibrate", str(folder / "left*.jpg"), "-o", str(tmp_path / "missing" / "c.json")), "does not exist"),
        (("track", str(corrupt), "--max-targets", "-1", "-o", str(tmp_path / "t.npz")), "--max-targets"),
        (("track", str(corrupt), "--kind", "dot", "-o", str(tmp_path / "t.npz")), "--points"),
        (("track", str(corrupt), "--fs", "100", "-o", str(tmp_path / "t.npz")), "clip.mp4"),
        (("track", str(folder), "-o", str(tmp_path / "t.npz")), "vgjax track --fs HZ"),  # flags, not fs=
        (("track", str(corrupt), "--method", "sof", "--warp", "affine", "-o", str(tmp_path / "t.npz")),
         "--warp is a setting of method 'lk'"),  # every option reachable, named as the flag
        (("track", str(corrupt), "--half-window", "7", "--method", "lk", "-o", str(tmp_path / "t.npz")),
         "--half-window is a setting of method 'targets'"),
        (("demo", "--duration", "x"), "invalid float value"),
        (("frobnicate",), "invalid choice"),
    ]
    for argv, expected in cases:  # in this process (a CLI process costs seconds of imports): main's status
        code, err = _main_in_process(capsys, *argv)
        assert code == 2, (argv, err)
        assert err.startswith("vgjax: error:") and err.count("\n") == 1, (argv, err)
        assert expected in err, (argv, err)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["clip.mp4"]
    proc = _cli("demo", "--duration", "1", "--debug")  # a real process: --debug after the command, exit status 2
    assert proc.returncode == 2 and "Traceback" in proc.stderr
    # a record in which two-stage finds no modes: an error before any result file is written
    tracks = vgjax.tracking.Tracks(uv=np.random.default_rng(0).normal(300, 0.1, (2, 400, 6, 2)),
                                quality=np.ones((2, 400, 6)), times=np.arange(400) / 150.0, fs=150.0)
    tracks.save(tmp_path / "noise.npz")
    vgjax.save_cameras(tmp_path / "cams.json", vgjax.simulate.antenna(duration=1.0, n_targets=6).cameras)
    code, err = _main_in_process(capsys, "identify", str(tmp_path / "noise.npz"), "--cameras",
                                 str(tmp_path / "cams.json"), "--out", str(tmp_path / "res"))
    assert code == 2 and "found no modes" in err, err
    assert not (tmp_path / "res").exists() or not any((tmp_path / "res").iterdir())


def test_project_start_beyond_the_video_is_an_input_error(tmp_path):
    from vgjax import project

    ex = vgjax.simulate.antenna(noise_px=0.0, duration=0.2, n_targets=4)
    folder = tmp_path / "frames"
    folder.mkdir()
    import cv2

    video = vgjax.simulate.render(ex, 0, bit_depth=8, background=40, contrast=200)
    for i in range(len(video)):
        cv2.imwrite(str(folder / f"f{i:03d}.png"), video[i])
    try:
        project.track_videos([folder], fs=150.0, start=100000, progress=False)
    except vgjax.InputError as exc:
        assert "start must be a frame index in [0, 30)" in str(exc)
    else:
        raise AssertionError("start beyond the video was accepted")


def test_demo_table_pairs_by_frequency_and_shape_and_says_not_converged(capsys):
    """The issue's case: two-stage missed mode 1, the joint fit ran mode 4 to 0.210001 Hz and
    did not converge. The table must not pair by position."""
    import types

    import numpy as np

    truth = vgjax.simulate.antenna(duration=1.0).truth
    modes = truth.modes.select(np.array([1, 2, 3, 4]))
    shapes = np.asarray(modes.shapes)
    fitted = vgjax.Modes(frequency=np.array([1.07, 1.26, 0.210001, 2.39]), damping=np.array([0.0014, 0.0, 0.003, 0.0026]),
                         shapes=shapes, emac=np.ones(4), mpc=np.ones(4), frequency_std=np.full(4, 1e-5),
                         damping_std=np.full(4, 1e-5))
    fit = types.SimpleNamespace(modes=fitted, converged=False, n_steps=200)
    rows = vgjax.cli._demo_table(truth, truth.modes, modes, fit)
    lines = capsys.readouterr().out.splitlines()
    row = {int(line.split("|")[0]): line for line in lines if line.strip()[:1].isdigit()}
    assert row[1].count("not identified") == 4  # mode 1: neither method (the joint 0.21 Hz has mode 4's shape)
    assert row[4].count("not identified") == 2 and "2.21003" not in row[4]  # two-stage has it, the joint fit lost it
    assert rows[0]["two_stage_frequency_hz"] is None and rows[3]["joint_frequency_hz"] is None
    assert rows[3]["two_stage_frequency_hz"] == float(modes.frequency[2])
    assert any("joint also has 0.2100 Hz" in line for line in lines)
    assert any("NOT CONVERGED" in line and "200 steps" in line for line in lines)
    assert "joint*" in lines[2]


def test_track_says_where_the_frame_rate_comes_from(tmp_path, capsys):
    """A container's rate (an mp4 saying 29.97 fps for a 600 fps clip) is printed before
    tracking, and --fs says it overrides the file's rate."""
    import cv2
    import numpy as np

    from vgjax.cli import main

    path = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 29.97, (32, 24), isColor=False)
    for _ in range(10):
        writer.write(np.full((24, 32), 128, np.uint8))
    writer.release()
    assert main(["track", str(path), "-o", str(tmp_path / "t.npz"), "--quiet"]) == 2  # blank: no targets
    out = capsys.readouterr().out
    assert "clip.avi: 10 frames of 32x24 px at 29.97 fps from the video's container" in out and "--fs" in out
    assert main(["track", str(path), "--fs", "600", "-o", str(tmp_path / "t.npz"), "--quiet"]) == 2
    assert "at 600 fps as given" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main(["track", "--help"])
    assert "for a video file it overrides the rate the file states" in " ".join(capsys.readouterr().out.split())
