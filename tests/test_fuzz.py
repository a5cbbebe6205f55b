"""Fuzzing the file readers and parsers: mutated headers and truncated bodies give a
``vgjax.InputError`` (usually its ``FileFormatError``) or a valid object, never another
exception. Bounded: a few dozen examples each, on small files."""

import json
import os
import tempfile
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, given, settings, strategies as st

import vgjax
from vgjax import io
from vgjax.errors import InputError
from vgjax.project import load_project
from vgjax.tracking import Tracks

from helpers import DATA, stereo_cameras

BEAM = DATA / "pyidi_beam_video"
CINE = (BEAM / "data_small_cine.cine").read_bytes()[:200_000]  # header, offsets, first images
CIH = (BEAM / "data_showcase.cih").read_bytes()
MRAW = (BEAM / "data_showcase.mraw").read_bytes()[:40_000]  # 1 frame and a bit of the next
# VGJAX_FUZZ_EXAMPLES=1000 pytest tests/test_fuzz.py fuzzes harder than the default suite does.
FUZZ = settings(max_examples=int(os.environ.get("VGJAX_FUZZ_EXAMPLES", 40)), deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


def mutated(blob: bytes, data, region: int) -> bytes:
    """Flip up to 8 bytes in the first ``region`` bytes, maybe truncate."""
    b = bytearray(blob)
    for _ in range(data.draw(st.integers(0, 8))):
        b[data.draw(st.integers(0, min(region, len(b)) - 1))] = data.draw(st.integers(0, 255))
    if data.draw(st.booleans()):
        b = b[: data.draw(st.integers(0, len(b)))]
    return bytes(b)


def opens_or_says_why(path):
    try:
        video = io.open_video(path)
    except InputError:
        return
    if len(video):  # a header that still parses must give frames or a clear error
        try:
            frame = video[len(video) - 1]
            assert frame.shape == video.shape
        except InputError:
            pass


@FUZZ
@given(data=st.data())
def test_fuzz_cine(data):
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "clip.cine"
        path.write_bytes(mutated(CINE, data, 2048))
        opens_or_says_why(path)


@FUZZ
@given(data=st.data())
def test_fuzz_photron(data):
    with tempfile.TemporaryDirectory() as tmp:
        text = bytearray(CIH)
        lines = text.split(b"\n")
        for _ in range(data.draw(st.integers(0, 4))):  # garble header values: digits, empty, huge
            i = data.draw(st.integers(0, len(lines) - 1))
            if b" : " in lines[i]:
                key = lines[i].split(b" : ")[0]
                lines[i] = key + b" : " + data.draw(st.sampled_from([b"", b"0", b"-5", b"x", b"99999999999", b"1e3"]))
        (Path(tmp) / "clip.cih").write_bytes(b"\n".join(lines))
        (Path(tmp) / "clip.mraw").write_bytes(mutated(MRAW, data, 64))
        opens_or_says_why(Path(tmp) / "clip.cih")


@FUZZ
@given(data=st.data())
def test_fuzz_cameras_file(data):
    blob = json.dumps({"cameras": [c.to_dict() for c in stereo_cameras()]}).encode()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "cams.json"
        path.write_bytes(mutated(blob, data, len(blob)))
        try:
            cams = vgjax.load_cameras(path)
        except InputError:
            return
        assert all(isinstance(c, vgjax.Camera) for c in cams)


TOML = b'''output = "out"
[calibration]
cameras = "cams.json"
[tracking]
videos = ["a.cih", "b.cih"]
half_window = 5
[identification]
joint = true
'''


@FUZZ
@given(data=st.data())
def test_fuzz_project_file(data):
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "p.toml"
        path.write_bytes(mutated(TOML, data, len(TOML)))
        try:
            config = load_project(path)
        except InputError:
            return
        assert config["tracking"]["videos"]


@FUZZ
@given(data=st.data())
def test_fuzz_tracks_and_results_files(data, tmp_path_factory):
    folder = tmp_path_factory.mktemp("files")
    tracks = Tracks(uv=np.zeros((2, 3, 4, 2)), quality=np.ones((2, 3, 4)), times=np.arange(3) / 10.0, fs=10.0)
    tracks.save(folder / "t.npz")
    blob = (folder / "t.npz").read_bytes()
    (folder / "t.npz").write_bytes(mutated(blob, data, len(blob)))
    try:
        Tracks.load(folder / "t.npz")
    except InputError:
        pass
    modes = vgjax.Modes(frequency=np.array([1.0]), damping=np.array([0.01]), shapes=np.ones((1, 4, 3)) + 0j,
                        emac=np.ones(1), mpc=np.ones(1))
    res = vgjax.Results(method="two-stage", modes=modes, fs=10.0, X0=np.zeros((4, 3)))
    json_path, _ = res.save(folder / "r")
    text = json_path.read_bytes()
    json_path.write_bytes(mutated(text, data, len(text)))
    try:
        back = vgjax.Results.load(json_path)
        assert back.n_modes == 1
    except InputError:
        pass
