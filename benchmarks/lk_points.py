"""Lucas–Kanade against pyidi 1.4's at point counts from 50 to 2000, with its roofline.

On both real clips of `tests/data/pyidi_beam_video` (the Photron showcase, 640 × 40 px,
75 frames; the Phantom clip, 256 × 32 px, 235 frames), the most precise ``P`` points of a
1-px grid on the stripes' edges (`vgjax.tracking.select_points(..., direction="gradient")`),
the same for both tools, 9 × 9 subsets (pyidi's `roi_size`):

1. **Throughput**, warm, from the file to displacements: vgjax's LK in the 1-D mode (its
   default on stripes, `direction="gradient"`) and pyidi's LK (its numba kernel, one
   process: its fastest here, `benchmarks/results/targetless.md`). Each round times both
   tools in turn (median of `--repeats` calls each); the ratio is per round, the table gives
   its range over `--rounds` rounds.
2. **The roofline of one subset evaluation** (sample the frame at a subset's displacement
   by 4 × 4-tap B-spline interpolation, its ZNSSD residual, the Gauss–Newton step): the
   first pass's time per evaluation in the 1-D mode (its rank-one step), as track runs it
   (`subsets.frames_per_step` frames at a time: 8 up to 128 points, 1 from 513), the slope
   of its time over 1 and 5 iterations (at a tolerance of 0, so that every subset runs them
   all: at its own, most stop after 2 or 3), against its arithmetic (`8 h (w + 3) + 8 h w`
   flops of the separable interpolation, `21 h w` of the residual and the step) at the
   machine's matrix-product rate in the tracker's image
   dtype (`vgjax.tracking.subsets.LK_IMAGE_DTYPE`, float32), and its window read
   (`(h + 3)(w + 3)` values of it) at the read bandwidth (both measured in the same run;
   a clip's frames fit in the cache, so memory bandwidth is not what limits it).
3. **A large frame**: a synthetic 1024 × 1024 video (256 frames of a blurred random texture
   moving by sub-pixel shifts, `cv2.warpAffine`), up to 50 and 500 points in a 200 × 200 px
   region of it: what a few points in a megapixel camera's frames cost (no roofline row:
   the same subsets as above).
4. With `--baseline-tree DIR` (another vgjax checkout), the displacements of that code on
   the same points (this tree's selection, passed to both): the median over points of the
   correlation with this tree's (the goal: unchanged) and its time, in the same rounds.

    python benchmarks/lk_points.py [--rounds 3] [--repeats 3] [--baseline-tree DIR]

Needs the `bench` extra (pyidi).
"""

import argparse
import atexit
import functools
import json
import shutil
import tempfile
import warnings
from pathlib import Path

import numpy as np
from _common import baseline_command, load_average, median_time, report, run_in_tree, span

DATA = Path(__file__).parent.parent / "tests" / "data" / "pyidi_beam_video"
LARGE = "synthetic 1024 x 1024"
CLIPS = ("data_showcase.cih", "data_small_cine.cine", LARGE)
POINTS = {"data_showcase.cih": (50, 200, 500, 1000, 2000), "data_small_cine.cine": (50, 200, 500, 1000, 2000),
          LARGE: (50, 500)}
SUBSET = (9, 9)


@functools.cache
def clip_video(name):
    """The clip ``name`` of :data:`CLIPS` as a vgjax video (the large frame rendered here, once)."""
    from vgjax import io

    if name == LARGE:
        import cv2

        rng = np.random.default_rng(0)
        texture = cv2.GaussianBlur(rng.normal(128.0, 40.0, (1024, 1024)), (0, 0), 1.5)
        frames = np.stack([np.clip(cv2.warpAffine(texture, np.array([[1.0, 0.0, s], [0.0, 1.0, 0.5 * s]]), (1024, 1024),
                                                  flags=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)
                                   + rng.normal(0.0, 1.0, texture.shape), 0, 255)
                           for s in 0.5 * np.sin(2 * np.pi * 3.0 * np.arange(256) / 150.0)]).astype(np.uint8)
        return io.ArrayVideo(frames, 150.0, name=LARGE)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return io.open_video(DATA / name)


