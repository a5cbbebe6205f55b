import json
import subprocess
import sys

import vgjax
import vgjax.cli


def test_demo_writes_results(tmp_path, capsys):
    out = tmp_path / "demo"
    assert vgjax.cli.main(["demo", "--out", str(out), "--duration", "20"]) == 0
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


def test_demo_from_images(tmp_path, capsys):
    """Calibration on rendered board views, rendered frames, detection, matching, tracking, both fits."""
    out = tmp_path / "demo"
    assert vgjax.cli.main(["demo", "--from-images", "--out", str(out), "--duration", "3"]) == 0
    text = capsys.readouterr().out
    assert "[7/7]" in text and "18 targets matched" in text and "baseline 800." in text
    cams = vgjax.load_cameras(out / "cameras.json")
    assert len(cams) == 2 and len(list((out / "board_views").glob("*.png"))) == 24
    tracks = vgjax.track.Tracks.load(out / "tracks.npz")
    assert tracks.uv.shape == (2, 450, 18, 2) and not (out / "tracks.checkpoint.npz").exists()
    joint = vgjax.Results.load(out / "joint.json")
    assert joint.n_modes >= 2 and joint.settings["from_images"]
