"""Target-less tracking against pyidi 1.4: agreement on the real clips, throughput, accuracy.

1. **Real clips** (`tests/data/pyidi_beam_video`: the Photron showcase clip of a striped
   beam, 640 × 40 px, 75 frames; the Phantom clip, 256 × 32 px, 235 frames). The points are
   a grid on the stripes' edges (`vgjax.tracking.select_points(..., direction="gradient")`),
   the same for both tools. Subsets as pyidi's defaults: LK 9 × 9 (its `roi_size`), SOF
   3 × 3 (its `subset_size`) with the reference the mean of the first 10 frames (its
   showcase's `reference_range=(0, 10)`). The agreement of the vertical displacement (the
   stripes' normal) per point: RMS difference and correlation, median over the points; and
   the drift along the stripes (horizontal), which a 2-D solve cannot measure.
2. **Throughput**, point-frames per second, warm (median of repeats; compile/JIT time
   apart), from the file (or, for rendered videos, from memory) to displacements, for
   pyidi's LK (its numba kernel; `processes=1` and `2`) and SOF and vgjax's LK (2-D, 1-D)
   and SOF, on the same points.
3. **Rendered videos with known motion** (`vgjax.simulate.render_surface`: a plate bending
   in two decaying modes, through a perspective camera, 4 × 4 rays per pixel, a 0.8 px PSF,
   photon and read noise, 12 bits — not the trackers' translation model): speckle (2-D)
   and stripes (1-D). Per point, the RMS error against the exact positions over the noise-
   limited bound of its subset (the Cramér–Rao bound of a translation with the template and
   the frame both noisy: `sqrt(2 [Σ g gᵀ / σ²]⁻¹)` from the noise-free frame's gradients and
   the sensor's noise variance), median over points.

    python benchmarks/targetless.py [--frames 1000] [--repeats 5]

Needs the `bench` extra (pyidi).
"""

import argparse
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
from _common import report, run_times

from vgjax import io, simulate, tracking

DATA = Path(__file__).parent.parent / "tests" / "data" / "pyidi_beam_video"


def _pyidi_run(video, points, method: str, processes: int = 1):
    """pyidi displacements ``(P, T, 2)`` as ``(u, v)`` px for points ``(P, 2)`` ``(u, v)``."""
    import pyidi

    if method == "lk":
        m = pyidi.LucasKanade(video)
        m.configure(roi_size=(9, 9), show_pbar=False, verbose=0, processes=processes)
    else:
        m = pyidi.SimplifiedOpticalFlow(video)
        m.configure(subset_size=3, reference_range=(0, 10), progress_bar=False)
    m.set_points(np.round(points[:, ::-1]).astype(int))  # pyidi: (row, column)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        d = m.get_displacements(autosave=False)
    return np.asarray(d)[..., ::-1]


def _vgjax_run(video, points, method: str, direction):
    kw = dict(subset=(9, 9)) if method == "lk" else dict(subset=(3, 3), reference_frames=10)
    tracks = tracking.track(video, points, method=method, direction=direction, **kw)
    return np.swapaxes(tracks.uv[0] - points[None], 0, 1), tracks  # (P, T, 2) displacement from the start


def _agreement(a, b):
    """Median over points of the RMS difference and of the correlation of two ``(P, T)``
    signals (each point over the frames where both have a value; points with fewer than
    90 % of the frames left out)."""
    both = np.isfinite(a) & np.isfinite(b)
    rms, r = [], []
    for p in np.nonzero(both.mean(1) >= 0.9)[0]:
        x, y = a[p, both[p]], b[p, both[p]]
        x, y = x - x.mean(), y - y.mean()
        rms.append(np.sqrt(np.mean((x - y) ** 2)))
        r.append(np.sum(x * y) / np.sqrt(np.sum(x * x) * np.sum(y * y)))
    return float(np.median(rms)) if rms else float("nan"), float(np.median(r)) if r else float("nan"), len(rms)


