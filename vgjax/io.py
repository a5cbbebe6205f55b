"""Frames from high-speed recordings: lazy, sliceable, with the frame rate from the file.

:func:`open_video` returns a :class:`Video`: ``len(video)`` frames, ``video[i]`` an
``(H, W)`` array (``video[a:b]`` an ``(n, H, W)`` stack), ``video.fs`` the frame rate of
the frames as stored (Hz), ``video.times`` their times (s, from the first frame). Nothing
is read until a frame is asked for: raw formats are memory-mapped, others decoded on
demand, so long recordings never sit in memory whole.

Formats: Photron ``.cih``/``.cihx`` + ``.mraw`` (8, 12-bit packed and 16-bit), Phantom
``.cine`` (8/16-bit and 10/12-bit packed, monochrome, uncompressed), image sequences (a
folder or a glob of png/tif/jpg/bmp), and video files through OpenCV (mp4, avi, ...).

:func:`load_signals` reads channels that are not video (accelerometers, strain gauges)
from ``.csv`` or ``.npz`` files of columns.
"""

from __future__ import annotations

import abc
import glob
import os
import struct
import warnings
import xml.etree.ElementTree as ET
from pathlib import Path

import cv2
import numpy as np

from vgjax.errors import FileFormatError, InputError

__all__ = ["Video", "ArrayVideo", "open_video", "image_files", "is_image_sequence", "load_signals"]

_IMAGE_SUFFIXES = {".png", ".tif", ".tiff", ".jpg", ".jpeg", ".bmp", ".pgm"}
_VIDEO_SUFFIXES = {".mp4", ".avi", ".mov", ".mkv", ".m4v", ".wmv", ".mpg", ".mpeg"}


#: Frames that the Photron and Phantom readers read and unpack at a time, and
#: that :meth:`Video.chunks` reads at a time where it keeps only a region of them (a block
#: at once is far faster than frame by frame), at most :data:`DECODE_BLOCK_BYTES` of frames.
DECODE_BLOCK = 32
#: The bound on a block's whole frames, bytes (large frames: fewer at a time).
DECODE_BLOCK_BYTES = 32 * 2**20


