"""Atomic file writes: a temporary file in the target folder, then a rename."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path


def temporary_path(path: Path, suffix: str = "") -> Path:
    """A fresh hidden temporary path next to ``path`` (same folder, so the rename is atomic)."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=suffix)
    os.close(fd)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; the final file gets the usual permissions
    return Path(tmp)


def atomic_write_text(path, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` so that readers see the old file or the whole new one."""
    atomic_write_bytes(path, text.encode("utf-8"))


def npz_bytes(**arrays) -> bytes:
    """The bytes ``numpy.savez`` would write for ``arrays`` (uncompressed: float noise does not compress)."""
    import io

    import numpy as np

    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    return buffer.getvalue()


def atomic_savez(path, **arrays) -> None:
    """``numpy.savez`` to ``path`` (a ``.npz``), atomically."""
    atomic_write_bytes(path, npz_bytes(**arrays))


def output_folder(path, what: str) -> Path:
    """Make the output folder ``path`` (``what`` names it in the error when a file is in the way)."""
    from vgjax.errors import InputError

    path = Path(path)
    if path.exists() and not path.is_dir():
        raise InputError(f"{what} {os.fspath(path)!r} exists and is not a folder")
    path.mkdir(parents=True, exist_ok=True)
    return path


def atomic_write_bytes(path, data: bytes) -> None:
    """Write ``data`` to ``path`` so that readers see the old file or the whole new one."""
    path = Path(path)
    tmp = temporary_path(path)
    try:
        tmp.write_bytes(data)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
