"""Video readers on pyidi's real Photron and Phantom recordings, and on files written here."""

import shutil

import cv2
import numpy as np
import pytest
from helpers import DATA

from vgjax import io
from vgjax.errors import FileFormatError, InputError

BEAM = DATA / "pyidi_beam_video"


def _pack(values, bits):
    """Reference big-endian bit packing (bit by bit), independent of the reader's unpacking."""
    b = ((values[:, None].astype(np.uint32) >> np.arange(bits - 1, -1, -1)) & 1).astype(np.uint8)
    return np.packbits(b.ravel())


def test_photron_mraw_real_file():
    v = io.open_video(BEAM / "data_showcase.cih")
    assert len(v) == 75 and v.shape == (40, 640) and v.dtype == np.uint8
    assert v.fs == pytest.approx(15000 / 100)  # record rate / save step: the stored frames' rate
    raw = np.fromfile(BEAM / "data_showcase.mraw", np.uint8).reshape(75, 40, 640)
    np.testing.assert_array_equal(v[0], raw[0])
    np.testing.assert_array_equal(v[10:20:3], raw[10:20:3])
    np.testing.assert_array_equal(v[-1], raw[-1])
    np.testing.assert_allclose(np.diff(v.times), 1 / 150)
    assert io.open_video(BEAM / "data_showcase.mraw").shape == (40, 640)  # the header is found
    chunks = list(v.chunks(32))
    assert [a for a, _ in chunks] == [0, 32, 64] and sum(len(c) for _, c in chunks) == 75
    region = (slice(5, 30), slice(100, 400, 2))  # only that part of each frame, read frame by frame
    in_memory = io.ArrayVideo(raw, 150.0)
    for video in (v, in_memory):
        parts = list(video.chunks(32, 3, 70, region=region))
        assert [a for a, _ in parts] == [3, 35, 67]
        np.testing.assert_array_equal(np.concatenate([c for _, c in parts]), raw[3:70, 5:30, 100:400:2])
    part = next(in_memory.chunks(8, region=region))[1]
    part[...] = 0  # a copy: the frames in memory are not written
    assert raw[:8, 5:30, 100:400:2].any()


def test_phantom_cine_real_file():
    with pytest.warns(UserWarning, match=r"time stamps of images \[234\]"):  # the clip's last stamp is corrupt
        v = io.open_video(BEAM / "data_small_cine.cine")
    assert len(v) == 235 and v.shape == (32, 256) and v.bit_depth == 10
    assert v.fs == pytest.approx(100.0)
    np.testing.assert_allclose(np.diff(v.times), 0.01, atol=1e-6)  # from the file's time stamps
    stamps = np.array([0.0, 0.01, 0.02, 0.05, 0.06])  # frames 3 and 4 dropped: the gap stays
    np.testing.assert_allclose(io._checked_times(stamps, "x"), stamps)
    frames = v[:20]
    assert frames.max() < 1024 and frames.std() > 10  # 10-bit values, an image with contrast
    # consecutive frames of a recording are similar, unrelated frames are not identical
    assert np.abs(frames[1].astype(float) - frames[0]).mean() < 0.2 * frames[0].std()
    # unpacked a block at a time (io.DECODE_BLOCK) or one by one: the same frames
    np.testing.assert_array_equal(np.stack([v[i] for i in range(0, len(v), 7)]), v[:][::7])


@pytest.mark.parametrize("bits", [10, 12])
def test_packed_unpacking_matches_bitwise_reference(bits):
    values = np.random.default_rng(bits).integers(0, 2**bits, 4 * 60).astype(np.uint16)
    np.testing.assert_array_equal(io._unpack(_pack(values, bits), bits), values)