def _block_frames(shape, dtype) -> int:
    """Frames of ``shape`` and ``dtype`` in one block (:data:`DECODE_BLOCK`, fewer for large frames)."""
    frame_bytes = int(np.prod(shape)) * np.dtype(dtype).itemsize
    return max(1, min(DECODE_BLOCK, DECODE_BLOCK_BYTES // frame_bytes))


def _in_blocks(decode, indices, shape, dtype, block: int | None = None) -> np.ndarray:
    """``(n, *shape)`` frames ``indices`` from ``decode(block of indices)``, ``block`` at a
    time (default :func:`_block_frames` of ``shape``)."""
    indices = list(indices)
    block = _block_frames(shape, dtype) if block is None else block
    if len(indices) <= block:
        return decode(indices)
    out = np.empty((len(indices), *shape), dtype)
    for a in range(0, len(indices), block):
        out[a:a + block] = decode(indices[a:a + block])
    return out


class Video(abc.ABC):
    """A lazy sequence of monochrome frames (one subclass per file format).

    Attributes:
        path: the file (or folder / pattern) it reads.
        fs: frame rate of the stored frames, Hz (for Photron files: record rate / save step).
        shape: ``(H, W)`` of one frame, px.
        dtype: NumPy dtype of the frames.
        bit_depth: significant bits per pixel.
        meta: the header fields as read (format-specific, for reference).
        rate_source: where ``fs`` comes from, in words (``"from the file's header"``,
            ``"from the video's container"``, ``"as given"``): a container's rate is often
            a playback rate, not the camera's.
    """

    path: str
    fs: float
    rate_source: str = "from the file's header"
    shape: tuple[int, int]
    dtype: np.dtype
    bit_depth: int
    meta: dict

    @abc.abstractmethod
    def __len__(self) -> int:
        """Number of frames."""

    @abc.abstractmethod
    def _frame(self, i: int) -> np.ndarray:
        """Frame ``0 <= i < len`` as an ``(H, W)`` array."""

    @property
    def times(self) -> np.ndarray:
        """``(len,)`` frame times, s, from the first frame (the file's time stamps where it
        has them, so dropped frames show as gaps; else ``i / fs``)."""
        return np.arange(len(self)) / self.fs

    def __getitem__(self, index):
        n = len(self)
        if isinstance(index, (int, np.integer)):
            i = int(index) + n if index < 0 else int(index)
            if not 0 <= i < n:
                raise IndexError(f"{self.path}: frame {index} out of range for {n} frames")
            return self._frame(i)
        if isinstance(index, slice):
            return self._frames(range(*index.indices(n)))
        idx = np.asarray(index)
        if idx.dtype.kind in "iu" and idx.ndim == 1:
            idx = np.where(idx < 0, idx + n, idx)
            if np.any((idx < 0) | (idx >= n)):
                raise IndexError(f"{self.path}: frame index out of range for {n} frames")
            return self._frames(idx.tolist())
        raise TypeError(f"frames are indexed by an int, a slice or a 1-D integer array, got {type(index).__name__}")

    def _frames(self, indices) -> np.ndarray:
        out = np.empty((len(indices), *self.shape), self.dtype)
        for k, i in enumerate(indices):
            out[k] = self._frame(i)
        return out

    def __iter__(self):
        for i in range(len(self)):
            yield self._frame(i)

    def chunks(self, size: int = 256, start: int = 0, stop: int | None = None, region=None):
        """Yield ``(first_index, frames (n, H, W))`` in chunks of ``size`` frames: streaming.

        ``region``: optional ``(rows, columns)`` slices of a frame; then each chunk holds only
        that part of its frames, ``(n, h, w)``, cut from each frame as it is read (a few
        points in a large frame need no chunk of whole frames in memory)."""
        stop = len(self) if stop is None else min(stop, len(self))
        for a in range(start, stop, size):
            indices = range(a, min(a + size, stop))
            yield a, self._frames(indices) if region is None else self._region_frames(indices, region)

    def _region_frames(self, indices, region) -> np.ndarray:
        """``(n, h, w)``: the ``region = (rows, columns)`` of each frame in ``indices``, read
        a block of whole frames at a time (:meth:`_frames`, :data:`DECODE_BLOCK`)."""
        rows, cols = region
        h, w = (len(range(*cut.indices(n))) for cut, n in zip(region, self.shape))
        return _in_blocks(lambda block: self._frames(block)[:, rows, cols], indices, (h, w), self.dtype,
                          block=_block_frames(self.shape, self.dtype))  # blocks of whole frames

    def __repr__(self) -> str:
        return (f"{type(self).__name__}({self.path!r}: {len(self)} frames of {self.shape[1]}x{self.shape[0]} px, "
                f"{self.fs:g} fps, {self.bit_depth}-bit)")


def open_video(path, *, fs: float | None = None) -> Video:
    """Open a recording as a lazy :class:`Video`.

    Args:
        path: a ``.cih``/``.cihx`` (or its ``.mraw``), a ``.cine``, a video file, an image
            folder or a glob pattern of images (sorted by name).
        fs: frame rate, Hz: required for image sequences (they carry none); for other
            formats it overrides the header's value.

    Raises:
        FileFormatError: the file is missing, truncated, corrupt or of an unsupported kind
            (the message names the file and what is wrong).
    """
    if fs is not None and not (np.isfinite(fs) and fs > 0):
        raise InputError(f"fs must be a positive frame rate in Hz, got {fs!r}")
    text = str(path)
    p = Path(text)
    if any(ch in text for ch in "*?[") and not p.exists():
        video = _ImageSequence(text, sorted(glob.glob(text)), fs)
    elif p.is_dir():
        video = _ImageSequence(text, image_files(p), fs)
    elif not p.is_file():
        raise FileFormatError(f"{text}: no such file or folder")
    else:
        suffix = p.suffix.lower()
        if suffix in (".cih", ".cihx"):
            video = _Mraw(p)
        elif suffix == ".mraw":
            headers = [p.with_suffix(s) for s in (".cihx", ".cih") if p.with_suffix(s).is_file()]
            if not headers:
                raise FileFormatError(f"{text}: no .cih or .cihx header next to it (same name); "
                                      "an .mraw holds no frame size or rate")
            video = _Mraw(headers[0])
        elif suffix == ".cine":
            video = _Cine(p)
        elif suffix in _VIDEO_SUFFIXES:
            video = _OpenCVVideo(p)
        elif suffix in _IMAGE_SUFFIXES:
            video = _ImageSequence(text, [text], fs)
        else:
            raise FileFormatError(f"{text}: unknown video format {suffix!r}; expected .cih/.cihx/.mraw, .cine, "
                                  f"an image folder or pattern, or one of {sorted(_VIDEO_SUFFIXES)}")
    if fs is not None:
        video.fs, video.rate_source = float(fs), "as given"
    return video


def is_image_sequence(path) -> bool:
    """Whether :func:`open_video` reads ``path`` as an image sequence (a folder, a glob
    pattern or one image file): the kind of recording that needs ``fs``."""
    text = str(path)
    p = Path(text)
    if any(ch in text for ch in "*?[") and not p.exists():
        return True
    return p.is_dir() or (p.is_file() and p.suffix.lower() in _IMAGE_SUFFIXES)


def image_files(folder) -> list[str]:
    """The image files (png, tif, jpg, bmp, pgm) of ``folder``, sorted by name."""
    return sorted(str(f) for f in Path(folder).iterdir() if f.suffix.lower() in _IMAGE_SUFFIXES)


# -- Photron ----------------------------------------------------------------------------

def _read_cih(path: Path) -> dict:
    """``Key : Value`` lines of a ``.cih`` header."""
    try:
        text = path.read_bytes().decode("latin-1")
    except OSError as exc:
        raise FileFormatError(f"{path}: cannot read ({exc})") from None
    if not text.startswith("#Camera Information Header"):
        raise FileFormatError(f"{path}: not a Photron .cih header (first line is not '#Camera Information Header')")
    out = {}
    for line in text.splitlines():
        key, sep, value = line.partition(":")
        if sep and not line.startswith("#"):
            out[key.strip()] = value.strip()
    return out


def _read_cihx(path: Path) -> dict:
    """The XML part of a ``.cihx`` header, flattened to the ``.cih`` key names used here."""
    raw = path.read_bytes()
    start, end = raw.find(b"<cih>"), raw.rfind(b"</cih>")
    if start < 0 or end < 0:
        raise FileFormatError(f"{path}: no <cih> XML block; not a Photron .cihx header")
    try:
        root = ET.fromstring(raw[start:end + 6].decode("utf-8", "replace"))
    except ET.ParseError as exc:
        raise FileFormatError(f"{path}: corrupt XML in the .cihx header ({exc})") from None

    def find(*names):
        for name in names:
            node = root.find(f".//{name}")
            if node is not None and node.text:
                return node.text.strip()
        return None

    fields = {"Record Rate(fps)": find("recordRate"), "Total Frame": find("totalFrame"),
              "Image Width": find("resolution/width", "width"), "Image Height": find("resolution/height", "height"),
              "Color Bit": find("colorInfo/bit", "bit"), "Color Type": find("colorInfo/type", "type"),
              "Save Step": find("saveStep", "skipFrame"), "File Format": find("fileFormat"),
              "EffectiveBit Depth": find("effectiveBit/depth")}
    return {k: v for k, v in fields.items() if v is not None}


class _Mraw(Video):
    def __init__(self, header: Path):
        cih = _read_cihx(header) if header.suffix.lower() == ".cihx" else _read_cih(header)

        def number(key, kind=int):
            if key not in cih:
                raise FileFormatError(f"{header}: header has no '{key}' entry")
            try:
                return kind(cih[key])
            except ValueError:
                raise FileFormatError(f"{header}: '{key}' is {cih[key]!r}, expected a number") from None

        width, height, n = number("Image Width"), number("Image Height"), number("Total Frame")
        bits = number("Color Bit")
        rate = number("Record Rate(fps)", float)
        try:
            step = int(cih.get("Save Step", "1") or 1)
        except ValueError:
            raise FileFormatError(f"{header}: 'Save Step' is {cih['Save Step']!r}, expected a whole number") from None
        for key, value in (("Image Width", width), ("Image Height", height), ("Total Frame", n), ("Save Step", step)):
            if value <= 0:
                raise FileFormatError(f"{header}: '{key}' is {value}, expected a positive number")
        if not (np.isfinite(rate) and rate > 0):
            raise FileFormatError(f"{header}: 'Record Rate(fps)' is {rate}, expected a positive frame rate")
        if bits == 12 and (width * height) % 2:
            raise FileFormatError(f"{header}: 12-bit frames need an even pixel count, got {width}x{height}")
        if cih.get("File Format", "MRaw").lower() not in ("mraw",):
            raise FileFormatError(f"{header}: File Format is {cih['File Format']!r}; only MRaw files are read")
        if cih.get("Color Type", "Mono").lower() not in ("mono", "0"):
            raise FileFormatError(f"{header}: colour recordings are not supported (Color Type {cih['Color Type']!r})")
        if bits not in (8, 12, 16):
            raise FileFormatError(f"{header}: Color Bit {bits} not supported (8, 12 or 16)")
        mraw = header.with_suffix(".mraw")
        if not mraw.is_file():
            raise FileFormatError(f"{header}: its frames file {mraw.name} is missing")
        frame_bytes = width * height * bits // 8
        size = mraw.stat().st_size
        if size < n * frame_bytes:
            raise FileFormatError(f"{mraw}: truncated: {size} bytes hold {size // frame_bytes} whole frames of "
                                  f"{width}x{height} at {bits} bits, the header says {n}")
        self.path, self.shape, self.meta = str(mraw), (height, width), cih
        self.fs = rate / step
        self.bit_depth = min(bits, int(cih.get("EffectiveBit Depth", bits) or bits))
        self._bits, self._n = bits, n
        if bits == 8:
            self._map = np.memmap(mraw, np.uint8, "r", shape=(n, height, width))
            self.dtype = np.dtype(np.uint8)
        elif bits == 16:
            self._map = np.memmap(mraw, ">u2", "r", shape=(n, height, width))
            self.dtype = np.dtype(np.uint16)
        else:
            self._map = np.memmap(mraw, np.uint8, "r", shape=(n, frame_bytes))
            self.dtype = np.dtype(np.uint16)

    def __len__(self):
        return self._n

    def _frame(self, i):
        return self._frames([i])[0]

    def _frames(self, indices) -> np.ndarray:
        return _in_blocks(self._decode, indices, self.shape, self.dtype)

    def _decode(self, indices) -> np.ndarray:
        raw = self._map[np.asarray(indices, dtype=np.intp)]  # one gather of the packed frames
        if self._bits == 12:
            return _unpack(raw, 12).reshape(len(raw), *self.shape)
        return np.asarray(raw, dtype=self.dtype)


def _unpack(b: np.ndarray, bits: int) -> np.ndarray:
    """``(pixels,)`` uint16 from big-endian ``bits``-bit packing in ``b`` (uint8, a whole
    number of groups; 10: 5 bytes hold 4 pixels, 12: 3 bytes hold 2). Pixel ``k`` of a
    group starts at bit ``bits k``, in byte ``k`` (``k < 4`` and ``k < 2``): it is the
    big-endian 16-bit word there shifted right by ``8 k + 16 - bits (k + 1)`` and masked,
    read for all groups at once through a strided view (shifting each byte column instead
    made reading the Phantom clip's 235 frames of 32 × 256 1.3× slower: a one-off check)."""
    b = np.ascontiguousarray(b, dtype=np.uint8).reshape(-1)
    group_bytes, per_group = {10: (5, 4), 12: (3, 2)}[bits]
    groups, rest = divmod(b.size, group_bytes)
    if rest:
        raise FileFormatError(f"{b.size} bytes of {bits}-bit packed pixels are no whole number of "
                              f"{group_bytes}-byte groups: the frame size does not match the header")
    words = np.ndarray((groups, per_group), dtype=">u2", buffer=b, strides=(group_bytes, 1))
    out = np.empty((groups, per_group), np.uint16)
    for k in range(per_group):
        np.right_shift(words[:, k], 8 * k + 16 - bits * (k + 1), out=out[:, k])
    out &= (1 << bits) - 1
    return out.ravel()


# -- Phantom ----------------------------------------------------------------------------
_CINE_HEADER = struct.Struct("<2sHHHiIiIIIIQ")  # CINEFILEHEADER, 44 bytes
_BITMAP_HEADER = struct.Struct("<IiiHHIIiiII")  # BITMAPINFOHEADER, 40 bytes
_SETUP_FRAME_RATE = 768  # byte offset of SETUP.FrameRate (UINT32); SETUP.Length (UINT16) is at 142
_TAG_TIME_ONLY = 1002  # tagged block of per-image time stamps (TIME64)


def _checked_times(stamps: np.ndarray, source: str) -> np.ndarray | None:
    """Frame times (s, from the first frame) from camera time stamps. An interval that is
    not a positive whole multiple (up to 1000, i.e. dropped frames) of the median interval
    marks a corrupt stamp: it is replaced by the previous good one plus whole intervals,
    with a warning naming the images."""
    if stamps.size < 2:
        return None
    step = float(np.median(np.diff(stamps)))
    if not step > 0:
        return None
    times, last_good, bad = stamps.copy(), 0, []
    for j in range(1, stamps.size):
        k = (stamps[j] - stamps[last_good]) / step
        if 0.5 < k < 1000 * (j - last_good) and abs(k - round(k)) < 0.25:
            last_good = j
        else:
            bad.append(j)
            times[j] = times[j - 1] + step
    if bad:
        warnings.warn(f"{source}: time stamps of images {bad[:10]}{' ...' if len(bad) > 10 else ''} are not whole "
                      f"frame intervals after the previous ones (corrupt?); using {step:.6g} s steps for them",
                      stacklevel=3)
    return times - times[0]


class _Cine(Video):
    def __init__(self, path: Path):
        self.path = str(path)
        size = path.stat().st_size
        with open(path, "rb") as f:
            head = f.read(4096)
        if len(head) < _CINE_HEADER.size or head[:2] != b"CI":
            raise FileFormatError(f"{path}: not a Phantom .cine file (no 'CI' signature)")
        (_, _, compression, version, _, _, first_no, count, off_bi, off_setup, off_offsets,
         _) = _CINE_HEADER.unpack_from(head)
        if compression != 0:
            raise FileFormatError(f"{path}: compressed or colour-interpolated .cine (Compression {compression}) "
                                  "is not supported")
        if not (off_bi + _BITMAP_HEADER.size <= size and off_setup < size and off_offsets + 8 * count <= size):
            raise FileFormatError(f"{path}: truncated header ({size} bytes; offsets {off_bi}, {off_setup}, "
                                  f"{off_offsets} for {count} images)")
        mm = np.memmap(path, np.uint8, "r")
        bi = _BITMAP_HEADER.unpack_from(mm, off_bi)
        width, height, bit_count, bi_compression, image_size = bi[1], bi[2], bi[4], bi[5], bi[6]
        setup_length = int(np.frombuffer(mm, "<u2", 1, off_setup + 142)[0])
        rate = int(np.frombuffer(mm, "<u4", 1, off_setup + _SETUP_FRAME_RATE)[0])
        if rate == 0:
            rate = int(np.frombuffer(mm, "<u2", 1, off_setup)[0])  # FrameRate16 of old files
        pointers = np.frombuffer(mm, "<i8", count, off_offsets)
        packed_bits = image_size * 8 // max(1, width * abs(height))
        if packed_bits not in (8, 10, 12, 16):
            raise FileFormatError(f"{path}: {packed_bits} bits per pixel; only monochrome 8/10/12/16-bit "
                                  "frames are read")
        if np.any(pointers < 0) or np.any(pointers + image_size > size):
            bad = int(np.argmax((pointers < 0) | (pointers + image_size > size)))
            raise FileFormatError(f"{path}: truncated: image {bad} of {count} lies beyond the end of the file "
                                  f"({size} bytes)")
        self._mm = mm.view(np.ndarray)  # a plain array: slicing the memmap subclass adds its overhead per frame
        self._pointers, self._bits, self._image_size = pointers, packed_bits, image_size
        self._bottom_up = height > 0 and packed_bits in (8, 16)
        self.shape = (abs(height), width)
        self.dtype = np.dtype(np.uint8 if packed_bits == 8 else np.uint16)
        self.bit_depth = packed_bits if packed_bits != 16 else bit_count
        self.fs = float(rate) if rate > 0 else np.nan
        self.meta = {"version": version, "first_image_no": first_no, "image_count": count,
                     "bi_bit_count": bit_count, "bi_compression": bi_compression, "frame_rate": rate}
        stamps = self._time_stamps(mm, off_setup + setup_length, off_offsets, count)
        self._times = None if stamps is None else _checked_times(stamps, str(path))
        if not np.isfinite(self.fs):
            if self._times is None:
                raise FileFormatError(f"{path}: the header holds no frame rate and no time stamps")
            self.fs = float(1.0 / np.median(np.diff(self._times)))
            self.rate_source = "from the frames' time stamps"

    @staticmethod
    def _time_stamps(mm, start, stop, count):
        """Per-image times (s) from the TIME64 tagged block, if the file has one."""
        o = start
        while o + 8 <= stop:
            block, tag, more = struct.unpack_from("<IHH", mm, o)
            if block < 8:
                break
            if tag == _TAG_TIME_ONLY and block - 8 >= 8 * count:
                t = np.frombuffer(mm, "<u8", count, o + 8)
                seconds = (t >> 32).astype(np.float64) + (t & 0xFFFFFFFF).astype(np.float64) / 2**32
                return seconds
            o += block
            if not more:
                break
        return None

    @property
    def times(self):
        return self._times if self._times is not None else super().times

    def __len__(self):
        return len(self._pointers)

    def _frame(self, i):
        return self._frames([i])[0]

    def _frames(self, indices) -> np.ndarray:
        return _in_blocks(self._decode, indices, self.shape, self.dtype)

    def _decode(self, indices) -> np.ndarray:
        raw = np.empty((len(indices), self._image_size), np.uint8)  # the packed frames, unpacked at once
        for k, i in enumerate(indices):
            p = int(self._pointers[i])
            first = p + int(self._mm[p:p + 4].view("<u4")[0])  # after the image's annotation
            raw[k] = self._mm[first:first + self._image_size]
        if self._bits in (10, 12):
            img = _unpack(raw, self._bits)
        elif self._bits == 16:
            img = raw.view("<u2")
        else:
            img = raw
        img = img.reshape(len(raw), *self.shape)
        return np.ascontiguousarray(img[:, ::-1]) if self._bottom_up else img


# -- image sequences and ordinary video files ---------------------------------------------

class ArrayVideo(Video):
    """Frames already in memory (another reader's output, a simulation) as a :class:`Video`.

    Its ``rate_source`` is ``"as given"``.

    Args:
        frames: ``(T, H, W)`` monochrome frames, any real dtype.
        fs: frame rate, Hz.
        name: what :attr:`path` and error messages call it.
    """

    def __init__(self, frames, fs: float, *, name: str = "frames in memory"):
        arr = np.asarray(frames)
        if arr.ndim != 3 or min(arr.shape) < 1 or not (np.issubdtype(arr.dtype, np.number) and
                                                        not np.issubdtype(arr.dtype, np.complexfloating)):
            raise InputError(f"frames must be a real (T, H, W) array of monochrome frames, got {arr.dtype} "
                             f"{arr.shape}")
        try:
            fs = float(fs)
        except (TypeError, ValueError):
            fs = float("nan")
        if not (np.isfinite(fs) and fs > 0):
            raise InputError(f"fs must be a positive frame rate, Hz, got {fs!r}")
        self._data, self.path, self.fs, self.rate_source = arr, name, fs, "as given"
        self.shape, self.dtype = (int(arr.shape[1]), int(arr.shape[2])), arr.dtype
        self.bit_depth = int(arr.dtype.itemsize * 8) if np.issubdtype(arr.dtype, np.integer) else 64
        self.meta = {}

    def __len__(self) -> int:
        return self._data.shape[0]

    def _frame(self, i: int) -> np.ndarray:
        return self._data[i]

    def _frames(self, indices) -> np.ndarray:
        return self._data[list(indices)]

    def _region_frames(self, indices, region) -> np.ndarray:
        return self._data[(list(indices), *region)]  # a copy of the region only


class _ImageSequence(Video):
    def __init__(self, source: str, files: list[str], fs: float | None):
        if not files:
            raise FileFormatError(f"{source}: no images ({', '.join(sorted(_IMAGE_SUFFIXES))}) found")
        if fs is None:
            raise InputError(f"{source}: an image sequence carries no frame rate; pass fs= (Hz)")
        self.path, self._files, self.fs, self.rate_source = source, files, float(fs), "as given"
        first = self._read(files[0])
        self.shape, self.dtype = first.shape, first.dtype
        self.bit_depth = 8 * first.dtype.itemsize
        self.meta = {"files": len(files)}

    def _read(self, f):
        img = cv2.imread(f, cv2.IMREAD_UNCHANGED)
        if img is None:
            raise FileFormatError(f"{f}: not a readable image")
        if img.ndim == 3:
            img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY if img.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
        return img

    def __len__(self):
        return len(self._files)

    def _frame(self, i):
        img = self._read(self._files[i])
        if img.shape != self.shape:
            raise FileFormatError(f"{self._files[i]}: frame size {img.shape[::-1]} differs from the first "
                                  f"frame's {self.shape[::-1]}")
        return img


class _OpenCVVideo(Video):
    def __init__(self, path: Path):
        # FFmpeg's own log lines ("moov atom not found") would reach the user's terminal
        # beside our error; quiet them unless the user set a level (read at the first open)
        os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")
        cap = cv2.VideoCapture(str(path))
        if not cap.isOpened():
            raise FileFormatError(f"{path}: OpenCV cannot open this video (corrupt, or no decoder for it)")
        self.path, self._cap, self._next = str(path), cap, 0
        self.rate_source = "from the video's container"
        self._n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        self.fs = float(cap.get(cv2.CAP_PROP_FPS))
        ok, frame = cap.read()
        if not ok or self._n <= 0:
            raise FileFormatError(f"{path}: no decodable frames")
        if not self.fs > 0:
            raise FileFormatError(f"{path}: the container gives no frame rate; open it with fs=")
        cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
        gray = self._gray(frame)
        self.shape, self.dtype, self.bit_depth = gray.shape, gray.dtype, 8 * gray.dtype.itemsize
        self.meta = {"fourcc": int(cap.get(cv2.CAP_PROP_FOURCC))}

    @staticmethod
    def _gray(frame):
        return cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY) if frame.ndim == 3 else frame

    def __len__(self):
        return self._n

    def _frame(self, i):
        if i != self._next:  # seeking is slow in compressed video: only when not sequential
            self._cap.set(cv2.CAP_PROP_POS_FRAMES, i)
        ok, frame = self._cap.read()
        if not ok:
            raise FileFormatError(f"{self.path}: frame {i} of {self._n} cannot be decoded (truncated file?)")
        self._next = i + 1
        return self._gray(frame)




_TIME_COLUMNS = ("t", "time", "time_s", "t_s", "seconds")
#: Text files of columns :func:`load_signals` reads (comma, semicolon, tab or space separated).
SIGNAL_TEXT_SUFFIXES = (".csv", ".txt", ".asc")
#: Every kind of file :func:`load_signals` reads.
SIGNAL_SUFFIXES = SIGNAL_TEXT_SUFFIXES + (".npz",)
#: Largest relative difference between a given ``fs`` and the rate a file states (its time
#: column or ``fs``) that is not a contradiction (a time column printed to 6 digits).
FS_RTOL = 1e-3


def _text_columns(path: Path, name: str):
    """``(header or None, values (T, W))`` of a text file of columns: an optional header row,
    comma-, semicolon-, tab- or space-separated; ``#`` lines are comments; an empty cell or
    NaN is a missing sample."""
    import csv

    raw = path.read_bytes()
    if b"\x00" in raw:
        raise FileFormatError(f"signals file {name!r} is not a text file of columns (it holds binary data)")
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        text = raw.decode("latin-1")  # an 8-bit code page (a logger's header); the numbers are ASCII
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise FileFormatError(f"signals file {name!r} is empty")
    sep = next((c for c in (";", "\t", ",") if c in lines[0]), None)
    rows = [ln.split() for ln in lines] if sep is None else list(csv.reader(lines, delimiter=sep))

    def number(c):
        try:
            return float(c) if c.strip() else np.nan
        except ValueError:
            return None

    header = None if all(number(c) is not None for c in rows[0]) else [c.strip() for c in rows[0]]
    body = rows[1:] if header else rows
    width = len(rows[0])
    values = np.empty((len(body), width))
    for i, r in enumerate(body):
        v = [number(c) for c in r]
        if len(v) != width or any(x is None for x in v):
            raise FileFormatError(f"signals file {name!r}, row {i + 1 + bool(header)}: expected {width} numbers, "
                                  f"got {r!r}")
        values[i] = v
    bad = np.argwhere(np.isinf(values))
    if bad.size:
        i, j = bad[0]
        column = repr(header[j]) if header else str(j + 1)
        raise InputError(f"signals file {name!r}, row {i + 1 + bool(header)}, column {column}: {body[i][j].strip()!r} "
                         "is Inf; leave the cell empty or write NaN for a missing sample")
    return header, values


def load_signals(path, *, fs: float | None = None):
    """Channels of a file of columns: accelerometers, strain gauges, displacements.

    Args:
        path: a text file of columns, ``.csv``, ``.txt`` or ``.asc`` (comma-, semicolon-,
            tab- or space-separated; one column per channel; an optional header row of names;
            ``#`` lines are comments; a column named ``t``, ``time`` or ``time_s`` holds the
            sample times, s), or ``.npz`` (array ``y`` or ``signals`` ``(T, ...)``, or the
            file's only array; optional scalar ``fs``, Hz, or times ``t``, s). Empty cells and
            NaN are missing samples; Inf is an error.
        fs: sampling rate, Hz; needed when the file has no time column or ``fs``. Where the
            file states a rate, ``fs`` must agree with it (within :data:`FS_RTOL`).

    Returns:
        ``(y (T, ...), fs, names)``: the samples, the rate (Hz) and the channel names
        (the CSV header, or ``ch0``, ``ch1``, ...).

    Raises:
        InputError: an unknown kind of file, Inf in the samples, no rate, or ``fs``
            contradicting the file's.
        FileFormatError: the file is not what its suffix says (binary, ragged rows, ...).
    """
    path = Path(path)
    name = os.fspath(path)
    if not path.is_file():
        raise InputError(f"signals file {name!r} does not exist")
    if fs is not None and not (np.isfinite(fs) and fs > 0):
        raise InputError(f"fs must be a positive sampling rate in Hz, got {fs}")
    times, stated = None, None  # the file's time column; its fs
    suffix = path.suffix.lower()
    if suffix == ".npz":
        try:
            with np.load(path) as z:
                arrays = {k: z[k] for k in z.files}
        except Exception as exc:
            raise FileFormatError(f"signals file {name!r} is not a readable .npz ({exc})") from None
        key = next((k for k in ("y", "signals") if k in arrays), None)
        if key is None:
            data = [k for k in arrays if k not in ("fs", "names", "t", "time")]
            if len(data) != 1:
                raise FileFormatError(f"signals file {name!r}: expected an array 'y' (or 'signals'), found {sorted(arrays)}")
            key = data[0]
        y = np.asarray(arrays[key], float)
        if np.isinf(y).any():
            raise InputError(f"signals file {name!r}: array {key!r} holds Inf at {int(np.isinf(y).sum())} of {y.size} "
                             "entries; use NaN for a missing sample")
        if "fs" in arrays:
            stated = float(arrays["fs"])
        times = arrays.get("t", arrays.get("time"))
        names = [str(n) for n in arrays["names"]] if "names" in arrays else None
    elif suffix in SIGNAL_TEXT_SUFFIXES:
        header, y = _text_columns(path, name)
        names = header
        if header:
            tcol = [j for j, h in enumerate(header) if h.lower() in _TIME_COLUMNS]
            if tcol:
                times = y[:, tcol[0]]
                y = np.delete(y, tcol[0], axis=1)
                names = [h for j, h in enumerate(header) if j != tcol[0]]
    else:
        raise InputError(f"signals file {name!r}: unknown kind {suffix or '(no suffix)'!r}; expected columns in "
                         f"{', '.join(SIGNAL_TEXT_SUFFIXES)} or an {SIGNAL_SUFFIXES[-1]} of arrays")
    if y.ndim == 1:
        y = y[:, None]
    if y.ndim < 2 or y.shape[0] < 8 or y.shape[1] == 0:
        raise FileFormatError(f"signals file {name!r}: expected (T, channels) with T >= 8, got shape {y.shape}")
    if times is not None:
        t = np.asarray(times, float)
        dt = np.diff(t)
        if dt.size == 0 or not np.all(dt > 0):
            raise FileFormatError(f"signals file {name!r}: the time column does not increase")
        if stated is None and fs is None and not np.allclose(dt, dt.mean(), rtol=FS_RTOL):
            raise FileFormatError(f"signals file {name!r}: the time column is not evenly spaced; give --fs (the "
                                  "samples are then taken as evenly spaced at that rate)")
        stated, where = (dt.size / float(t[-1] - t[0]), "its time column") if stated is None else (stated, "its fs")
    else:
        where = "its fs"
    if fs is not None and stated is not None and abs(fs / stated - 1) > FS_RTOL:
        raise InputError(f"fs = {fs:g} Hz (--fs) contradicts signals file {name!r}: {where} says {stated:g} Hz; "
                         "leave fs out, or correct the file")
    fs = fs if fs is not None else stated
    if fs is None:
        raise InputError(f"signals file {name!r} has no time column or fs: give the sampling rate (--fs HZ)")
    if not (np.isfinite(fs) and fs > 0):
        raise InputError(f"signals file {name!r}: its sampling rate must be a positive number, got {fs}")
    if names is None or len(names) != int(np.prod(y.shape[1:])):
        names = [f"ch{j}" for j in range(int(np.prod(y.shape[1:])))]
    return y, float(fs), names
