"""Results of an identification: the modal table, the arrays behind it, and their files.

One :class:`Results` type holds a two-stage or a joint fit. :meth:`Results.save` writes
two files side by side, both atomically:

- ``NAME.json``: the modal table (frequency, damping, standard errors, EMAC, MPC), the
  method, its settings, diagnostics, the cameras, the software versions and the input
  files (size and SHA-256), and the name and SHA-256 of the array file;
- ``NAME.npz``: the arrays (mode shapes, rest positions ``X0``, triangulated positions,
  frame times, tracks).

Floats are written with Python's shortest round-trip representation, so
``Results.load(path)`` gives back the same numbers bit for bit. :meth:`Results.save_csv`
writes the modal table for a spreadsheet, :meth:`Results.save_uff` a Universal File
(datasets 151, 164, 15, 55, 58) for modal software.
"""

from __future__ import annotations

import csv
import dataclasses
import datetime
import hashlib
import io
import json
import math
import os
import platform
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from vgjax import validation
from vgjax.files import atomic_write_bytes, atomic_write_text, npz_bytes, read_json_with_arrays, temporary_path
from vgjax.camera import Camera
from vgjax.eigensystem import Modes
from vgjax.errors import FileFormatError, InputError

__all__ = ["Results", "file_info"]

FORMAT = "vgjax-results"
FORMAT_VERSION = 1
METHODS = ("two-stage", "era", "ssi-cov", "joint")
OBSERVATIONS = ("cameras", "image", "signals")
_HASH_WHOLE_BELOW = 256 * 2**20  # bytes; bigger files: size + hash of the first and last 16 MiB


def file_info(path) -> dict:
    """Identity of an input file: name, size (bytes), modification time and SHA-256.

    Files above 256 MiB (long high-speed recordings) are hashed over their first and last
    16 MiB (``"sha256_head_tail"``), which with the size still tells two files apart.
    """
    path = Path(path)
    try:
        stat = path.stat()
        h = hashlib.sha256()
        with open(path, "rb") as fh:
            if stat.st_size < _HASH_WHOLE_BELOW:
                for block in iter(lambda: fh.read(2**20), b""):
                    h.update(block)
                key = "sha256"
            else:
                h.update(fh.read(16 * 2**20))
                fh.seek(-16 * 2**20, os.SEEK_END)
                h.update(fh.read())
                key = "sha256_head_tail"
    except OSError as exc:
        raise InputError(f"input file {os.fspath(path)!r} cannot be read: {exc.strerror or exc}") from None
    modified = datetime.datetime.fromtimestamp(stat.st_mtime, datetime.timezone.utc).isoformat(timespec="seconds")
    return {"path": os.fspath(path), "bytes": stat.st_size, "modified": modified, key: h.hexdigest()}


def _json_path(path) -> Path:
    """``NAME.json`` for ``NAME`` or ``NAME.json``."""
    path = Path(path)
    return path if path.suffix.lower() == ".json" else path.with_name(path.name + ".json")


def _software() -> dict:
    import vgjax

    return {"vgjax": vgjax.__version__, "jax": jax.__version__, "numpy": np.__version__,
            "python": platform.python_version(), "platform": platform.platform(terse=True)}


def _json_safe(value):
    """NaN/Inf → None (strict JSON), NumPy scalars and arrays → Python numbers and lists."""
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if isinstance(value, (np.ndarray, np.generic, jax.Array)):
        arr = np.asarray(value)
        return _json_safe(arr.tolist()) if arr.ndim else _json_safe(arr.item())
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _missing(value) -> bool:
    return value is None or (isinstance(value, float) and math.isnan(value))


def _floats(values) -> np.ndarray:
    return np.array([np.nan if v is None else v for v in values], dtype=float)


