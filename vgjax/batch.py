"""Many recordings: one project's settings over a campaign, on Dask.

Monitoring campaigns produce a recording an hour for months; parameter studies produce
hundreds. :func:`run` processes every recording with the same ``project.toml`` settings
(track, two-stage, joint fit, results files), one task per recording on a
``dask.distributed`` cluster, then pairs the modes across recordings and writes one table
and the trend plots:

- ``OUT/recordings/NAME/``: each recording's results (``joint.json``/``.npz``/``.csv`` and
  ``two_stage.*`` or ``era.*``, ``tracks.npz`` for videos) and ``summary.json``; the folder
  appears whole or not at all (written under a temporary name, then renamed);
- ``OUT/campaign.csv`` and ``campaign.json``: one row per recording and reference mode
  (frequency, damping, their standard errors, MAC to the reference mode, rms,
  convergence, time), and one row per failed recording with its error;
- ``OUT/trends.png``: frequency and damping with their standard errors against the
  recording time, one colour per reference mode.

Resumable: a recording whose ``summary.json`` says it finished, from input files of the
same contents (its videos, every image of an image folder, tracks or signals file, and the
project's cameras and points files: SHA-256), with the same settings and the same vgjax
version, is skipped; a failed one is tried again. One bad recording is reported in the
table and the others go on; so is one whose task kills its worker process (a crash, the
out-of-memory killer) on every try (on the local cluster, 1 + :data:`ALLOWED_FAILURES`
tries), and its temporary folder is removed. One run at a time per output folder (a lock).

Engine: a ``LocalCluster`` sized to this machine (one single-threaded worker process per
core) unless a ``client`` (or a scheduler address) is given; then the recordings run on
that cluster, whose workers must see the same file system paths. A process runs one
recording at a time (warnings and JAX's configuration are per process, so two recordings
in two threads would mix them): on a cluster of multi-threaded workers the extra threads
wait, and one thread per worker process uses the cores best. Every task points JAX's
persistent compilation cache at one folder (``OUT/.jax_cache`` unless configured), so a
worker that starts after another has compiled the same layout loads the compiled code
instead of compiling again.
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime
import glob
import hashlib
import json
import os
import re
import shutil
import threading
import time
import warnings
from pathlib import Path

import numpy as np

from vgjax.files import atomic_write_text, output_folder
from vgjax.errors import InputError
from vgjax.io import SIGNAL_TEXT_SUFFIXES

__all__ = ["Recording", "Campaign", "find_recordings", "run", "process_recording", "track_modes", "local_cluster",
           "campaign_lock"]

VIDEO_SUFFIXES = (".cih", ".cihx", ".cine", ".mp4", ".avi", ".mov", ".mkv")
#: How often a recording's task may kill its worker process before it is reported as failed
#: (``distributed.scheduler.allowed-failures`` of the local cluster; another cluster has its own).
ALLOWED_FAILURES = 1
_STAMP = re.compile(r"(\d{4})[-_]?(\d{2})[-_]?(\d{2})[T_ -]?(\d{2})[-_:]?(\d{2})[-_:]?(\d{2})")


@dataclasses.dataclass(frozen=True)
class Recording:
    """One recording of a campaign.

    Attributes:
        name: unique name (the file or folder name without suffix).
        kind: ``"videos"`` (one video per camera), ``"tracks"`` (a ``vgjax track`` file)
            or ``"signals"`` (a ``.csv``/``.txt``/``.asc``/``.npz`` file of channels).
        paths: the input files (videos in camera order, or the one file).
        time: when it was recorded, ISO 8601: a ``YYYYMMDD_HHMMSS``-like stamp in the
            name, else the newest input file's modification time.
    """

    name: str
    kind: str
    paths: tuple
    time: str


def _recording_time(name: str, paths) -> str:
    m = _STAMP.search(name)
    if m:
        try:
            return datetime.datetime(*map(int, m.groups())).isoformat()
        except ValueError:
            pass
    newest = max(os.path.getmtime(p) for p in paths)
    return datetime.datetime.fromtimestamp(newest).isoformat(timespec="seconds")


def _npz_is_tracks(path) -> bool:
    try:
        with np.load(path) as z:
            return "uv" in z.files
    except Exception:  # unreadable: let the signals reader report it per recording
        return False


def _classify(path: Path) -> Recording | None:
    """The recording a file or folder holds, or None."""
    if path.is_file():
        suffix = path.suffix.lower()
        if suffix == ".npz":
            kind = "tracks" if _npz_is_tracks(path) else "signals"
        elif suffix in SIGNAL_TEXT_SUFFIXES:
            kind = "signals"
        elif suffix in VIDEO_SUFFIXES:
            kind = "videos"
        else:
            return None
        paths = (os.fspath(path),)
    elif path.is_dir():
        files = sorted(p for p in path.iterdir() if not p.name.startswith("."))
        videos = [p for p in files if p.is_file() and p.suffix.lower() in VIDEO_SUFFIXES]
        sequences = [p for p in files if p.is_dir()]
        others = [p for p in files if p.is_file() and p.suffix.lower() in (".npz",) + SIGNAL_TEXT_SUFFIXES]
        if videos:
            kind, paths = "videos", tuple(os.fspath(p) for p in videos)
        elif sequences and not others:  # one image folder per camera
            kind, paths = "videos", tuple(os.fspath(p) for p in sequences)
        elif len(others) == 1:
            inner = _classify(others[0])
            kind, paths = inner.kind, inner.paths
        else:
            return None
    else:
        return None
    return Recording(name=path.stem if path.is_file() else path.name, kind=kind, paths=paths,
                     time=_recording_time(path.name, paths))


def find_recordings(recordings, *, exclude=None) -> list[Recording]:
    """The recordings named by a glob pattern, a folder or a list of paths.

    Args:
        recordings: a glob pattern (``"campaign/2026-*"``); a folder whose entries are
            recordings (sub-folders with one video per camera, or one tracks/signals
            file each; or such files directly); or a list of such paths. A recording
            folder holds the videos of one recording (``.cih``/``.cine``/video files, or
            one image folder per camera, in camera order by name), or a single tracks
            (``.npz`` with ``uv``) or signals (``.csv``, ``.txt``, ``.asc``, ``.npz``) file.
        exclude: a folder whose contents are never recordings (the campaign's output).

    Returns:
        :class:`Recording` list sorted by recording time, then name.
    """
    if isinstance(recordings, (str, os.PathLike)):
        text = os.fspath(recordings)
        if any(c in text for c in "*?["):
            entries = [Path(p) for p in sorted(glob.glob(text))]
            if not entries:
                raise InputError(f"recordings: no file or folder matches {text!r}")
        elif Path(text).is_dir():  # one recording's videos, or a folder of recordings
            folder = Path(text)
            children = sorted(p for p in folder.iterdir() if not p.name.startswith("."))
            if any(c.is_file() and c.suffix.lower() in VIDEO_SUFFIXES for c in children):
                entries = [folder]
            else:
                entries = [c for c in children if _classify(c) is not None] or [folder]
        elif Path(text).exists():
            entries = [Path(text)]
        else:
            raise InputError(f"recordings: {text!r} does not exist")
    else:
        entries = [Path(p) for p in recordings]
        if not entries:
            raise InputError("recordings: the list is empty")
    if exclude is not None:
        skip = Path(exclude).resolve()
        entries = [e for e in entries if not e.resolve().is_relative_to(skip)]
    found, unknown = [], []
    for entry in entries:
        if not entry.exists():
            raise InputError(f"recordings: {os.fspath(entry)!r} does not exist")
        rec = _classify(entry)
        (found if rec else unknown).append(rec or entry)
    if unknown and not found:
        raise InputError(f"recordings: {os.fspath(unknown[0])!r} holds no videos, tracks or signals file")
    names = [r.name for r in found]
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})
        raise InputError(f"recordings: names must be unique, {dup} appear more than once")
    return sorted(found, key=lambda r: (r.time, r.name))


# -- one recording (runs on a worker) ----------------------------------------------------
def _input_files(rec: Recording, config: dict) -> list[str]:
    """Every file a recording's result is computed from: its videos (a Photron header's
    ``.mraw`` too; every image of an image folder) or its tracks/signals file, and the
    project's cameras and points files."""
    from vgjax.io import image_files

    files = []
    for p in rec.paths:
        path = Path(p)
        if path.is_dir():
            files += image_files(path)
            continue
        files.append(os.fspath(path))
        if path.suffix.lower() in (".cih", ".cihx") and path.with_suffix(".mraw").is_file():
            files.append(os.fspath(path.with_suffix(".mraw")))
    for section, key in (("calibration", "cameras"), ("tracking", "points")):
        if key in config[section]:
            files.append(config[section][key])
    return files