@functools.cache
def clip_points(name, count):
    from vgjax import tracking

    video = clip_video(name)
    if name == LARGE:  # texture in both directions: the 2-D points of a region
        return tracking.select_points(video[0], subset=SUBSET, roi=(412, 412, 200, 200), max_points=count)
    return tracking.select_points(video[0], subset=SUBSET, direction="gradient", grid=1, max_points=count,
                                  max_std_px=1.0)


def vgjax_lk(name, points):
    from vgjax import tracking

    direction = None if name == LARGE else "gradient"
    tracks = tracking.track(clip_video(name), points, method="lk", direction=direction, subset=SUBSET)
    return tracks.uv[0, :, :, 1] - points[None, :, 1]  # (T, P) vertical (across the stripes)


@functools.cache
def _pyidi_reader(name):
    import pyidi

    if name != LARGE:
        return pyidi.VideoReader(str(DATA / name))
    root = tempfile.mkdtemp()
    atexit.register(shutil.rmtree, root, True)
    return pyidi.VideoReader(clip_video(name)[:], root=root, fps=150.0)


def _pyidi_lk(name, points):
    import pyidi

    m = pyidi.LucasKanade(_pyidi_reader(name))
    m.configure(roi_size=SUBSET, show_pbar=False, verbose=0, processes=1)
    m.set_points(np.round(points[:, ::-1]).astype(int))  # pyidi: (row, column)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return np.asarray(m.get_displacements(autosave=False))[..., 0].T  # (T, P) rows = v


def measure(repeats: int, out_path: str | None = None, points_path: str | None = None) -> dict:
    """vgjax's warm LK time per clip and point count (this process's vgjax); with
    ``out_path``, its displacements saved there (``.npz``); with ``points_path``, the points
    read from there (the parent's selection: every tree tracks the same points), else
    selected here."""
    import vgjax

    given = dict(np.load(points_path)) if points_path else {}
    times, disp = {}, {}
    for name in CLIPS:
        for count in POINTS[name]:
            key = f"{name}:{count}"
            points = given[key] if given else clip_points(name, count)
            disp[key] = vgjax_lk(name, points)
            times[key] = median_time(lambda: vgjax_lk(name, points), repeats, warmup=0)
    if out_path:
        np.savez(out_path, **disp)
    return {"vgjax": str(Path(vgjax.__file__).parent), "times": times}


def _correlation(a, b):
    """Median over points of the correlation of two ``(T, P)`` displacements (frames where both are
    finite, mean removed); and the largest absolute difference, px."""
    r = []
    for p in range(a.shape[1]):
        ok = np.isfinite(a[:, p]) & np.isfinite(b[:, p])
        if ok.sum() < 3:
            continue
        x, y = a[ok, p] - a[ok, p].mean(), b[ok, p] - b[ok, p].mean()
        denominator = np.sqrt(np.sum(x * x) * np.sum(y * y))
        r.append(np.sum(x * y) / denominator if denominator > 0 else float(np.allclose(x, y)))
    both = np.isfinite(a) & np.isfinite(b)
    return float(np.median(r)), float(np.max(np.abs(a[both] - b[both]))) if both.any() else float("nan")


def roofline(name: str, count: int, repeats: int) -> dict:
    """The first pass's time per subset evaluation (slope over 1 and 5 iterations), its flops and bytes."""
    import jax

    from vgjax.tracking import subsets

    points = clip_points(name, count)
    step = subsets.frames_per_step(len(points))
    frames, arrays = first_pass_inputs(name, points, step)

    def first_pass(iterations):  # tolerance 0: every subset runs all its iterations
        return median_time(lambda: jax.block_until_ready(subsets._lk_chunk(
            *arrays, 0.5, 0.0, size=SUBSET, warp="translation", interpolation="bspline", search=0,
            max_iterations=iterations, one_d=True, frames_per_step=step)), repeats)  # the 1-D mode, as track takes it

    per_iteration = (first_pass(5) - first_pass(1)) / 4
    return {"evaluation_s": per_iteration / (len(points) * len(frames)), **evaluation_cost()}