@dataclasses.dataclass(frozen=True, eq=False)
class Results:
    """Identified modes with what is needed to read, check and reproduce them.

    Attributes:
        method: ``"two-stage"`` (triangulate, then ERA or SSI-cov), ``"era"`` (ERA on
            signals), ``"ssi-cov"`` (SSI-cov on ambient signals) or ``"joint"``
            (:func:`vgjax.refine`, :func:`vgjax.refine_signals`).
        modes: :class:`vgjax.Modes`, shapes ``(n, P, 3)`` complex modal amplitudes, mm
            (standard errors ``frequency_std``/``damping_std`` for joint fits); ``(n, P, 2)``
            px for one camera, ``(n, ...)`` in the data's units for signals.
        fs: frame rate, Hz.
        X0: ``(P, 3)`` rest positions of the targets, mm (world frame); one camera:
            ``(P, 2)`` px; signals: the channels' offsets.
        cameras: the cameras the result refers to (the refined ones for a joint fit).
        X: ``(T, P, 3)`` triangulated target positions, mm (NaN where unseen), or None;
            one camera: the undistorted pixel tracks ``(T, P, 2)``; signals: the data ``(T, ...)``.
        times: ``(T,)`` frame times, s, first frame at 0.
        uv: ``(C, T, P, 2)`` the pixel tracks the fit used (NaN = missing), or None.
        X0_std: ``(P, 3)`` standard errors of ``X0`` (joint fits), mm, or None.
        diagnostics: solver figures: for joint fits ``rms_px``, ``n_steps``, ``converged``,
            ``condition_number`` and ``residuals`` (:func:`vgjax.outlier_report`:
            the largest residuals and the per camera and target RMS, where mis-tracks show).
        settings: the options the identification ran with.
        inputs: input files by role (``{"video_0": file_info(...), ...}``).
        software: versions of vgjax, JAX, NumPy and Python that made the result.
        observation: ``"cameras"`` (3D, several cameras), ``"image"`` (one camera's image
            plane) or ``"signals"`` (channels such as accelerometers). units: of the
            shapes, ``X0`` and ``X`` (``"mm"``, ``"px"`` or as the data's file says).
        std_kind: what the table's standard errors are: ``"robust"`` (sandwich, HAC),
            ``"model"`` (inverse Fisher matrix), or None (none given: two-stage, ERA).
            A joint fit's model-based ones are kept in ``diagnostics["model_std"]`` and
            its residual checks in ``diagnostics["residual_checks"]``.
        excitation: ``"free"`` (free decay) or ``"ambient"`` (stationary response).
    """

    method: str
    modes: Modes
    fs: float
    X0: np.ndarray
    cameras: list = dataclasses.field(default_factory=list)
    X: np.ndarray | None = None
    times: np.ndarray | None = None
    uv: np.ndarray | None = None
    X0_std: np.ndarray | None = None
    diagnostics: dict = dataclasses.field(default_factory=dict)
    settings: dict = dataclasses.field(default_factory=dict)
    inputs: dict = dataclasses.field(default_factory=dict)
    software: dict = dataclasses.field(default_factory=_software)
    observation: str = "cameras"
    units: str = "mm"
    std_kind: str | None = None
    excitation: str = "free"

    def __post_init__(self):
        if self.method not in METHODS:
            raise InputError(f"method must be one of {METHODS}, got {self.method!r}")
        if self.observation not in OBSERVATIONS:
            raise InputError(f"observation must be one of {OBSERVATIONS}, got {self.observation!r}")
        validation.positive("fs", self.fs)
        X0 = np.asarray(self.X0, dtype=float)
        if self.observation == "cameras" and (X0.ndim != 2 or X0.shape[1] != 3):
            raise InputError(f"X0 must have shape (P, 3), got {X0.shape}")
        shapes = np.asarray(self.modes.shapes)
        if shapes.shape[1:] != X0.shape:
            raise InputError(f"modes.shapes must have shape (n, *X0.shape) = (n, {', '.join(map(str, X0.shape))}), "
                             f"got {shapes.shape}")
        if self.X is not None and np.asarray(self.X).shape[1:] != X0.shape:
            raise InputError(f"X must have shape (T, {', '.join(map(str, X0.shape))}), got {np.asarray(self.X).shape}")

    # ----------------------------------------------------------------- construction
    @classmethod
    def from_two_stage(cls, cameras, uv, fs: float, modes: Modes, X, *, times=None, settings: dict | None = None,
                       inputs: dict | None = None, excitation: str = "free") -> "Results":
        """Wrap the output ``(modes, X)`` of :func:`vgjax.two_stage`.

        Args:
            cameras: the calibrated cameras. uv: ``(C, T, P, 2)`` tracks, px. fs: Hz.
            modes: shapes ``(n, P, 3)`` mm. X: ``(T, P, 3)`` triangulated positions, mm.
            times: ``(T,)`` s (default ``k / fs``). settings, inputs: recorded as given.
            excitation: ``"free"`` or ``"ambient"``, as the identification took the record.
        """
        X = np.asarray(X, dtype=float)
        with np.errstate(invalid="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # a coordinate NaN in every frame (undetermined)
            X0 = np.nanmean(X, axis=0) if np.isfinite(X).any() else np.full(X.shape[1:], np.nan)
        return cls(method="two-stage", modes=modes, fs=float(fs), X0=X0, cameras=list(cameras), X=X,
                   times=np.arange(len(X)) / fs if times is None else np.asarray(times, float),
                   uv=None if uv is None else np.asarray(uv, float), settings=dict(settings or {}),
                   inputs=dict(inputs or {}), excitation=excitation)

    @classmethod
    def from_fit(cls, fit, uv, fs: float, *, X=None, times=None, settings: dict | None = None,
                 inputs: dict | None = None) -> "Results":
        """Wrap a :class:`vgjax.Fit` of :func:`vgjax.refine` or :func:`vgjax.refine_signals`.

        Args:
            fit: the joint fit. uv: ``(C, T, P, 2)`` the tracks it was fitted to, px (for
                signals: the data ``(T, ...)``, kept as ``X``). fs: Hz.
            X: ``(T, P, 3)`` positions, mm; by default triangulated from ``uv`` with the
                fit's refined cameras (one camera: the undistorted tracks).
        """
        from vgjax.triangulation import triangulate

        observation = fit.layout.observation
        uv = None if uv is None else np.asarray(uv, float)
        checks = {"model_std": {k: np.asarray(v).tolist() for k, v in fit.model_std.items()},
                  "robust_std": {k: np.asarray(v).tolist() for k, v in fit.robust_std.items()}}
        if fit.diagnostics is not None:
            checks["residual_checks"] = fit.diagnostics.summary()
        kinds = {"std_kind": fit.layout.standard_errors, "excitation": fit.layout.excitation}
        if observation != "cameras":
            rms = np.asarray(fit.rms_px)
            diagnostics = {"rms": rms.tolist(), "noise": np.asarray(fit.noise).tolist(),
                           "cost": float(fit.cost), "n_steps": int(fit.n_steps), "converged": fit.converged,
                           "solver_result": int(np.asarray(fit.result)),
                           "condition_number": float(fit.condition_number), **checks}
            if uv is not None:
                from vgjax.joint import outlier_report

                diagnostics["residuals"] = outlier_report(fit, uv, fs, top=10)
                if X is None:  # one camera: the undistorted tracks
                    X = np.asarray(fit.cameras[0].undistort_pixels(uv[0])) if observation == "image" else uv
            if observation == "image":
                diagnostics["rms_px"] = float(rms.reshape(-1)[0])
            return cls(method="joint", modes=fit.modes, fs=float(fs), X0=np.asarray(fit.X0), cameras=list(fit.cameras),
                       X=None if X is None else np.asarray(X, float),
                       times=None if X is None else (np.arange(len(X)) / fs if times is None else np.asarray(times)),
                       uv=uv if observation == "image" else None, X0_std=np.asarray(fit.X0_std),
                       diagnostics=diagnostics, settings=dict(settings or {}), inputs=dict(inputs or {}),
                       observation=observation, units=fit.layout.units, **kinds)
        if X is None and uv is not None:
            X = np.asarray(triangulate(fit.cameras, uv, refine_steps=2))
        diagnostics = {"rms_px": float(fit.rms_px), "cost_px2": float(fit.cost), "n_steps": int(fit.n_steps),
                       "converged": fit.converged, "solver_result": int(np.asarray(fit.result)),
                       "condition_number": float(fit.condition_number),
                       "time_offsets_s": np.asarray(fit.time_offsets).tolist(),
                       "time_offsets_std_s": np.asarray(fit.time_offsets_std).tolist(),
                       "pose_std": np.asarray(fit.pose_std).tolist(), **checks}
        if times is None and X is not None:
            times = np.arange(len(X)) / fs
        if uv is not None:
            from vgjax.joint import outlier_report

            diagnostics["residuals"] = outlier_report(fit, uv, fs, top=10)
        return cls(method="joint", modes=fit.modes, fs=float(fs), X0=np.asarray(fit.X0), cameras=list(fit.cameras),
                   X=None if X is None else np.asarray(X, float), times=None if times is None else np.asarray(times, float),
                   uv=uv, X0_std=np.asarray(fit.X0_std), diagnostics=diagnostics, settings=dict(settings or {}),
                   inputs=dict(inputs or {}), **kinds)

    # ----------------------------------------------------------------- views
    @property
    def n_modes(self) -> int:
        return self.modes.n_modes

    @property
    def displacement(self):
        """``(T, P, 3)`` displacement from the rest positions, mm (None without ``X``)."""
        return None if self.X is None else np.asarray(self.X) - np.asarray(self.X0)[None]

    def table(self) -> list[dict]:
        """The modal table: one dict per mode (frequency Hz, damping ratio, standard errors, EMAC, MPC)."""
        m = self.modes
        rows = []
        for i in range(m.n_modes):
            row = {"mode": i + 1, "frequency_hz": float(m.frequency[i]),
                   "frequency_std_hz": None if m.frequency_std is None else float(m.frequency_std[i]),
                   "damping_ratio": float(m.damping[i]),
                   "damping_std": None if m.damping_std is None else float(m.damping_std[i]),
                   "emac": float(m.emac[i]), "mpc": float(m.mpc[i])}
            rows.append(row)
        return rows

    def __str__(self) -> str:
        what = {"cameras": f"{len(self.X0)} targets", "image": f"{len(self.X0)} points in one view",
                "signals": f"{int(np.prod(np.shape(self.X0)))} channels"}[self.observation]
        head = f"{self.method} identification, {self.n_modes} modes, {what}, fs {self.fs:g} Hz"
        if self.excitation != "free":
            head += f", {self.excitation} excitation"
        if self.std_kind is not None:
            head += f"; standard errors: {self.std_kind}"
        lines = [head, f"{'mode':>4} {'f [Hz]':>10} {'± std':>9} {'ζ [%]':>9} {'± std':>9} {'EMAC':>6} {'MPC':>6}"]
        fmt = lambda v, spec: "—" if _missing(v) else format(v, spec)  # noqa: E731
        for r in self.table():
            lines.append(f"{r['mode']:>4} {r['frequency_hz']:>10.5f} {fmt(r['frequency_std_hz'], '9.1e'):>9} "
                         f"{100 * r['damping_ratio']:>9.4f} "
                         f"{fmt(None if r['damping_std'] is None else 100 * r['damping_std'], '9.4f'):>9} "
                         f"{fmt(r['emac'], '6.3f'):>6} {fmt(r['mpc'], '6.3f'):>6}")
        return "\n".join(lines)

    # ----------------------------------------------------------------- files
    def _arrays(self) -> dict:
        arrays = {"shapes": np.asarray(self.modes.shapes), "X0": np.asarray(self.X0)}
        for name in ("X", "times", "uv", "X0_std"):
            value = getattr(self, name)
            if value is not None:
                arrays[name] = np.asarray(value)
        return arrays

    def save(self, path) -> tuple[Path, Path]:
        """Write ``NAME.json`` (modal table, settings, versions) and ``NAME.npz`` (arrays).

        ``path`` is ``NAME.json`` (or ``NAME``); returns both paths. The array file is
        written first and the JSON, which names it and holds its SHA-256, last, each
        through a temporary file and a rename: a reader finds both or the old pair.
        """
        json_path = _json_path(path)
        npz_path = json_path.with_suffix(".npz")
        if not json_path.parent.is_dir():
            raise InputError(f"results path {os.fspath(json_path)!r}: folder {os.fspath(json_path.parent)!r} "
                             "does not exist")
        blob = npz_bytes(**self._arrays())
        m = self.modes
        doc = {"format": FORMAT, "format_version": FORMAT_VERSION, "method": self.method, "fs_hz": self.fs,
               "n_modes": m.n_modes, "n_targets": int(len(self.X0)), "observation": self.observation,
               "units": f"shapes and X0 in {self.units}; s, Hz, px; damping as a ratio", "shape_units": self.units,
               "modes": self.table(),
               "standard_errors": {"frequency": m.frequency_std is not None, "damping": m.damping_std is not None,
                                   "kind": self.std_kind},
               "excitation": self.excitation,
               "diagnostics": self.diagnostics, "settings": self.settings,
               "inputs": self.inputs, "software": self.software, "cameras": [c.to_dict() for c in self.cameras],
               "arrays": {"file": npz_path.name, "sha256": hashlib.sha256(blob).hexdigest()}}
        atomic_write_bytes(npz_path, blob)
        atomic_write_text(json_path, json.dumps(_json_safe(doc), indent=2, allow_nan=False) + "\n")
        return json_path, npz_path

    @classmethod
    def load(cls, path) -> "Results":
        """Read a result written by :meth:`save` (``NAME.json``; ``NAME.npz`` next to it)."""
        json_path = _json_path(path)
        doc, arrays = read_json_with_arrays(json_path, FORMAT, FORMAT_VERSION, "results")
        try:
            rows = doc["modes"]
            col = lambda key: _floats([r[key] for r in rows])  # noqa: E731
            has_std = doc["standard_errors"]
            std = lambda key, name: jnp.asarray(col(key)) if has_std[name] else None  # noqa: E731
            modes = Modes(frequency=jnp.asarray(col("frequency_hz")), damping=jnp.asarray(col("damping_ratio")),
                          shapes=jnp.asarray(arrays["shapes"]), emac=jnp.asarray(col("emac")),
                          mpc=jnp.asarray(col("mpc")), frequency_std=std("frequency_std_hz", "frequency"),
                          damping_std=std("damping_std", "damping"))
            cameras = [Camera.from_dict(c) for c in doc["cameras"]]
            return cls(method=doc["method"], modes=modes, fs=float(doc["fs_hz"]), X0=arrays["X0"], cameras=cameras,
                       X=arrays.get("X"), times=arrays.get("times"), uv=arrays.get("uv"), X0_std=arrays.get("X0_std"),
                       diagnostics=doc["diagnostics"], settings=doc["settings"], inputs=doc["inputs"],
                       software=doc["software"], observation=doc.get("observation", "cameras"),
                       units=doc.get("shape_units", "mm"), std_kind=has_std.get("kind"),
                       excitation=doc.get("excitation", "free"))
        except (KeyError, TypeError, ValueError) as exc:
            raise FileFormatError(f"results file {os.fspath(json_path)!r} is incomplete or corrupt "
                                  f"({type(exc).__name__}: {exc})") from None

    def save_csv(self, path) -> Path:
        """The modal table as CSV (one row per mode; damping as a ratio; empty cells for missing
        values; the columns ``excitation`` and ``standard_errors`` say what the fit assumed and
        which standard errors the table holds: ``robust``, ``model`` or empty for none)."""
        rows = self.table()
        buffer = io.StringIO()
        head = ["method", "excitation", "standard_errors"]
        writer = csv.DictWriter(buffer, fieldnames=[*head, *rows[0]] if rows else [*head, "mode"], lineterminator="\n")
        writer.writeheader()
        for r in rows:
            writer.writerow({"method": self.method, "excitation": self.excitation,
                             "standard_errors": self.std_kind or "", **{k: "" if _missing(v) else v for k, v in r.items()}})
        atomic_write_text(Path(path), buffer.getvalue())
        return Path(path)

    def save_uff(self, path, *, time_histories: bool = True, normalize: bool = True, binary: bool = False) -> Path:
        """Write a Universal File for modal software (pyuff).

        Datasets: 151 (header), 164 (units: mm, mN, s), 15 (targets as nodes 1..P at
        ``X0``, mm), 55 per mode (complex eigenvalue, first order: the pole λ in rad/s
        in record 8, frequency and damping also in the ID lines; 3 translations per node,
        complex unless every shape is real), and with ``time_histories`` 58 per target and
        axis (displacement from ``X0`` in mm against time in s; NaN where unseen).

        Args:
            path: ``.uff`` (or ``.unv``) file, written atomically.
            normalize: write unit-peak shapes (:meth:`vgjax.Modes.normalized`) instead of
                the free decay's amplitudes in mm.
            binary: dataset 58 in binary form (58b: smaller, full precision) instead of ASCII.

        Reference: the I-DEAS universal file format (SDRC), as implemented by pyuff.
        """
        import pyuff

        path = Path(path)
        if self.observation != "cameras":
            raise InputError(f"UFF export needs 3D mode shapes (several cameras); this result holds "
                             f"{self.observation} shapes in {self.units}: use save_csv / save")
        if path.suffix.lower() not in (".uff", ".unv"):
            raise InputError(f"UFF path {os.fspath(path)!r} must end in .uff or .unv")
        now = datetime.datetime.now()
        date, clock = now.strftime("%d-%b-%y").upper(), now.strftime("%H:%M:%S")
        software = f"vgjax {self.software.get('vgjax', '')}".strip()
        sets = [pyuff.prepare_151(model_name=path.stem, description=f"{self.method} modal identification",
                                  db_app="vgjax", date_db_created=date, time_db_created=clock, version_db1=0,
                                  version_db2=0, file_type=0, date_db_saved=date, time_db_saved=clock,
                                  program=software, date_db_written=date, time_db_written=clock),
                pyuff.prepare_164(units_code=5, units_description="mm, mN, s", temp_mode=1, length=1000.0,
                                  force=1000.0, temp=1.0, temp_offset=273.15)]
        X0 = np.asarray(self.X0)
        seen = np.all(np.isfinite(X0), axis=1)
        nodes = np.nonzero(seen)[0] + 1
        sets.append(pyuff.prepare_15(node_nums=nodes, def_cs=np.zeros(len(nodes), int),
                                     disp_cs=np.zeros(len(nodes), int), color=np.full(len(nodes), 8),
                                     x=X0[seen, 0], y=X0[seen, 1], z=X0[seen, 2]))
        shapes = self.modes.normalized() if normalize else np.asarray(self.modes.shapes)
        poles = np.asarray(self.modes.poles)
        complex_shapes = bool(np.any(np.nan_to_num(shapes.imag) != 0))
        for i in range(self.n_modes):
            f, z = float(self.modes.frequency[i]), float(self.modes.damping[i])
            ok = seen & np.all(np.isfinite(shapes[i]), axis=1)
            s = shapes[i][ok] if complex_shapes else shapes[i][ok].real
            common = dict(id1=f"mode {i + 1}: f = {f:.6g} Hz, damping = {100 * z:.6g} % of critical",
                          id2=f"{self.method} identification ({software})", id3="NONE", id4="NONE", id5="NONE",
                          model_type=1, data_ch=2, spec_data_type=8, n_data_per_node=3, load_case=1, mode_n=i + 1,
                          node_nums=np.nonzero(ok)[0] + 1, r1=s[:, 0], r2=s[:, 1], r3=s[:, 2])
            if complex_shapes:
                sets.append(pyuff.prepare_55(analysis_type=3, data_type=5, eig=complex(poles[i]),
                                             modal_a=0j, modal_b=0j, **common))
            else:
                sets.append(pyuff.prepare_55(analysis_type=2, data_type=2, freq=f, modal_m=0.0, modal_damp_vis=z,
                                             modal_damp_his=0.0, **common))
        if time_histories and self.X is not None:
            D = self.displacement
            t = np.asarray(self.times) if self.times is not None else np.arange(len(D)) / self.fs
            even = len(t) < 2 or np.allclose(np.diff(t), t[1] - t[0], rtol=1e-9, atol=0)
            for p in np.nonzero(seen)[0]:
                for a in range(3):
                    sets.append(pyuff.prepare_58(
                        binary=int(binary), id1=f"target {p + 1} {'XYZ'[a]} displacement", id2=self.method,
                        id3="NONE", id4="NONE", id5="NONE", func_type=1, ver_num=0, load_case_id=0,
                        rsp_ent_name=f"T{p + 1}", rsp_node=int(p + 1), rsp_dir=a + 1, ref_ent_name="NONE",
                        ref_node=0, ref_dir=0, ord_data_type=4, num_pts=len(t), abscissa_spacing=int(even),
                        abscissa_min=float(t[0]), abscissa_inc=float(t[1] - t[0]) if even and len(t) > 1 else 0.0,
                        z_axis_value=0.0, abscissa_spec_data_type=17, abscissa_len_unit_exp=0,
                        abscissa_force_unit_exp=0, abscissa_temp_unit_exp=0,
                        abscissa_axis_units_lab="s", ordinate_spec_data_type=8, ordinate_len_unit_exp=1,
                        ordinate_force_unit_exp=0, ordinate_temp_unit_exp=0,
                        ordinate_axis_units_lab="mm", orddenom_spec_data_type=0, orddenom_len_unit_exp=0,
                        orddenom_force_unit_exp=0, orddenom_temp_unit_exp=0,
                        orddenom_axis_units_lab="NONE", z_axis_spec_data_type=0, z_axis_len_unit_exp=0,
                        z_axis_force_unit_exp=0, z_axis_temp_unit_exp=0,
                        z_axis_axis_units_lab="NONE", data=D[:, p, a].astype(float), x=t.astype(float)))


        tmp = temporary_path(path, path.suffix)
        try:
            tmp.unlink()  # pyuff appends to an existing file
            pyuff.UFF(str(tmp)).write_sets(sets, mode="overwrite")
            os.replace(tmp, path)
        finally:
            tmp.unlink(missing_ok=True)
        return path