def _sha256(path) -> str:
    """SHA-256 of a file's whole contents (about a second per GB)."""
    try:
        with open(path, "rb") as fh:
            return hashlib.file_digest(fh, "sha256").hexdigest()
    except OSError as exc:
        raise InputError(f"input file {os.fspath(path)!r} cannot be read: {exc.strerror or exc}") from None


def _fingerprint(rec: Recording, config: dict) -> str:
    """What a recording's result depends on, hashed: the contents of every input file
    (:func:`_input_files`, by name), the settings and the vgjax version."""
    import vgjax

    files = [(os.fspath(p), _sha256(p)) for p in _input_files(rec, config)]
    settings = {k: config[k] for k in ("calibration", "tracking", "identification")}
    doc = {"files": files, "settings": settings, "vgjax": vgjax.__version__}
    return hashlib.sha256(json.dumps(doc, sort_keys=True, default=str).encode()).hexdigest()


_CACHE_KEYS = ("jax_compilation_cache_dir", "jax_persistent_cache_min_compile_time_secs",
               "jax_persistent_cache_min_entry_size_bytes")


def use_compilation_cache(cache_dir) -> None:
    """Point JAX's persistent compilation cache at ``cache_dir`` (every compiled function kept)."""
    import jax

    jax.config.update("jax_compilation_cache_dir", os.fspath(cache_dir))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)