@pytest.mark.parametrize("bits", [12, 16])
def test_photron_mraw_12_and_16_bit(tmp_path, bits, monkeypatch):
    """Packed frames read whole, one by one, by index and as chunks of a region agree, over
    more frames than the readers unpack at a time (io.DECODE_BLOCK, fewer for large frames:
    io.DECODE_BLOCK_BYTES)."""
    rng = np.random.default_rng(0)
    n = 2 * io.DECODE_BLOCK + 5
    frames = rng.integers(0, 2**12, (n, 6, 8)).astype(np.uint16)
    header = (BEAM / "data_showcase.cih").read_text(encoding="latin-1")
    header = (header.replace("Total Frame : 75", f"Total Frame : {n}").replace("Image Width : 640", "Image Width : 8")
              .replace("Image Height : 40", "Image Height : 6").replace("Color Bit : 8", f"Color Bit : {bits}"))
    (tmp_path / "rec.cih").write_text(header, encoding="latin-1")
    data = _pack(frames.ravel(), 12) if bits == 12 else frames.astype(">u2").tobytes()
    (tmp_path / "rec.mraw").write_bytes(bytes(data))
    v = io.open_video(tmp_path / "rec.cih")
    np.testing.assert_array_equal(v[:], frames)
    np.testing.assert_array_equal(np.stack([v[i] for i in range(n)]), frames)
    np.testing.assert_array_equal(v[[n - 1, 3, 40]], frames[[n - 1, 3, 40]])
    region = (slice(1, 5), slice(2, 7))
    chunks = list(v.chunks(30, 2, n - 1, region=region))
    assert [a for a, _ in chunks] == [2, 32, 62]
    np.testing.assert_array_equal(np.concatenate([c for _, c in chunks]), frames[2:n - 1, 1:5, 2:7])
    assert io._block_frames((4096, 4096), np.uint16) == 1 and io._block_frames((32, 256), np.uint16) == io.DECODE_BLOCK
    monkeypatch.setattr(io, "DECODE_BLOCK_BYTES", 3 * frames[0].nbytes)  # blocks of 3 frames
    np.testing.assert_array_equal(v[:], frames)
    np.testing.assert_array_equal(np.concatenate([c for _, c in v.chunks(30, 2, n - 1, region=region)]),
                                  frames[2:n - 1, 1:5, 2:7])


