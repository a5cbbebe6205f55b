"""The ``vgjax`` command."""

from __future__ import annotations

import argparse
import json
import sys
import time
import traceback
import warnings
from pathlib import Path

import numpy as np

from vgjax.files import atomic_write_text, output_folder
from vgjax.errors import InputError
from vgjax.excitation import EXCITATIONS
from vgjax.project import DIRECTIONS, identify_signals, identify_tracks, run_project, track_videos, write_identification


#: Shortest ``vgjax demo --duration``, s: a few periods of the 1-2.4 Hz modes (shorter
#: records leave two-stage ERA without a stable mode).
MIN_DEMO_DURATION_S = 3.0


#: ``vgjax batch``'s exit status when some recordings failed (the others' results are written).
BATCH_FAILED = 3
#: Exit status after Ctrl-C (128 + SIGINT, as shells report it).
INTERRUPTED = 130


class _Progress:
    def __init__(self, total: int):
        self.total, self.i, self.t0 = total, 0, time.perf_counter()

    def step(self, what: str):
        self.i += 1
        print(f"[{self.i}/{self.total}] {what} ...", end="", flush=True)
        self.ts = time.perf_counter()

    def done(self, extra: str = ""):
        print(f" done in {time.perf_counter() - self.ts:.1f} s{extra}", flush=True)


def _demo(args) -> int:
    import matplotlib

    matplotlib.use("Agg")

    import equinox as eqx

    import vgjax
    from vgjax import plot, simulate

    noise = (1.0 if args.from_images else 0.1) if args.noise is None else args.noise
    if not noise >= 0:
        raise InputError(f"--noise must be >= 0, got {noise:g}")
    if not args.duration >= MIN_DEMO_DURATION_S:
        raise InputError(f"--duration must be at least {MIN_DEMO_DURATION_S:g} s (ERA needs a few periods of the "
                         f"modes), got {args.duration:g}")
    out = output_folder(args.out, "--out")
    t_start = time.perf_counter()
    prog = _Progress(7 if args.from_images else 5)
    import matplotlib.pyplot as plt

    what = f"{noise:g} % image noise" if args.from_images else f"{noise:g} px noise"
    prog.step(f"simulating the antenna test ({args.duration:g} s at 150 fps, {what})")
    ex = simulate.antenna(noise_px=0.0 if args.from_images else noise, duration=args.duration, seed=args.seed)
    prog.done(f": {ex.uv.shape[2]} targets, {ex.uv.shape[1]} frames, {ex.uv.shape[0]} cameras")
    cameras, uv, times = ex.cameras, ex.uv, None
    truth = ex.truth
    order, rotation = np.arange(truth.X0.shape[0]), np.eye(3)  # tracked target -> truth target; world -> result frame
    if args.from_images:
        cameras, tracks, order = _demo_images(ex, out, prog, noise)
        uv, times = tracks.uv, tracks.times
        rotation = np.asarray(ex.cameras[0].R)  # calibrated world frame = camera 0's frame
    truth_displacement = truth.displacement[:, order] @ rotation.T
    truth_modes = truth.modes
    truth_modes = eqx.tree_at(lambda m: m.shapes, truth_modes, np.asarray(truth_modes.shapes)[:, order] @ rotation.T)
    point = int(np.nonzero(order == 3)[0][0]) if np.any(order == 3) else 0  # truth index 3: the paper's point 4
    prog.step("two-stage identification (triangulate, stabilization diagram, ERA)")
    modes, X, diagram = vgjax.two_stage(cameras, uv, ex.fs, return_diagram=True)
    prog.done(f": {modes.n_modes} modes (ERA on the data decimated {diagram.decimation}x to {diagram.fs:g} Hz, "
              f"{diagram.block_rows} block rows = {diagram.horizon_s:.2f} s)")
    if modes.n_modes == 0:
        raise InputError(f"two-stage identification found no modes in {args.duration:g} s at {noise:g} "
                         f"{'% image noise' if args.from_images else 'px noise'}: a longer --duration or less --noise")
    prog.step("joint refinement of cameras and modes against the pixels")
    fit = vgjax.refine(cameras, uv, ex.fs, modes)
    prog.done(f": {int(fit.n_steps)} steps, rms {float(fit.rms_px):.4f} px"
              + ("" if bool(fit.converged) else " (NOT CONVERGED)"))
    rows = _demo_table(truth, truth_modes, modes, fit)
    prog.step("writing result files and plots")
    from vgjax.results import Results

    settings = {"preset": "antenna", "duration_s": args.duration, "seed": args.seed,
                **({"image_noise_percent": noise, "from_images": True} if args.from_images else {"noise_px": noise}),
                **diagram.settings()}
    two = Results.from_two_stage(cameras, uv, ex.fs, modes, X, times=times,
                                 settings={**settings, "two_stage": "defaults"})
    joint = Results.from_fit(fit, uv, ex.fs, times=times,
                             settings={**settings, "refine": "defaults, started from two-stage"})
    write_identification(out, two, joint, diagram, fmax=3.0)
    plot.displacement(truth.time, two.displacement, point, truth=truth_displacement,
                      path=out / "displacement_point4.png",
                      title=f"target index {point} (the paper's point 4): two-stage triangulation against the truth")
    plot.compare([m.take(vgjax.pair_modes(m, truth_modes)) for m in (two.modes, joint.modes)], labels=["two-stage", "joint"],
                 truth=(truth.frequency, truth.damping), path=out / "two_stage_vs_joint.png")
    plt.close("all")
    doc = {"software": f"vgjax {vgjax.__version__}", "experiment": {**settings, "fs_hz": ex.fs},
           "table": rows, "joint_rms_px": float(fit.rms_px), "joint_steps": int(fit.n_steps),
           "joint_converged": bool(fit.converged), "pairing": "each method's modes paired with the true modes by "
           "vgjax.pair_modes (frequency within 5 %, MAC >= 0.5); null: not identified"}
    atomic_write_text(out / "comparison.json", json.dumps(doc, indent=2, default=float) + "\n")
    prog.done()
    prog.step("done")
    prog.done(f"; total {time.perf_counter() - t_start:.1f} s; files in {out}")
    return 0