@contextlib.contextmanager
def _compilation_cache(cache_dir):
    """:func:`use_compilation_cache` for the duration of one task, then the process's own
    settings back (a worker thread in the caller's process must not leave its cache on)."""
    import jax
    from jax._src import compilation_cache

    old = {k: getattr(jax.config, k) for k in _CACHE_KEYS}
    use_compilation_cache(cache_dir)
    compilation_cache.reset_cache()
    try:
        yield
    finally:
        for k, v in old.items():
            jax.config.update(k, v)
        compilation_cache.reset_cache()


def _cameras(config, one_view: bool = False):
    """The project's cameras file, loaded; ``None`` for one view without one (its image-plane
    displacements are then identified as signals)."""
    import vgjax

    cal = config["calibration"]
    if "cameras" not in cal:
        if one_view:
            return None
        raise InputError("batch: recordings of videos or tracks need [calibration] cameras = FILE in the project "
                         "(board images are calibrated once, with vgjax calibrate, not per recording)")
    return vgjax.load_cameras(cal["cameras"])


def _identify(rec: Recording, config: dict, folder: Path):
    """Track (videos), identify, write the results into ``folder``; returns the best Results."""
    from vgjax.io import load_signals
    from vgjax.project import identify_signals, identify_tracked, track_videos, tracking_options
    from vgjax.results import file_info
    from vgjax.tracking import Tracks

    trk, ide = config["tracking"], config["identification"]
    inputs = {f"input_{k}": file_info(p) for k, p in enumerate(rec.paths) if os.path.isfile(p)}
    settings = {"batch_recording": rec.name, "recording_time": rec.time}
    joint = ide.get("joint", True)
    if rec.kind == "signals":
        y, fs, names = load_signals(rec.paths[0], fs=trk.get("fs"))
        first, best, _ = identify_signals(y, fs, names=names, joint=joint, robust=ide.get("robust"),
                                          settings=settings, inputs=inputs, excitation=ide.get("excitation", "auto"),
                                          response=ide.get("response", "displacement"))
        names_out = (first.method.replace("-", "_"), "joint")
    else:
        if rec.kind == "videos":
            cameras = _cameras(config, one_view=len(rec.paths) == 1 and trk.get("method", "targets") != "targets")
            tracks, _ = track_videos(list(rec.paths), cameras=cameras, points=trk.get("points"), progress=False,
                                     **tracking_options(trk))
            tracks.save(folder / "tracks.npz")
        else:
            tracks = Tracks.load(rec.paths[0])
            cameras = _cameras(config, one_view=tracks.uv.shape[0] == 1)
        first, best, _ = identify_tracked(tracks, cameras, joint=joint, robust=ide.get("robust"), settings=settings,
                                          inputs=inputs, excitation=ide.get("excitation", "auto"))
        names_out = ("two_stage", "joint") if cameras is not None else (first.method.replace("-", "_"), "joint")
    for name, res in zip(names_out, (first, best)):
        if res is not None:
            res.save(folder / f"{name}.json")
            res.save_csv(folder / f"{name}.csv")
    return best if best is not None else first, names_out[1] if best is not None else names_out[0]