def first_pass_inputs(name: str, points, step: int = 1):
    """The first 128 frames of clip ``name`` (whole blocks of ``step``) and the 1-D first
    pass's arrays for ``points`` as track_subsets makes them (float32 images, the
    reference its first frame, a state at rest): ``(frames, (coeffs, corners, templ, grad,
    directions, offsets, state))``, for ``vgjax.tracking.subsets._lk_chunk``."""
    import jax
    import jax.numpy as jnp

    from vgjax.tracking import subsets

    video = clip_video(name)
    frames = np.asarray(video[:min(len(video), 128) // step * step])
    pad = subsets.frame_pad(SUBSET, 2)  # track's default search_px
    setup = subsets.SubsetSetup(frames[0].astype(np.float64), points, SUBSET, "gradient", pad, "bspline")
    image = subsets.LK_IMAGE_DTYPE
    return frames, (jax.device_put(subsets.padded_coefficients(frames, "bspline", pad, image)),
                    jnp.asarray(setup.corners, dtype=jnp.int32), jnp.asarray(setup.templ, image),
                    jnp.asarray(setup.grad, image), jnp.asarray(setup.directions, image), jnp.asarray(setup.offset),
                    (jnp.zeros((len(points), 2)), jnp.zeros((len(points), 2))))


def evaluation_cost() -> dict:
    """One subset evaluation's ``flops`` (the separable interpolation, the residual and the step)
    and the ``bytes`` of its window, in the tracker's image dtype."""
    from vgjax.tracking.subsets import LK_IMAGE_DTYPE

    h, w = SUBSET
    return {"flops": 8 * h * (w + 3) + 8 * h * w + 21 * h * w,
            "bytes": np.dtype(LK_IMAGE_DTYPE).itemsize * (h + 3) * (w + 3)}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--baseline-tree", help="another vgjax checkout: its displacements and times alongside")
    parser.add_argument("--measure", help=argparse.SUPPRESS)  # a child process: where to save its displacements
    parser.add_argument("--points", help=argparse.SUPPRESS)  # a child process: the points to track
    args = parser.parse_args()
    if args.measure:
        print(json.dumps(measure(args.repeats, args.measure, args.points)))
        return
    from joint_step import bandwidth, matmul_rate

    load_start = load_average()
    keys = [f"{name}:{count}" for name in CLIPS for count in POINTS[name]]
    runs = {k: {"vgjax": [], "pyidi": [], "baseline": []} for k in keys}
    with tempfile.TemporaryDirectory() as tmp:
        ours_file, theirs_file, points_file = (Path(tmp) / f for f in ("this.npz", "baseline.npz", "points.npz"))
        np.savez(points_file, **{k: clip_points(k.split(":")[0], int(k.split(":")[1])) for k in keys})
        for round_ in range(args.rounds):  # interleaved: every side sees the same machine load
            sides = [(None, ours_file)] + ([(args.baseline_tree, theirs_file)] if args.baseline_tree else [])
            if round_ % 2:  # the two trees in turn first: neither always runs first
                sides.reverse()
            measured = {tree: run_in_tree(__file__, ["--measure", str(path), "--points", str(points_file), "--repeats",
                                                     str(args.repeats)], tree)
                        for tree, path in sides}
            ours, baseline = measured[None], measured.get(args.baseline_tree) if args.baseline_tree else None
            for name in CLIPS:
                for count in POINTS[name]:
                    k = f"{name}:{count}"
                    points = clip_points(name, count)
                    runs[k]["vgjax"].append(ours["times"][k])
                    runs[k]["pyidi"].append(median_time(lambda: _pyidi_lk(name, points), args.repeats))
                    if baseline:
                        runs[k]["baseline"].append(baseline["times"][k])
        disp = dict(np.load(ours_file))
        before = dict(np.load(theirs_file)) if args.baseline_tree else {}
        pyidi_disp = {}
        for name in CLIPS:
            for count in POINTS[name]:
                pyidi_disp[f"{name}:{count}"] = _pyidi_lk(name, clip_points(name, count))
    from vgjax.tracking.subsets import LK_IMAGE_DTYPE

    bw, rate, cost = bandwidth(), matmul_rate(dtype=LK_IMAGE_DTYPE), evaluation_cost()
    rows, data = [], {"runs": runs, "bandwidth_bytes_per_s": bw, "matmul_flops_per_s": rate, "load_average_start":
                      load_start, "cases": {}}
    for name in CLIPS:
        video = clip_video(name)
        for count in POINTS[name]:
            k = f"{name}:{count}"
            P, T = len(clip_points(name, count)), len(video)
            r = runs[k]
            ratio = [p / v for p, v in zip(r["pyidi"], r["vgjax"])]
            agree_pyidi = _correlation(disp[k], pyidi_disp[k])[0]
            row = [name, f"{P} x {T}", span(r["vgjax"], lambda v: f"{v:.3f}"), span(r["pyidi"], lambda v: f"{v:.3f}"),
                   span(ratio, lambda v: f"{v:.2f}"), f"{agree_pyidi:.3f}"]
            roof = None if name == LARGE else roofline(name, count, args.repeats)
            if roof:
                gflops = roof["flops"] / roof["evaluation_s"] / 1e9
                row += [f"{1e9 * roof['evaluation_s']:.0f} ns", f"{gflops:.1f} ({100 * gflops * 1e9 / rate:.1f} %)",
                        f"{roof['bytes'] / roof['evaluation_s'] / 1e9:.1f} "
                        f"({100 * roof['bytes'] / roof['evaluation_s'] / bw:.0f} %)"]
            else:
                row += ["—", "—", "—"]
            case = {"points": P, "frames": T, "ratio_pyidi_over_vgjax": ratio, "roofline": roof,
                    "correlation_with_pyidi_median": agree_pyidi}
            if before:
                corr, max_diff = _correlation(disp[k], before[k])
                speedup = [b / v for b, v in zip(r["baseline"], r["vgjax"])]
                row += [span(r["baseline"], lambda v: f"{v:.3f}"), span(speedup, lambda v: f"{v:.2f}"),
                        f"{corr:.4f} (max diff {max_diff:.1e} px)"]
                case |= {"speedup_over_baseline": speedup, "correlation_with_baseline_median": corr,
                         "max_abs_diff_baseline_px": max_diff}
            rows.append(row)
            data["cases"][k] = case
    columns = ["clip", "points x frames", "vgjax LK 1-D s", "pyidi LK s", "pyidi / vgjax", "correlation with pyidi",
               "first pass per evaluation", "Gflop/s (of the product rate)", "window GB/s (of the bandwidth)"]
    if args.baseline_tree:
        columns += ["baseline s", "baseline / this", "correlation with baseline"]
    command = baseline_command(f"python benchmarks/lk_points.py --rounds {args.rounds} --repeats {args.repeats}",
                               args.baseline_tree)
    report("lk_points", "Lucas–Kanade against pyidi's at 50 to 2000 points, and its roofline",
           f"Warm medians of {args.repeats} calls per tool and round, ranges over {args.rounds} rounds; {command}.",
           columns, rows,
           f"{np.dtype(LK_IMAGE_DTYPE).name.capitalize()} matrix-product rate {rate / 1e9:.0f} Gflop/s (the "
           f"tracker's image dtype) and read bandwidth {bw / 1e9:.1f} GB/s, measured in this run. One subset "
           f"evaluation of 9 × 9 px: {cost['flops']} flops, {cost['bytes']} bytes of window. The correlations are "
           "of the displacement across the stripes per point (median over points).", data)


if __name__ == "__main__":
    main()
