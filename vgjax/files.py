"""Files the stages write and read back: atomic writes (a temporary file in the target
folder, then a rename), and the result container of :class:`vgjax.Results` and
:class:`vgjax.fullfield.FieldModes` (``NAME.json`` with its arrays in ``NAME.npz`` beside
it, tied by the NPZ's SHA-256)."""

from __future__ import annotations

import hashlib
import io
import json
import os
import tempfile
from pathlib import Path

__all__ = ["temporary_path", "atomic_write_text", "atomic_write_bytes", "npz_bytes", "atomic_savez", "output_folder",
           "read_json_with_arrays"]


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


def read_json_with_arrays(json_path: Path, file_format: str, version: int, what: str) -> tuple[dict, dict]:
    """``(doc, arrays)`` of a JSON document of format ``file_format`` (up to ``version``) and
    the NPZ it names (``doc["arrays"]["file"]``, checked against ``doc["arrays"]["sha256"]``).

    Raises :class:`vgjax.FileFormatError` naming the file (``what``: e.g. ``"results"``) when
    either cannot be read, the JSON is not of this format or is newer, or the arrays are not
    the ones it was written with. The caller builds its object from ``doc`` and ``arrays``
    and maps its own ``KeyError`` / ``ValueError`` to the same error."""
    import numpy as np

    from vgjax.errors import FileFormatError

    name = os.fspath(json_path)
    try:
        doc = json.loads(Path(json_path).read_text())
    except OSError as exc:
        raise FileFormatError(f"{what} file {name!r} cannot be read: {exc.strerror or exc}") from None
    except ValueError as exc:
        raise FileFormatError(f"{what} file {name!r} is not valid JSON ({exc})") from None
    if not isinstance(doc, dict) or doc.get("format") != file_format:
        raise FileFormatError(f"{what} file {name!r} is not a vgjax {what} file (format {file_format!r})")
    if not isinstance(doc.get("format_version", 0), int) or doc.get("format_version", 0) > version:
        raise FileFormatError(f"{what} file {name!r} has format version {doc.get('format_version')!r}; "
                              f"this vgjax reads up to {version}")
    try:
        npz_path = Path(json_path).with_name(doc["arrays"]["file"])
        blob = npz_path.read_bytes()
        if hashlib.sha256(blob).hexdigest() != doc["arrays"]["sha256"]:
            raise FileFormatError(f"array file {os.fspath(npz_path)!r} does not belong to {name!r} "
                                  "(SHA-256 differs): it was replaced or is corrupt")
        with np.load(io.BytesIO(blob)) as z:
            arrays = {k: z[k] for k in z.files}
    except FileFormatError:
        raise
    except OSError as exc:
        raise FileFormatError(f"array file of {name!r} cannot be read: {exc.strerror or exc}") from None
    except (KeyError, TypeError, ValueError) as exc:
        raise FileFormatError(f"{what} file {name!r} is incomplete or corrupt ({type(exc).__name__}: {exc})") from None
    return doc, arrays