#: One recording at a time in a process: warnings are recorded per process (Python has one
#: list of filters and one ``showwarning``) and JAX's configuration is per process, so two
#: recordings in two threads of one worker would swap warnings and compilation caches.
_ONE_RECORDING_PER_PROCESS = threading.Lock()


@contextlib.contextmanager
def _thread_warnings():
    """Record, as ``"Category: message"`` strings, the warnings this thread issues (every
    one, not only the first from each place); other threads' warnings go where they went."""
    me, caught = threading.get_ident(), []
    with warnings.catch_warnings():  # restores the filters and showwarning on the way out
        warnings.simplefilter("always")
        outside = warnings.showwarning

        def show(message, category, filename, lineno, file=None, line=None):
            if threading.get_ident() == me:
                caught.append(f"{category.__name__}: {message}")
            else:
                outside(message, category, filename, lineno, file, line)

        warnings.showwarning = show
        yield caught


def process_recording(rec: Recording, config: dict, out, *, cache_dir=None) -> dict:
    """Process one recording into ``out/recordings/NAME`` (skipped when done before).

    One recording runs at a time in a process (the others wait): its warnings and JAX
    settings are its own. The folder is replaced whole: the new result is written under a
    temporary name, the old folder renamed aside, the new one renamed into place, the old
    one removed; an old folder left aside by a crash is put back the next time.

    Args:
        rec: the :class:`Recording`.
        config: the project's settings (:func:`vgjax.project.load_project` with ``batch=True``).
        out: the campaign's output folder.
        cache_dir: JAX's persistent compilation cache for this task (None: as configured).

    Returns:
        the recording's summary: ``name``, ``time``, ``kind``, ``status`` (``"ok"``,
        ``"skipped"`` for a result from an earlier run, or ``"error"`` with ``error``),
        ``result`` (the results file, relative to ``out``), ``seconds``, ``warnings``,
        ``worker`` (host and process).
    """
    out = Path(out)
    folder = out / "recordings" / rec.name
    with _ONE_RECORDING_PER_PROCESS:
        _put_back(folder)
        fingerprint = _fingerprint(rec, config)
        try:
            done = json.loads((folder / "summary.json").read_text())
        except (OSError, ValueError):
            done = {}
        if isinstance(done, dict) and done.get("status") == "ok" and done.get("fingerprint") == fingerprint:
            return {**done, "status": "skipped"}
        with contextlib.nullcontext() if cache_dir is None else _compilation_cache(cache_dir):
            return _process(rec, config, folder, fingerprint)


def _aside(folder: Path) -> Path:
    """Where :func:`_install` keeps a recording's old folder until the new one is in place."""
    return folder.with_name(f".{folder.name}.old-{os.getpid()}")


def _put_back(folder: Path) -> None:
    """Undo a crash between :func:`_install`'s two renames: the old folder set aside goes
    back if no new one took its place; else it is removed."""
    for old in sorted(folder.parent.glob(f".{glob.escape(folder.name)}.old-*")):
        if folder.exists():
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(old, folder)


def _install(tmp: Path, folder: Path) -> None:
    """Rename the finished ``tmp`` into ``folder``: the old folder is renamed aside first
    and removed last, so that a whole result (old or new) exists at every moment."""
    old = _aside(folder)
    if folder.exists():
        shutil.rmtree(old, ignore_errors=True)
        os.replace(folder, old)
    try:
        os.replace(tmp, folder)
    except BaseException:
        if old.exists() and not folder.exists():
            os.replace(old, folder)
        raise
    shutil.rmtree(old, ignore_errors=True)