def _demo_table(truth, truth_modes, modes, fit) -> list[dict]:
    """Print the demo's table (paper, truth, two-stage, joint) and return its rows.

    Each method's modes are paired with the true ones by frequency and shape
    (:func:`vgjax.pair_modes`), not by position: a missed mode reads "not identified", and
    an estimate no true mode explains is listed below the table."""
    import vgjax
    from vgjax import simulate

    paper = simulate.PAPER_TABLE1
    p2, pj = vgjax.pair_modes(modes, truth_modes), vgjax.pair_modes(fit.modes, truth_modes)
    converged = bool(fit.converged)
    star = "" if converged else "*"
    gap2, gapj = f"{'not identified':^17}", f"{'not identified':^26}"
    print()
    print(f"{'':>4} | {'frequency [Hz]':^58} | {'damping ratio [%]':^59}")
    print(f"{'mode':>4} | {'paper':>6} {'true':>7} {'2-stage':>9} {'err%':>7} {'joint' + star:>9} {'± std':>8} "
          f"{'err%':>7} | {'paper':>6} {'true':>6} {'2-stage':>8} {'err%':>7} {'joint' + star:>8} {'± std':>8} "
          f"{'err%':>7}")
    rows = []
    for i in range(truth.frequency.size):
        ft, zt = float(truth.frequency[i]), float(truth.damping[i])
        row = {"mode": i + 1, "paper_frequency_hz": paper["frequency"][i], "true_frequency_hz": ft,
               "paper_damping_ratio": paper["damping"][i], "true_damping_ratio": zt,
               "two_stage_frequency_hz": None, "two_stage_damping_ratio": None, "joint_frequency_hz": None,
               "joint_frequency_std_hz": None, "joint_damping_ratio": None, "joint_damping_std": None}
        fcell2 = zcell2 = gap2
        fcellj, zcellj = gapj, f"{'not identified':^25}"
        if p2[i] >= 0:
            f2, z2 = float(modes.frequency[p2[i]]), float(modes.damping[p2[i]])
            fcell2 = f"{f2:>9.5f} {100 * (f2 / ft - 1):>7.3f}"
            zcell2 = f"{100 * z2:>8.4f} {100 * (z2 / zt - 1):>7.1f} "
            row.update(two_stage_frequency_hz=f2, two_stage_damping_ratio=z2)
        if pj[i] >= 0:
            j = pj[i]
            fj, zj = float(fit.modes.frequency[j]), float(fit.modes.damping[j])
            sf, sz = float(fit.modes.frequency_std[j]), float(fit.modes.damping_std[j])
            fcellj = f"{fj:>9.6f} {sf:>8.1e} {100 * (fj / ft - 1):>7.4f}"
            zcellj = f"{100 * zj:>8.5f} {100 * sz:>8.5f} {100 * (zj / zt - 1):>7.2f}"
            row.update(joint_frequency_hz=fj, joint_frequency_std_hz=sf, joint_damping_ratio=zj, joint_damping_std=sz)
        print(f"{i + 1:>4} | {paper['frequency'][i]:>6.2f} {ft:>7.4f} {fcell2} {fcellj} | "
              f"{100 * paper['damping'][i]:>6.2f} {100 * zt:>6.3f} {zcell2}{zcellj}")
        rows.append(row)
    for name, m, pairs in (("two-stage", modes, p2), ("joint", fit.modes, pj)):
        extra = [j for j in range(m.n_modes) if j not in set(pairs.tolist())]
        if extra:
            print(f"  {name} also has {', '.join(f'{float(m.frequency[j]):.4f} Hz' for j in extra)}: no true mode "
                  "within 5 % in frequency with MAC >= 0.5")
    if not converged:
        print(f"  * joint fit NOT CONVERGED: it stopped after {int(fit.n_steps)} steps, before its convergence test; "
              "its column is where the solver stopped, not the optimum")
    print()
    return rows