def _speeds(video_pyidi, video_vgjax, points, repeats, stripes=True):
    """Warm point-frames/s per tool, and the displacements of each (the 1-D mode on stripes only)."""
    P, T = len(points), len(video_vgjax)
    runs = {
        "pyidi LK (numba, 1 process)": lambda: _pyidi_run(video_pyidi, points, "lk", 1),
        "pyidi LK (numba, 2 processes)": lambda: _pyidi_run(video_pyidi, points, "lk", 2),
        "pyidi SOF": lambda: _pyidi_run(video_pyidi, points, "sof"),
        "vgjax LK 2-D": lambda: _vgjax_run(video_vgjax, points, "lk", None)[0],
    }
    if stripes:
        runs["vgjax LK 1-D"] = lambda: _vgjax_run(video_vgjax, points, "lk", "gradient")[0]
        runs["vgjax SOF 1-D"] = lambda: _vgjax_run(video_vgjax, points, "sof", "gradient")[0]
    else:
        runs["vgjax SOF 2-D"] = lambda: _vgjax_run(video_vgjax, points, "sof", None)[0]
    out, disp = {}, {}
    for name, fn in runs.items():
        t0 = time.perf_counter()
        disp[name] = fn()
        first = time.perf_counter() - t0
        times = run_times(fn, repeats, warmup=0)
        out[name] = {"first_s": first, "warm_s": float(np.median(times)), "warm_all_s": times,
                     "point_frames_per_s": P * T / float(np.median(times))}
    return out, disp


def _bending(s, t, length=400.0):
    """Two decaying bending modes of a plate clamped at x = 0 (mm): 3.1 and 11.7 Hz."""
    x = s[:, 0] / length
    m1 = 0.6 * np.exp(-2 * np.pi * 3.1 * 0.02 * t) * np.sin(2 * np.pi * 3.1 * t)
    m2 = 0.25 * np.exp(-2 * np.pi * 11.7 * 0.01 * t) * np.sin(2 * np.pi * 11.7 * t + 0.5)
    shape1, shape2 = x**2 * (3 - x) / 2, np.sin(np.pi * x) * (1 - 2 * x)
    w = 4.0 * (m1 * shape1 + m2 * shape2)
    return np.stack([0.2 * m1 * x, 1.5 * (m1 * shape1 + m2 * shape2), w], axis=1)