def _process(rec: Recording, config: dict, folder: Path, fingerprint: str) -> dict:
    """:func:`process_recording`'s work once it is not skipped."""
    base = {"name": rec.name, "time": rec.time, "kind": rec.kind, "paths": list(rec.paths),
            "worker": f"{os.uname().nodename}:{os.getpid()}", "fingerprint": fingerprint}
    tmp = folder.with_name(f".{rec.name}.partial-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    t0 = time.perf_counter()
    with _thread_warnings() as caught:
        try:
            _, name = _identify(rec, config, tmp)
            summary = {**base, "status": "ok", "result": f"recordings/{rec.name}/{name}.json"}
        except Exception as exc:  # one bad recording must not stop the campaign: report it
            summary = {**base, "status": "error", "error": f"{type(exc).__name__}: {exc}"}
    summary["seconds"] = time.perf_counter() - t0
    summary["warnings"] = sorted(set(caught))
    atomic_write_text(tmp / "summary.json", json.dumps(summary, indent=2) + "\n")
    _install(tmp, folder)
    return summary


# -- the campaign ------------------------------------------------------------------------
@dataclasses.dataclass
class Campaign:
    """The outcome of :func:`run`.

    Attributes:
        recordings: one summary per recording (as :func:`process_recording` returns).
        table: one row per recording and reference mode (``recording``, ``time``,
            ``status``, ``mode``, ``reference_frequency_hz``, ``frequency_hz``,
            ``frequency_std_hz``, ``damping_ratio``, ``damping_std``, ``mac``,
            ``rms``, ``converged``, ``seconds``, ``warnings``: the recording's, joined
            by ``"; "``), and one row per failed recording (``status="error"``, ``error``).
        reference: the reference :class:`vgjax.Modes` the modes were paired with.
        files: the files written.
        seconds: wall time of the run.
    """

    recordings: list
    table: list
    reference: object
    files: list
    seconds: float

    @property
    def failed(self) -> list:
        return [r for r in self.recordings if r["status"] == "error"]


def track_modes(results, reference=None, *, frequency_tol: float = 0.05, min_mac: float = 0.5):
    """Pair each recording's modes with a reference mode set (frequency and MAC).

    Args:
        results: ``[(summary, Results or None), ...]`` in time order.
        reference: :class:`vgjax.Modes` (e.g. from an earlier campaign or a finite-element
            model); default the first successful recording's modes.
        frequency_tol: as :func:`vgjax.pair_modes`.
        min_mac: as :func:`vgjax.pair_modes` (the MAC is used where the shapes have the
            reference's shape).

    Returns:
        ``(rows, reference)``: the table rows of :class:`Campaign` and the reference used.
    """
    import vgjax

    ok = [(s, r) for s, r in results if r is not None]
    if reference is None and ok:
        reference = ok[0][1].modes
    rows = []
    for summary, res in results:
        head = {"recording": summary["name"], "time": summary["time"], "status": summary["status"],
                "seconds": summary.get("seconds"), "warnings": "; ".join(summary.get("warnings") or [])}
        if res is None:
            rows.append({**head, "error": summary.get("error", "")})
            continue
        m = res.modes
        same = np.shape(m.shapes)[1:] == np.shape(reference.shapes)[1:]
        idx = vgjax.pair_modes(m, reference if same else np.asarray(reference.frequency),
                               frequency_tol=frequency_tol, min_mac=min_mac)
        p = m.take(idx)
        macs = np.full(idx.size, np.nan)
        if same:
            M = np.abs(vgjax.mac(np.nan_to_num(np.asarray(p.shapes)).reshape(idx.size, -1),
                                 np.asarray(reference.shapes).reshape(idx.size, -1)))
            macs = np.where(idx >= 0, np.diag(M), np.nan)
        diag = res.diagnostics
        rms = diag.get("rms_px", diag.get("rms"))
        for j in range(idx.size):
            std = lambda a: None if a is None else float(np.asarray(a)[j])  # noqa: E731
            rows.append({**head, "mode": j + 1, "reference_frequency_hz": float(reference.frequency[j]),
                         "frequency_hz": float(p.frequency[j]), "frequency_std_hz": std(p.frequency_std),
                         "damping_ratio": float(p.damping[j]), "damping_std": std(p.damping_std),
                         "mac": float(macs[j]), "rms": rms if np.ndim(rms) == 0 else float(np.mean(rms)),
                         "converged": diag.get("converged")})
    return rows, reference


_COLUMNS = ["recording", "time", "status", "mode", "reference_frequency_hz", "frequency_hz", "frequency_std_hz",
            "damping_ratio", "damping_std", "mac", "rms", "converged", "seconds", "error", "warnings"]


def _write_table(rows, path: Path) -> None:
    import csv
    import io

    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=_COLUMNS, lineterminator="\n", extrasaction="ignore")
    writer.writeheader()
    for r in rows:
        writer.writerow({k: "" if r.get(k) is None or (isinstance(r.get(k), float) and np.isnan(r[k])) else r[k]
                         for k in _COLUMNS})
    atomic_write_text(path, buffer.getvalue())