def _demo_images(ex, out: Path, prog, noise_percent: float):
    """``vgjax demo --from-images``: calibrate on rendered board views, render the
    recording, detect, match and track the targets. Returns ``(cameras, tracks, order)``
    with ``order[k]`` the truth index of tracked target ``k``."""
    import cv2

    from vgjax import calibrate, simulate, tracking
    from vgjax.project import ProgressLine

    prog.step("rendering 12 chessboard views per camera; Zhang and stereo calibration")
    folder = out / "board_views"
    folder.mkdir(exist_ok=True)
    paths = [[], []]
    for i, (R, t) in enumerate(simulate.board_poses(12)):
        for c, cam in enumerate(ex.cameras):
            paths[c].append(folder / f"camera{c}_{i:02d}.png")
            cv2.imwrite(str(paths[c][-1]), simulate.render_board(cam, R, t, square=60.0, seed=100 * i + c))
    cal = calibrate.chessboard(paths, board=(9, 6), square=60.0, subpix_window=(5, 5))
    cal.save(out / "cameras.json")
    baseline = float(np.linalg.norm(np.asarray(cal.cameras[1].center)))
    prog.done(f": RMS {cal.rms[0]:.3f} / {cal.rms[1]:.3f} px, baseline {baseline:.1f} mm (true 800)")
    prog.step("rendering the frames; detecting the targets in frame 0, matching them, tracking")
    print(flush=True)
    videos = [simulate.render(ex, c, noise=20.0 * noise_percent) for c in range(len(ex.cameras))]
    uv0 = tracking.match_targets(cal.cameras, [tracking.detect_targets(v[0]) for v in videos])
    tracks = tracking.track(videos, uv0, progress=ProgressLine("  tracking", stream=sys.stdout),
                         checkpoint=out / "tracks.checkpoint.npz")
    tracks.save(out / "tracks.npz")
    uv_true = videos[0].uv_true[0]  # each tracked target's truth index, from camera 0's first frame
    order = np.argmin(np.linalg.norm(uv0[0][:, None] - uv_true[None], axis=-1), axis=1)
    prog.done(f": {uv0.shape[1]} targets matched; {tracks.summary()}")
    return cal.cameras, tracks, order


def _length_mm(text: str, name: str) -> float:
    """``"30mm"``, ``"3cm"``, ``"0.03m"`` or ``"30"`` (mm) → mm."""
    units = {"mm": 1.0, "cm": 10.0, "m": 1000.0}
    t = text.strip().lower()
    for unit in ("mm", "cm", "m"):
        if t.endswith(unit):
            t, scale = t[: -len(unit)], units[unit]
            break
    else:
        scale = 1.0
    try:
        value = float(t) * scale
    except ValueError:
        raise InputError(f"{name} must be a length such as 30mm, 3cm or 0.03m, got {text!r}") from None
    if not value > 0:
        raise InputError(f"{name} must be a positive length, got {text!r}")
    return value