def test_truncated_and_corrupt_files(tmp_path):
    shutil.copy(BEAM / "data_showcase.cih", tmp_path / "cut.cih")
    (tmp_path / "cut.mraw").write_bytes((BEAM / "data_showcase.mraw").read_bytes()[:100_000])
    with pytest.raises(FileFormatError, match=r"cut.mraw: truncated.*3 whole frames.*75"):
        io.open_video(tmp_path / "cut.cih")
    (tmp_path / "bad.cih").write_text("hello\n")
    with pytest.raises(FileFormatError, match="bad.cih: not a Photron"):
        io.open_video(tmp_path / "bad.cih")
    shutil.copy(BEAM / "data_showcase.cih", tmp_path / "alone.cih")
    with pytest.raises(FileFormatError, match="alone.mraw is missing"):
        io.open_video(tmp_path / "alone.cih")
    (tmp_path / "x.mraw").write_bytes(b"\0" * 10)
    with pytest.raises(FileFormatError, match="no .cih or .cihx header"):
        io.open_video(tmp_path / "x.mraw")
    cine = (BEAM / "data_small_cine.cine").read_bytes()
    (tmp_path / "cut.cine").write_bytes(cine[: len(cine) // 2])
    with pytest.raises(FileFormatError, match=r"cut.cine: truncated: image \d+ of 235"):
        io.open_video(tmp_path / "cut.cine")
    (tmp_path / "notcine.cine").write_bytes(b"XX" + cine[2:100])
    with pytest.raises(FileFormatError, match="not a Phantom .cine"):
        io.open_video(tmp_path / "notcine.cine")
    with pytest.raises(FileFormatError, match="no such file"):
        io.open_video(tmp_path / "missing.cine")
    (tmp_path / "clip.xyz").write_bytes(b"1")
    with pytest.raises(FileFormatError, match="unknown video format"):
        io.open_video(tmp_path / "clip.xyz")


def test_image_sequence_and_video_file(tmp_path):
    rng = np.random.default_rng(0)
    frames = (rng.uniform(0, 255, (5, 24, 32))).astype(np.uint8)
    folder = tmp_path / "seq"
    folder.mkdir()
    for i, f in enumerate(frames):
        cv2.imwrite(str(folder / f"f{i:03d}.png"), f)
    with pytest.raises(InputError, match="fs="):
        io.open_video(folder)
    v = io.open_video(folder, fs=500)
    assert len(v) == 5 and v.fs == 500
    np.testing.assert_array_equal(v[:], frames)
    np.testing.assert_array_equal(io.open_video(str(folder / "f*.png"), fs=500)[[4, 0]], frames[[4, 0]])
    with pytest.raises(FileFormatError, match="no images"):
        io.open_video(str(folder / "none*.png"), fs=1)
    # an ordinary video file through OpenCV (lossy codec: compare loosely)
    path = tmp_path / "clip.avi"
    smooth = np.stack([cv2.GaussianBlur(np.roll(frames[0], i, axis=1), (0, 0), 2) for i in range(12)])
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 240.0, (32, 24), isColor=False)
    for f in smooth:
        writer.write(f)
    writer.release()
    v = io.open_video(path)
    assert len(v) == 12 and v.fs == pytest.approx(240.0) and v.shape == (24, 32)
    assert np.abs(v[7].astype(float) - smooth[7]).mean() < 4
    assert np.abs(v[3].astype(float) - smooth[3]).mean() < 4  # random access after a later frame
    (tmp_path / "broken.avi").write_bytes(b"RIFF0000AVI junk")
    with pytest.raises(FileFormatError, match="broken.avi"):
        io.open_video(tmp_path / "broken.avi")


def _columns(path, fs=100.0, n=64, sep=",", header=True, bad=None):
    """A signals file of a time column and two channels at ``fs``; ``bad``: a cell's text."""
    t = np.arange(n) / fs
    y = np.c_[np.sin(2 * np.pi * 3 * t), np.cos(2 * np.pi * 5 * t)]
    rows = [[f"{v:.9g}" for v in (t[k], *y[k])] for k in range(n)]
    if bad is not None:
        rows[5][2] = bad
    lines = ([sep.join(["t", "a", "b"])] if header else []) + [sep.join(r) for r in rows]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_load_signals_says_what_it_cannot_read_right(tmp_path):
    from vgjax.errors import FileFormatError, InputError
    from vgjax.io import load_signals

    path = _columns(tmp_path / "acc.csv")
    assert load_signals(path, fs=100.0)[1] == 100.0  # --fs agreeing with the time column
    with pytest.raises(InputError, match=r"fs = 1000 Hz.*time column.*100 Hz"):
        load_signals(path, fs=1000.0)  # 10x the time column's rate
    np.savez(tmp_path / "acc.npz", y=np.zeros((64, 2)), fs=100.0)
    with pytest.raises(InputError, match=r"fs = 10 Hz.*100 Hz"):
        load_signals(tmp_path / "acc.npz", fs=10.0)
    for cell in ("inf", "-Infinity"):
        with pytest.raises(InputError, match=r"acc_inf.csv.*row 7, column 'b'.*Inf"):
            load_signals(_columns(tmp_path / "acc_inf.csv", bad=cell))
    np.savez(tmp_path / "inf.npz", y=np.r_[np.zeros((63, 2)), [[np.inf, 0.0]]], fs=100.0)
    with pytest.raises(InputError, match=r"inf.npz.*Inf"):
        load_signals(tmp_path / "inf.npz")
    binary = tmp_path / "binary.csv"
    binary.write_bytes(bytes(range(256)) * 8)
    with pytest.raises(FileFormatError, match=r"binary.csv.*not a text file"):
        load_signals(binary)
    for suffix, sep in ((".txt", " "), (".asc", "\t"), (".txt", ";")):
        y, fs, names = load_signals(_columns(tmp_path / f"acc{suffix}", sep=sep))
        assert y.shape == (64, 2) and fs == pytest.approx(100.0) and names == ["a", "b"]
    y, fs, names = load_signals(_columns(tmp_path / "plain.asc", sep="  ", header=False), fs=50.0)
    assert y.shape == (64, 3) and names == ["ch0", "ch1", "ch2"]
    (tmp_path / "acc.dat").write_text("1\n")
    with pytest.raises(InputError, match=r"\.csv.*\.txt.*\.asc.*\.npz"):
        load_signals(tmp_path / "acc.dat")


def test_inf_in_signals_is_an_input_error_on_the_era_only_path(tmp_path):
    from vgjax.errors import InputError
    from vgjax.project import identify_signals

    y = np.sin(np.arange(400)[:, None] * np.array([0.3, 0.5]))
    y[100, 1] = np.inf
    with pytest.raises(InputError, match="Inf"):
        identify_signals(y, 50.0, joint=False)