def _remove_partials(out: Path, name: str = "*") -> None:
    """Remove the temporary folders of recording ``name`` (default every recording's) that
    a task left behind: its worker died, or the run was interrupted."""
    for tmp in (out / "recordings").glob(f".{name}.partial-*"):
        shutil.rmtree(tmp, ignore_errors=True)


def _outcome(future, rec: Recording, out: Path) -> dict:
    """The summary of a finished task; a task that did not return one (its worker process
    died on every try: a crash, or the out-of-memory killer) is a failed recording. The
    future is released at once, so that a worker dying later does not make the scheduler
    compute a recording again whose result was already taken."""
    from dask.distributed import KilledWorker

    try:
        return future.result()
    except KilledWorker:
        error = ("KilledWorker: the worker process died while processing it, on every try (a crash such as a "
                 "segmentation fault, or out of memory); the workers' logs say more")
    except Exception as exc:  # anything process_recording did not catch (e.g. a task that cannot be unpickled)
        error = f"{type(exc).__name__}: {exc}"
    finally:
        future.release()
    _remove_partials(out, glob.escape(rec.name))
    return {"name": rec.name, "time": rec.time, "kind": rec.kind, "paths": list(rec.paths), "status": "error",
            "error": error, "seconds": None, "warnings": []}


def local_cluster(workers: int | None = None, *, allowed_failures: int = ALLOWED_FAILURES):
    """The ``dask.distributed.LocalCluster`` :func:`run` starts: ``workers`` (default one
    per core) worker processes of one thread each, every recording in a process of its own
    at a time. A recording whose task kills its worker process is tried again
    ``allowed_failures`` times, then fails (``KilledWorker``); the scheduler hands a
    worker one task at a time (``worker-saturation`` 1), so a dying worker takes no queued
    recording down with it."""
    import logging

    import dask
    from dask.distributed import LocalCluster

    n = int(workers or os.cpu_count() or 1)
    with dask.config.set({"distributed.scheduler.allowed-failures": int(allowed_failures),
                          "distributed.scheduler.worker-saturation": 1.0}):
        return LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None,
                            silence_logs=logging.ERROR)


def _client(client, workers):
    """``(client, what to close at the end)``: the client and cluster we started, the
    client we connected to a scheduler's address, nothing of a client given."""
    try:
        from dask.distributed import Client
    except ImportError:
        raise InputError("vgjax batch runs on dask.distributed: pip install 'vgjax[batch]'") from None
    if client is None:
        cluster = local_cluster(workers)
        c = Client(cluster)
        return c, [c, cluster]
    if isinstance(client, str):
        try:
            c = Client(client)
        except OSError as exc:  # refused, or no answer within distributed.comm.timeouts.connect
            raise InputError(f"--scheduler {client}: no Dask scheduler answers at that address ({exc})") from None
        return c, [c]
    return client, []