def _bounds(video, points, direction, subset):
    """Noise-limited standard error of each subset's translation, px: ``(P, 2)`` or ``(P,)``."""
    ideal = video.ideal(0)
    var = video.noise_variance(0)
    gy, gx = np.gradient(ideal)
    hh, hw = (subset[0] - 1) // 2, (subset[1] - 1) // 2
    out = []
    for u, v in np.round(points).astype(int):
        sl = np.s_[v - hh:v + hh + 1, u - hw:u + hw + 1]
        g = np.stack([gx[sl].ravel(), gy[sl].ravel()], 1)
        F = (g / var[sl].ravel()[:, None]).T @ g
        if direction == "gradient":
            n = np.linalg.eigh(F)[1][:, -1]
            out.append(np.sqrt(2.0 / (n @ F @ n)))
        else:
            out.append(np.sqrt(2.0 * np.diag(np.linalg.inv(F))))
    return np.asarray(out)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=1000, help="frames of the rendered videos")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    import pyidi

    rows, data = [], {"real": {}, "rendered": {}}
    # 1-2: the real clips
    for name in ("data_showcase.cih", "data_small_cine.cine"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            vj = io.open_video(DATA / name)
        vp = pyidi.VideoReader(str(DATA / name))
        points = tracking.select_points(vj[0], subset=(9, 9), direction="gradient")
        speed, disp = _speeds(vp, vj, points, args.repeats)
        agree = {}
        for ours, theirs in (("vgjax LK 1-D", "pyidi LK (numba, 1 process)"), ("vgjax LK 2-D", "pyidi LK (numba, 1 process)"),
                             ("vgjax SOF 1-D", "pyidi SOF"), ("vgjax LK 1-D", "pyidi SOF")):
            agree[f"{ours} vs {theirs}"] = _agreement(disp[ours][..., 1], disp[theirs][..., 1])
        drift = {k: float(np.nanmedian(np.nanmax(np.abs(d[..., 0]), axis=1))) for k, d in disp.items()}
        data["real"][name] = {"points": len(points), "frames": len(vj), "speed": speed, "agreement": agree,
                              "horizontal_drift_px_median_of_max": drift}
        base = speed["pyidi LK (numba, 1 process)"]["point_frames_per_s"]
        for k, v in speed.items():
            rows.append([name, k, f"{len(points)} x {len(vj)}", f"{v['warm_s']:.3f}", f"{v['point_frames_per_s']:.0f}",
                         f"{v['point_frames_per_s'] / base:.2f}", f"{drift[k]:.3f}", "—", "—"])
        for k, (rms, r, n) in agree.items():
            rows.append([name, f"agreement: {k}", f"{n} points", "—", "—", "—", "—", f"{rms:.4f}", f"{r:.3f}"])
    # 3: rendered videos with known motion
    K = np.array([[1000.0, 0.0, 160.0], [0.0, 1000.0, 48.0], [0.0, 0.0, 1.0]])
    cam = simulate.look_at(K, center=(200.0, 50.0, 1250.0), target=(200.0, 50.0, 0.0), up=(0.0, -1.0, 0.0),
                           image_size=(320, 96))
    for pattern, direction in (("speckle", None), ("stripes", "gradient")):
        video = simulate.render_surface(cam, _bending, args.frames, 100.0, pattern=pattern, size_mm=(400.0, 120.0),
                                        feature_mm=2.5 if pattern == "speckle" else 3.0, seed=7)
        t0 = time.perf_counter()
        frames = video[:]
        render_s = time.perf_counter() - t0
        vj = io.ArrayVideo(frames, video.fs, name=f"rendered {pattern}")
        with tempfile.TemporaryDirectory() as root:
            vp = pyidi.VideoReader(frames, root=root, fps=video.fs)
            points = tracking.select_points(frames[0], subset=(9, 9), direction=direction, grid=6,
                                           roi=(8, 8, 304, 80))
            speed, disp = _speeds(vp, vj, points, max(2, args.repeats // 2), stripes=direction is not None)
        truth = np.swapaxes(video.true_positions(points) - points[None], 0, 1)  # (P, T, 2)
        bound = _bounds(video, points, direction, (9, 9))
        acc = {}
        for k, d in disp.items():
            if k.startswith("pyidi LK (numba, 2"):
                continue
            if direction == "gradient":
                err = np.sqrt(np.nanmean((d[..., 1] - truth[..., 1]) ** 2, axis=1))
                b = bound
            else:
                err = np.sqrt(np.nanmean(np.sum((d - truth) ** 2, -1) / 2, axis=1))
                b = np.sqrt(np.mean(bound**2, axis=1))
            lost = float(np.mean(np.isnan(d[..., 1])))
            acc[k] = {"rms_error_px_median": float(np.nanmedian(err)), "bound_px_median": float(np.median(b)),
                      "error_over_bound_median": float(np.nanmedian(err / b)), "lost_fraction": lost}
        data["rendered"][pattern] = {"points": len(points), "frames": args.frames, "render_s": render_s,
                                     "speed": speed, "accuracy": acc,
                                     "component": "vertical (the stripes' normal)" if direction else "u and v"}
        base = speed["pyidi LK (numba, 1 process)"]["point_frames_per_s"]
        for k, v in speed.items():
            a = acc.get(k)
            rows.append([f"rendered {pattern}", k, f"{len(points)} x {args.frames}", f"{v['warm_s']:.3f}",
                         f"{v['point_frames_per_s']:.0f}", f"{v['point_frames_per_s'] / base:.2f}", "—",
                         f"{a['rms_error_px_median']:.4f} (bound {a['bound_px_median']:.4f})" if a else "—",
                         f"{a['error_over_bound_median']:.2f}" if a else "—"])
    report("targetless", "Target-less tracking: vgjax against pyidi 1.4",
           f"Warm medians of {args.repeats} runs (rendered: {max(2, args.repeats // 2)}); `python "
           f"benchmarks/targetless.py --frames {args.frames}`.",
           ["video", "tool / comparison", "points x frames", "warm s", "point-frames/s", "vs pyidi LK (1 proc)",
            "drift along stripes px", "RMS diff px / RMS error px", "correlation / error÷bound"],
           rows,
           "Real clips: the agreement rows compare the vertical displacement (across the stripes) per point, "
           "mean removed; `drift along stripes` is the median over points of the largest horizontal displacement "
           "(no true horizontal motion is measurable on stripes: a 2-D solve drifts). Rendered rows: the RMS error "
           "against the exact positions (median over points) and its ratio to each subset's noise-limited bound "
           "(1 = efficient); speckle: per component; stripes: across the stripes. The rendered images are not the "
           "trackers' model (perspective, bending, supersampled PSF, photon noise).", data)


if __name__ == "__main__":
    main()