def _ints(text: str, name: str, counts) -> tuple[int, ...]:
    """``"4,8,600,28"`` -> ``(4, 8, 600, 28)``; ``counts`` the numbers of values allowed."""
    try:
        values = tuple(int(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) not in counts:
        form = {(4,): "X,Y,W,H (four whole pixels)", (1, 2): "H or H,W (odd whole pixels)"}[tuple(counts)]
        raise InputError(f"{name} must be {form}, got {text!r}")
    return values


def _board(text: str) -> tuple[int, int]:
    try:
        cols, rows = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise InputError(f"--board must be COLUMNSxROWS, e.g. 9x6, got {text!r}") from None
    return cols, rows


def _camera_images(items: list[str]) -> list:
    """Folders or quoted glob patterns: one camera each; plain files: one camera together."""
    import glob

    if all(Path(i).is_file() for i in items):
        return [items]
    cameras = []
    for item in items:
        if Path(item).is_dir():
            cameras.append(item)
        elif any(ch in item for ch in "*?["):
            files = sorted(glob.glob(item))
            if not files:
                raise InputError(f"IMAGES: pattern {item!r} matches no files")
            cameras.append(files)
        else:
            raise InputError(f"IMAGES: {item!r} is neither an image file, a folder nor a glob pattern; give one "
                             "folder or quoted pattern per camera, or the image files of one camera")
    return cameras


def _calibrate(args) -> int:
    from vgjax import calibrate

    out = Path(args.output)
    if out.suffix.lower() not in (".json", ".yml", ".yaml", ".xml"):
        raise InputError(f"-o {str(out)!r}: the cameras file must end in .json, .yml, .yaml or .xml")
    if not out.absolute().parent.is_dir():
        raise InputError(f"-o {args.output!r}: folder {str(out.parent)!r} does not exist")
    images = _camera_images(args.images)
    square = _length_mm(args.square, "--square")
    t0 = time.perf_counter()
    print(f"calibrating {len(images)} camera(s) ...", flush=True)
    if args.charuco:
        cal = calibrate.charuco(images, board=_board(args.board), square=square,
                                marker=_length_mm(args.marker, "--marker") if args.marker else 0.75 * square,
                                dictionary=args.dictionary, fix_aspect_ratio=args.fix_aspect_ratio)
    else:
        cal = calibrate.chessboard(images, board=_board(args.board), square=square,
                                   fix_aspect_ratio=args.fix_aspect_ratio, refine=args.refine)
    print(cal.summary())
    cal.save(out)
    print(f"wrote {out} in {time.perf_counter() - t0:.1f} s")
    return 0


#: ``vgjax track`` flags that are fields of the methods' options (TargetOptions, SubsetOptions).
_TRACK_SETTINGS = ("kind", "half_window", "max_jump_px", "min_quality", "min_correlation", "reference_frames", "warp",
                   "search_px", "interpolation", "max_iterations", "rereference_px")


def _track(args) -> int:
    import vgjax

    out = Path(args.output)
    if out.suffix.lower() != ".npz":
        raise InputError(f"-o {args.output!r}: the tracks file must end in .npz")
    if args.max_targets < 1:
        raise InputError(f"--max-targets must be a positive number of targets, got {args.max_targets}")
    if args.kind not in (None, "corner") and not args.points:
        raise InputError(f"--kind {args.kind} targets are not detected automatically (only corner targets are): "
                         "give their start pixels with --points")
    if not out.absolute().parent.is_dir():
        raise InputError(f"-o {args.output!r}: folder {str(out.parent)!r} does not exist")
    cameras = vgjax.load_cameras(args.cameras) if args.cameras else None
    t0 = time.perf_counter()
    subset_method = args.method != "targets"
    if not subset_method and (args.roi or args.grid):
        raise InputError("--roi and --grid are for --method lk or sof (target-less)")
    settings = {name: getattr(args, name) for name in _TRACK_SETTINGS if getattr(args, name) is not None}
    if args.subset:
        subset = _ints(args.subset, "--subset", (1, 2))
        settings["subset"] = subset * 2 if len(subset) == 1 else subset
    if args.direction:
        settings["direction"] = DIRECTIONS[args.direction]
    try:  # the method's settings, named as the flags
        options = vgjax.tracking.method_options(args.method, explicit=True, **settings)
    except InputError as exc:
        name = str(exc).split(" ", 1)[0]
        raise InputError(f"--{name.replace('_', '-')} {str(exc).split(' ', 1)[1]}" if name in settings
                         else str(exc)) from None
    tracks, _ = track_videos(args.videos, cameras=cameras, points=args.points, fs=args.fs,
                             max_targets=args.max_targets, depth_range_mm=args.depth_range, method=args.method,
                             roi=_ints(args.roi, "--roi", (4,)) if args.roi else None, grid=args.grid,
                             options=options, progress=not args.quiet, echo=print,
                             checkpoint=None if subset_method else out.with_name(out.stem + ".checkpoint.npz"))
    tracks.save(out)
    print(f"{tracks.summary()}; wrote {out} in {time.perf_counter() - t0:.1f} s")
    return 0


def _identify(args) -> int:
    import vgjax
    from vgjax.io import load_signals
    from vgjax.results import file_info
    from vgjax.tracking import Tracks

    if args.signals:
        if args.tracks is not None or args.cameras is not None:
            raise InputError("--signals takes no tracks file or --cameras")
        y, fs, names = load_signals(args.signals, fs=args.fs)
    elif args.tracks is None:
        raise InputError("identify needs a tracks file (with --cameras), or --signals FILE for channels")
    else:
        tracks = Tracks.load(args.tracks)
        if args.cameras is None and tracks.uv.shape[0] != 1:
            raise InputError(f"{args.tracks} holds {tracks.uv.shape[0]} cameras: give their --cameras file")
    if not args.signals and args.cameras is None:  # one view, no cameras: its displacements are the signals
        y, names = tracks.channels()
        fs = tracks.fs
    elif not args.signals:
        cameras = vgjax.load_cameras(args.cameras)
        if len(cameras) != tracks.uv.shape[0]:
            raise InputError(f"{args.tracks} holds {tracks.uv.shape[0]} camera(s) but {args.cameras} has "
                             f"{len(cameras)}")
    out = output_folder(args.out, "--out")
    t0 = time.perf_counter()
    options = dict(joint=not args.no_joint, robust=args.robust, excitation=args.excitation,
                   echo=None if args.quiet else print)
    if args.signals or args.cameras is None:
        source = args.signals or args.tracks
        two, joint, diagram = identify_signals(y, fs, names=names, inputs={"signals": file_info(source)},
                                               settings={"command": "identify --signals" if args.signals else
                                                         "identify (one view, image-plane displacements)"},
                                               response=args.response, **options)
    else:
        two, joint, diagram = identify_tracks(tracks, cameras, inputs={"tracks": file_info(args.tracks),
                                                                       "cameras": file_info(args.cameras)},
                                              settings={"command": "identify"}, **options)
    check = diagram.excitation_check
    print(check.describe() if check is not None else f"excitation: {diagram.excitation} (as given)")
    print(two)
    if joint is not None:
        print(joint)
    write_identification(out, two, joint, diagram, fmax=args.fmax)
    print(f"wrote results to {out} in {time.perf_counter() - t0:.1f} s")
    return 0


def _batch(args) -> int:
    from vgjax import batch

    if args.workers is not None and args.workers < 1:
        raise InputError(f"--workers must be >= 1, got {args.workers}")
    if args.scheduler and args.workers is not None:
        raise InputError("--workers sizes the local cluster; an existing cluster (--scheduler) has its own workers")
    recordings = args.recordings[0] if len(args.recordings) == 1 else args.recordings
    campaign = batch.run(recordings, args.project, client=args.scheduler, out=args.out, workers=args.workers,
                         reference=args.reference, progress=not args.quiet)
    done = sum(r["status"] in ("ok", "skipped") for r in campaign.recordings)
    skipped = sum(r["status"] == "skipped" for r in campaign.recordings)
    print(f"{done}/{len(campaign.recordings)} recordings identified ({skipped} from an earlier run), "
          f"{len(campaign.failed)} failed; wrote {campaign.files[0]} and {campaign.files[2]} in {campaign.seconds:.1f} s")
    for r in campaign.failed:
        print(f"  failed: {r['name']}: {r['error']}")
    return BATCH_FAILED if campaign.failed else 0


def _design(args) -> int:
    from vgjax.project import plan_test

    t0 = time.perf_counter()
    done = plan_test(args.project)
    print(f"wrote {', '.join(str(f) for f in done['files'])} in {time.perf_counter() - t0:.1f} s")
    return 0


def _run(args) -> int:
    t0 = time.perf_counter()
    done = run_project(args.project, progress=not args.quiet)
    print(f"wrote {len(done['files'])} files to {done['files'][-1].parent} in {time.perf_counter() - t0:.1f} s")
    return 0


def _fullfield(args) -> int:
    from vgjax.project import write_full_field

    if not args.factor > 1:
        raise InputError(f"--factor must be > 1, got {args.factor:g}")
    roi = _ints(args.roi, "--roi", (4,)) if args.roi else None
    t0 = time.perf_counter()
    files = write_full_field(args.video, args.out, fs=args.fs, roi=roi, excitation=args.excitation,
                             wavelength_px=args.wavelength, max_channels=args.max_channels, factor=args.factor,
                             echo=print if not args.quiet else None)
    print(f"wrote {len(files)} files to {args.out} in {time.perf_counter() - t0:.1f} s")
    return 0


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (``vgjax: error: ...``, exit 2), like every other error."""

    def error(self, message):
        self.exit(2, f"vgjax: error: {message} (see: {self.prog} --help)\n")


def main(argv=None) -> int:
    """Entry point of the ``vgjax`` console script."""
    parser = _Parser(prog="vgjax", description="Videogrammetric modal identification in JAX.")
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="simulate the seed paper's antenna test and identify its modes")
    demo.add_argument("--out", default="vgjax-demo", help="output folder (default: vgjax-demo)")
    demo.add_argument("--noise", type=float, help="pixel noise, px (default 0.1); with --from-images the image "
                                                  "noise, %% of the target contrast (default 1)")
    demo.add_argument("--from-images", action="store_true",
                      help="start from rendered images: calibrate on board views, detect, match and track")
    demo.add_argument("--duration", type=float, default=60.0, help="record length, s (default 60)")
    demo.add_argument("--seed", type=int, default=0, help="random seed of the simulated noise (default 0)")
    demo.set_defaults(run=_demo)
    cal = sub.add_parser("calibrate", help="camera intrinsics and relative poses from board images")
    cal.add_argument("images", nargs="+", metavar="IMAGES",
                     help="one folder or quoted glob pattern per camera (images matched by sorted position), "
                          "or the image files of a single camera")
    cal.add_argument("--board", default="9x6", help="inner corners COLUMNSxROWS (ChArUco: squares), default 9x6")
    cal.add_argument("--square", default="30mm", help="square side, e.g. 30mm (default), 3cm, 0.03m")
    cal.add_argument("--charuco", action="store_true", help="the board is a ChArUco board")
    cal.add_argument("--marker", help="ChArUco marker side (default 0.75 of the square)")
    cal.add_argument("--dictionary", default="DICT_4X4_50", help="ChArUco dictionary (default DICT_4X4_50)")
    cal.add_argument("--fix-aspect-ratio", action="store_true", help="fx = fy")
    cal.add_argument("--refine", default="opencv", choices=["opencv", "vgjax"],
                     help="chessboard corners' subpixel step: cv2.cornerSubPix (default) or vgjax's X-junction fit")
    cal.add_argument("-o", "--output", default="cameras.json", help="cameras file: .json, .yml or .xml")
    cal.set_defaults(run=_calibrate)
    trk = sub.add_parser("track", help="track targets through synchronised videos")
    trk.add_argument("videos", nargs="+", metavar="VIDEO", help="one video per camera (.cih/.cine/video/image folder)")
    trk.add_argument("--cameras", help="cameras file (to match detected targets between cameras)")
    trk.add_argument("--points", help="start pixels (C, P, 2) as .json or .npy; default: detect and match")
    trk.add_argument("--fs", type=float, help="frame rate, Hz: needed for image folders (they carry none); for a "
                                              "video file it overrides the rate the file states (a container's "
                                              "rate is often a playback rate, not the camera's)")
    trk.add_argument("--kind", choices=["corner", "dot"], help="targets: target kind (default corner)")
    trk.add_argument("--max-targets", type=int, default=100, help="at most this many detected targets")
    trk.add_argument("--depth-range", type=float, nargs=2, metavar=("NEAR", "FAR"),
                     help="depth of the structure in camera 0, mm (helps the epipolar matching)")
    trk.add_argument("--half-window", type=int, help="targets: target window half-size, px (default 5)")
    trk.add_argument("--max-jump-px", type=float, help="targets: coarse search radius per frame, px (default 3)")
    trk.add_argument("--min-quality", type=float, help="targets: lowest corner quality (contrast-to-noise) kept "
                                                       "(default 8)")
    trk.add_argument("--min-correlation", type=float, help="lowest correlation that counts as found (default "
                                                           "0.5 targets' coarse step, 0.8 subsets' ZNCC)")
    trk.add_argument("--method", default="targets", choices=["targets", "lk", "sof"],
                     help="targets (default), or target-less subsets: lk (Lucas-Kanade) or sof (simplified optical "
                          "flow) for stripes, speckle, texture")
    trk.add_argument("--roi", metavar="X,Y,W,H",
                     help="lk/sof: where points are chosen in camera 0, px (default the whole frame)")
    trk.add_argument("--grid", type=int, metavar="STEP", help="lk/sof: grid step of the points, px "
                                                                  "(default half the subset)")
    trk.add_argument("--subset", metavar="H[,W]",
                     help="lk/sof: odd subset size, px (default 11)")
    trk.add_argument("--direction", choices=sorted(DIRECTIONS),
                     help="lk/sof: gradient = the 1-D mode for stripes, 2d = both components (default auto: "
                          "sof 1-D, lk 2-D)")
    trk.add_argument("--reference-frames", type=int, help="lk/sof: mean of this many frames as the reference "
                                                          "(default 1)")
    trk.add_argument("--warp", choices=["translation", "affine"], help="lk: subset warp (default translation)")
    trk.add_argument("--search-px", type=int, help="lk: coarse ZNCC search radius, px (default 2; 0: none)")
    trk.add_argument("--interpolation", choices=["bspline", "bicubic"], help="lk: image interpolation "
                                                                            "(default bspline)")
    trk.add_argument("--max-iterations", type=int, help="lk: Gauss-Newton iterations per frame (default 20)")
    trk.add_argument("--rereference-px", type=float, help="sof: displacement that takes a new reference, px "
                                                          "(default 0.25)")
    trk.add_argument("--quiet", action="store_true", help="no progress line")
    trk.add_argument("-o", "--output", default="tracks.npz", help="tracks file (.npz)")
    trk.set_defaults(run=_track)
    ide = sub.add_parser("identify", help="two-stage, then joint identification of tracked targets (or of "
                                          "signals: ERA, then the maximum-likelihood fit)")
    ide.add_argument("tracks", nargs="?", help="tracks file from `vgjax track`")
    ide.add_argument("--cameras", help="cameras file (with a tracks file; without, a one-camera tracks file is "
                                        "identified as signals: its image-plane displacements, px)")
    ide.add_argument("--signals", metavar="FILE", help="channels instead of tracks: columns in .csv, .txt or .asc "
                                                       "(optional header, time column t) or .npz (array y)")
    ide.add_argument("--fs", type=float, help="sampling rate of --signals, Hz (needed unless the file has a time column "
                                              "or fs; where it has one, --fs must agree with it)")
    ide.add_argument("--out", default="vgjax-results", help="output folder (default vgjax-results)")
    ide.add_argument("--no-joint", action="store_true", help="two-stage (ERA) only")
    ide.add_argument("--robust", choices=["huber", "cauchy"], help="robust loss of the joint fit (free decays)")
    ide.add_argument("--excitation", default="auto", choices=list(EXCITATIONS),
                     help="free (free decay: ERA, then the deterministic modal fit), ambient (output-only, "
                          "stationary: SSI-cov, then the spectral maximum-likelihood fit), or auto (default: "
                          "decided from the data, and printed)")
    ide.add_argument("--response", default="displacement", choices=["displacement", "velocity", "acceleration"],
                     help="what ambient signals measure (default displacement; accelerometers: acceleration)")
    ide.add_argument("--fmax", type=float, help="upper frequency of the stabilization plot, Hz")
    ide.add_argument("--quiet", action="store_true", help="no progress lines")
    ide.set_defaults(run=_identify)
    run = sub.add_parser("run", help="calibrate, track and identify as a project file says")
    run.add_argument("project", help="project file (.toml); see vgjax.project")
    run.add_argument("--quiet", action="store_true", help="no progress line")
    run.set_defaults(run=_run)
    bat = sub.add_parser("batch", help="many recordings with one project's settings, on Dask; resumable, with "
                                       "a campaign table and trend plots",
                         epilog=f"exit status: 0 when every recording was identified, {BATCH_FAILED} when some failed "
                                "(the table lists them), 2 for a usage error")
    bat.add_argument("recordings", nargs="+", help="a quoted glob, a folder of recordings, or recording paths "
                                                    "(folders of videos, tracks .npz, signals .csv/.txt/.asc/.npz)")
    bat.add_argument("--project", required=True, help="project file (.toml): [calibration] cameras, [tracking], "
                                                      "[identification] settings")
    bat.add_argument("--out", help="output folder (default: the project's output)")
    bat.add_argument("--scheduler", metavar="ADDRESS", help="run on an existing Dask cluster (tcp://HOST:PORT)")
    bat.add_argument("--workers", type=int, help="local cluster size (default: one worker per core)")
    bat.add_argument("--reference", help="results file (.json) whose modes are tracked (default: the first "
                                         "recording's)")
    bat.add_argument("--quiet", action="store_true", help="no progress lines")
    bat.set_defaults(run=_batch)
    des = sub.add_parser("design", help="plan a test: camera layout, frame rate and record length that minimise "
                                        "the damping bound for predicted modes")
    des.add_argument("project", help="project file (.toml) with [calibration] cameras (the start) and [design]")
    des.set_defaults(run=_design)
    ful = sub.add_parser("fullfield", help="full-field modes of one video: a displacement at every pixel, "
                                           "mode-shape maps and magnified videos")
    ful.add_argument("video", metavar="VIDEO", help="the video (.cih/.cine/video file/image folder)")
    ful.add_argument("--fs", type=float, help="frame rate, Hz: needed for image folders; for a video file it "
                                              "overrides the rate the file states")
    ful.add_argument("--roi", metavar="X,Y,W,H", help="the region processed, px (default the whole frame)")
    ful.add_argument("--excitation", choices=EXCITATIONS, default="auto",
                     help="free decay or ambient response (default auto: decided from the data)")
    ful.add_argument("--wavelength", type=float, default=8.0, help="the phase filters' wavelength, px (default 8)")
    ful.add_argument("--max-channels", type=int, default=400, help="pixels identified as channels (default 400)")
    ful.add_argument("--factor", type=float, default=20.0, help="magnification of each mode's video (default 20)")
    ful.add_argument("--out", default="vgjax-fullfield", help="output folder (default: vgjax-fullfield)")
    ful.add_argument("--quiet", action="store_true", help="no progress lines")
    ful.set_defaults(run=_fullfield)
    for command in (demo, cal, trk, ide, run, bat, des, ful):  # `vgjax demo --debug` as well as `vgjax --debug demo`
        command.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help="show tracebacks on errors")
    args = parser.parse_args(argv)
    shown = warnings.showwarning
    if not args.debug:  # warnings as one line each, like the errors
        warnings.showwarning = lambda message, category, *rest, **kw: print(
            f"vgjax: warning: {message} ({category.__name__})", file=sys.stderr)
    try:
        return args.run(args)
    except KeyboardInterrupt:
        if args.debug:
            traceback.print_exc()
        print("vgjax: interrupted", file=sys.stderr)
        return INTERRUPTED
    except InputError as exc:
        if args.debug:
            traceback.print_exc()
        print(f"vgjax: error: {exc}", file=sys.stderr)
        return 2
    except Exception as exc:  # internal error: one line unless --debug
        if args.debug:
            raise
        print(f"vgjax: internal error: {type(exc).__name__}: {exc} (rerun with --debug for the traceback)",
              file=sys.stderr)
        return 1
    finally:
        warnings.showwarning = shown


if __name__ == "__main__":
    sys.exit(main())