def run(recordings, project, *, client=None, out=None, workers: int | None = None, reference=None,
        cache_dir=None, progress: bool = True, echo=print) -> Campaign:
    """Process many recordings with one project's settings on a Dask cluster.

    Args:
        recordings: what :func:`find_recordings` takes (glob, folder or list).
        project: a project file (:func:`vgjax.project.load_project`; ``[tracking] videos``
            and ``[calibration]`` board images are not needed: the recordings bring the
            data, and videos or tracks need ``[calibration] cameras``), or its dict.
        client: a ``dask.distributed.Client``, or a scheduler address
            (``"tcp://host:8786"``); default a ``LocalCluster`` of ``workers``
            single-threaded worker processes (default: one per core), closed at the end.
        out: output folder (default the project's ``output``).
        reference: reference modes to track: a :class:`vgjax.Modes`, a results file
            (``.json`` of :class:`vgjax.Results`), or None (the first recording's modes).
        cache_dir: JAX's persistent compilation cache for the workers (default
            ``OUT/.jax_cache``; on a cluster, a folder every worker can read and write).
        progress: print (``echo``) a line at the start and one per finished recording.

    One run at a time per output folder (:func:`campaign_lock`). Interrupted (Ctrl-C,
    ``KeyboardInterrupt``), it cancels the recordings not yet done, removes their temporary
    folders and re-raises; finished recordings keep their results (a rerun skips them).

    Returns:
        :class:`Campaign` (the table is also in ``OUT/campaign.csv`` and ``campaign.json``,
        the trend plot in ``OUT/trends.png``).

    Raises:
        InputError: no recordings, a bad project or reference, the output folder in use by
            another run, or a scheduler address that does not answer.
    """
    from vgjax.project import load_project
    from vgjax.results import Results

    t_start = time.perf_counter()
    config = project if isinstance(project, dict) else load_project(project, batch=True)
    out = output_folder(out if out is not None else config["output"], "out")
    recs = find_recordings(recordings, exclude=out)
    reference = _reference(reference)
    cache = Path(cache_dir) if cache_dir is not None else out / ".jax_cache"
    with campaign_lock(out):
        _remove_partials(out)  # left by a run that was killed
        cache.mkdir(parents=True, exist_ok=True)
        client, ours = _client(client, workers)
        summaries = {}
        futures, interrupted = {}, False
        try:
            from dask.distributed import as_completed

            if progress:
                nthreads = client.nthreads()
                echo(f"batch: {len(recs)} recordings on {len(nthreads)} worker(s) ({sum(nthreads.values())} threads); "
                     f"results in {out}")
            futures = {client.submit(process_recording, r, config, os.fspath(out), cache_dir=os.fspath(cache),
                                     key=f"vgjax-recording-{k}-{r.name}", pure=False): r for k, r in enumerate(recs)}
            for k, fut in enumerate(as_completed(list(futures)), 1):
                s = _outcome(fut, futures.pop(fut), out)
                summaries[s["name"]] = s
                if progress:
                    note = s.get("error", "") if s["status"] == "error" else f"{s['seconds']:.1f} s"
                    echo(f"batch: {k}/{len(recs)} recordings; {s['name']}: {s['status']} ({note})")
        except KeyboardInterrupt:  # Ctrl-C: stop the recordings not yet done, leave no temporary folders
            interrupted = True
            client.cancel(list(futures))
            raise
        finally:
            for c in ours:
                c.close()
            if interrupted:
                _remove_partials(out)
        ordered = [summaries[r.name] for r in recs]
        results = [(s, Results.load(out / s["result"]) if s["status"] in ("ok", "skipped") else None)
                   for s in ordered]
        rows, reference = track_modes(results, reference)
        files = [out / "campaign.csv", out / "campaign.json", out / "trends.png"]
        _write_table(rows, files[0])
        atomic_write_text(files[1], json.dumps({"recordings": ordered, "table": rows}, indent=2, default=str) + "\n")
        from vgjax import plot

        plot.trends(rows, path=files[2])
        import matplotlib.pyplot as plt

        plt.close("all")
    return Campaign(recordings=ordered, table=rows, reference=reference, files=files,
                    seconds=time.perf_counter() - t_start)


def _reference(reference):
    """:func:`run`'s ``reference``: modes as given, or a results file's."""
    if not isinstance(reference, (str, os.PathLike)):
        return reference
    from vgjax.results import Results

    path = Path(reference)
    if path.suffix.lower() not in ("", ".json"):
        raise InputError(f"reference {os.fspath(path)!r}: expected a results file (.json, as vgjax identify and "
                         "vgjax batch write it; their .csv is a table to read, without the mode shapes)")
    return Results.load(path).modes


#: The file in a campaign's output folder that :func:`campaign_lock` locks.
LOCK_FILE = ".vgjax-batch.lock"


@contextlib.contextmanager
def campaign_lock(out):
    """Hold the lock of a campaign's output folder ``out`` (an exclusive ``flock`` of
    ``OUT/.vgjax-batch.lock``, released when the process ends, however it ends): a second
    :func:`run` on the same folder is an :class:`~vgjax.errors.InputError` instead of
    redoing every recording beside the first. (No lock where ``fcntl`` is missing: Windows.)"""
    try:
        import fcntl
    except ImportError:
        yield
        return
    path = output_folder(out, "out") / LOCK_FILE
    fh = open(path, "a+")
    try:
        fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        fh.seek(0)
        holder = fh.read().strip() or "another process"
        fh.close()
        raise InputError(f"output folder {os.fspath(out)!r} is in use by another vgjax batch ({holder}): wait for it "
                         "to finish, or give another --out") from None
    try:
        fh.seek(0)
        fh.truncate()
        fh.write(f"process {os.getpid()} on {os.uname().nodename}\n")
        fh.flush()
        yield
    finally:
        fcntl.flock(fh, fcntl.LOCK_UN)
        fh.close()
