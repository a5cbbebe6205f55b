"""Full-field modes (vgjax.fullfield): accuracy on rendered videos, agreement and speed on real clips.

1. **Rendered videos with known modes** (`vgjax.simulate.render_surface`: a plate seen in
   perspective, 4 x 4 rays per pixel, a 0.8 px PSF, photon and read noise, 12 bits; not the
   phase model): speckle (mode 1 bending across the plate, mode 2 a half sine along it) and
   stripes along the plate (both modes across the stripes, the only measurable component),
   two decaying modes (3 Hz / 2 %, 7 Hz / 3 %), 100 fps, independent seeds. Per record:
   the displacement's slope against the truth (median over 300 pixels), its scatter over the
   predicted noise (median), its gain in the decay's last third (small motion) beside that of
   vgjax's LK (1-D, 9 x 9) on the same frames, the full-field shape MAC against the true maps (the true pixel
   motion along each pixel's direction, projected on the true modal basis), and whether the
   reported 95 % intervals of f and zeta hold the truth. The same speckle plate under
   white-noise forcing (ambient: each mode's coordinate an AR(2) recursion with the true
   poles, 10 s), identified with the defaults (``excitation="auto"`` must find it ambient):
   the decision, the modes found, the MAC against the true maps (the truth regressed on the
   true coordinates) and the intervals.
2. **Real clips** (`tests/data/pyidi_beam_video`, the showcase's striped beam 640 x 40 px x
   75 frames, the Phantom clip 256 x 32 px x 235 frames): the field at vgjax LK's points
   (9 x 9 subsets on the stripes' edges, `select_points(direction="gradient")`, the 1-D
   mode) against LK's displacement along the same direction (correlation and RMS
   difference, median over the points); speed, warm (median of repeats): pixel-frames/s of
   the field (every pixel of the frame) against point-frames/s of vgjax's LK and pyidi 1.4's
   LK (numba, 1 process), and against a roofline: one float32 read of every pixel of every
   frame at this machine's memory bandwidth (measured: a NumPy copy of 256 MB).

    python benchmarks/fullfield.py [--seeds 3] [--frames 300] [--ambient-frames 1000] [--repeats 5]

Needs the `bench` extra (pyidi).
"""

import argparse
import time
import warnings
from pathlib import Path

import numpy as np
from _common import ar2_coordinates, report, run_times

from vgjax import fullfield, io, simulate, tracking
from vgjax.joint.motion import poles

DATA = Path(__file__).parent.parent / "tests" / "data" / "pyidi_beam_video"
FS, F, ZETA = 100.0, np.array([3.0, 7.0]), np.array([0.02, 0.03])
K = np.array([[1000.0, 0.0, 80.0], [0.0, 1000.0, 32.0], [0.0, 0.0, 1.0]])


def motion(pattern):
    lam = np.asarray(poles(F, ZETA))

    def f(s, t):
        x = s[:, 0] / 200.0
        q = np.exp(lam * t)
        second = 0.25 * np.sin(np.pi * x) * q[1].real
        if pattern == "speckle":
            return np.stack([second, 0.4 * x**2 * q[0].real, 0 * x], axis=1)
        return np.stack([0 * x, 0.4 * x**2 * q[0].real + second, 0 * x], axis=1)

    return f


def rendered_record(pattern, seed, n_frames):
    camera = simulate.look_at(K, center=(100.0, 25.0, 1000.0), target=(100.0, 25.0, 0.0), up=(0.0, -1.0, 0.0),
                              image_size=(160, 64))
    video = simulate.render_surface(camera, motion(pattern), n_frames, FS, pattern=pattern, size_mm=(200, 50),
                                    feature_mm=2.0 if pattern == "speckle" else 2.5, seed=seed)
    frames = io.ArrayVideo(video[:], FS)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        field = fullfield.displacement(frames)
        result = fullfield.modes(frames)
    setup = field.setup
    rows, cols = np.nonzero(setup.valid)
    pick = np.random.default_rng(seed).choice(len(rows), min(300, len(rows)), replace=False)
    uv0 = np.stack([cols[pick], rows[pick]], axis=1).astype(float)
    truth = np.sum((video.true_positions(uv0) - uv0[None]) * setup.directions[rows[pick], cols[pick]][None], -1)
    est = field.displacement[:, rows[pick], cols[pick]]
    slope = np.sum(est * truth, 0) / np.sum(truth**2, 0)
    late = slice(2 * n_frames // 3, n_frames)  # the decay's tail: small motion
    # the same check for vgjax's LK (1-D) on the same frames: a gain both show is in the rendering
    pts = tracking.select_points(frames[0], subset=(9, 9), direction="gradient")
    lk = tracking.track(frames, pts, method="lk", direction="gradient", subset=(9, 9))
    lk_d = np.sum((lk.uv[0] - pts[None]) * lk.directions[0][None], -1)
    lk_t = np.sum((video.true_positions(pts) - pts[None]) * lk.directions[0][None], -1)

    def tail_gain(e, t):
        e, t = e[late] - np.nanmean(e[late], 0), t[late] - t[late].mean(0)
        return float(np.nanmedian(np.nansum(e * t, 0) / np.sum(t * t, 0)))

    err = est - truth
    scatter = np.sqrt(np.mean((err - err.mean(0)) ** 2, 0)) / setup.std_px[rows[pick], cols[pick]]
    coords = np.exp(np.asarray(poles(F, ZETA))[None] * (np.arange(n_frames) / FS)[:, None])
    basis = np.concatenate([np.ones((n_frames, 1)), coords.real, -coords.imag], axis=1)
    c = np.linalg.lstsq(basis, truth, rcond=None)[0]
    true_maps = c[1:3] + 1j * c[3:5]
    m = result.modes
    out = {"slope": float(np.median(slope)), "scatter_over_std": float(np.median(scatter)),
           "tail_gain": tail_gain(est, truth), "lk_tail_gain": tail_gain(lk_d, lk_t),
           "valid_fraction": float(setup.valid.mean()), "modes_found": int(m.n_modes), "mac": [], "f_in": [],
           "z_in": [], "z_over_std": []}
    f = np.asarray(m.frequency)
    for k in range(2):
        j = int(np.argmin(np.abs(f - F[k])))
        if abs(f[j] / F[k] - 1) > 0.02:
            out["mac"].append(float("nan"))
            continue
        e = result.maps[j, rows[pick], cols[pick]]
        out["mac"].append(float(np.abs(np.vdot(true_maps[k], e)) ** 2
                                / (np.vdot(true_maps[k], true_maps[k]).real * np.vdot(e, e).real)))
        out["f_in"].append(bool(abs(f[j] - F[k]) < 1.96 * float(m.frequency_std[j])))
        out["z_in"].append(bool(abs(float(m.damping[j]) - ZETA[k]) < 1.96 * float(m.damping_std[j])))
    return out


def ambient_record(seed, n_frames):
    """Speckle plate, the two modes' shapes as in ``motion("speckle")`` driven by white noise;
    ``fullfield.modes`` with its defaults (``excitation="auto"``)."""
    q = ar2_coordinates(F, ZETA, FS, n_frames, np.random.default_rng(seed)) * np.array([0.15, 0.10])

    def displacement(s, t):
        x = s[:, 0] / 200.0
        i = min(int(round(t * FS)), n_frames - 1)
        return np.stack([np.sin(np.pi * x) * q[i, 1], x**2 * q[i, 0], 0 * x], axis=1)

    camera = simulate.look_at(K, center=(100.0, 25.0, 1000.0), target=(100.0, 25.0, 0.0), up=(0.0, -1.0, 0.0),
                              image_size=(160, 64))
    video = simulate.render_surface(camera, displacement, n_frames, FS, size_mm=(200, 50), feature_mm=2.0, seed=seed)
    frames = io.ArrayVideo(video[:], FS)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = fullfield.modes(frames)
    rows, cols = np.nonzero(np.isfinite(result.maps[0])) if result.n_modes else (np.zeros(0, int), np.zeros(0, int))
    pick = np.random.default_rng(seed).choice(len(rows), min(300, len(rows)), replace=False)
    uv0 = np.stack([cols[pick], rows[pick]], axis=1).astype(float)
    truth = np.sum((video.true_positions(uv0) - uv0[None]) * result.directions[rows[pick], cols[pick]][None], -1)
    true_maps = np.linalg.lstsq(np.c_[np.ones(n_frames), q], truth, rcond=None)[0][1:]  # (2, P) px per unit q
    m = result.modes
    f = np.asarray(m.frequency)
    out = {"excitation": result.excitation, "modes_found": int(m.n_modes), "mac": [], "f_in": [], "z_in": [],
           "f_z": [], "zeta_z": []}
    for k in range(2):
        j = int(np.argmin(np.abs(f - F[k]))) if f.size else -1
        if j < 0 or abs(f[j] / F[k] - 1) > 0.05:
            out["mac"].append(float("nan"))
            continue
        e = result.maps[j, rows[pick], cols[pick]]
        out["mac"].append(float(np.abs(np.vdot(true_maps[k], e)) ** 2
                                / (np.vdot(true_maps[k], true_maps[k]).real * np.vdot(e, e).real)))
        out["f_z"].append(float((f[j] - F[k]) / float(m.frequency_std[j])))
        out["zeta_z"].append(float((float(m.damping[j]) - ZETA[k]) / float(m.damping_std[j])))
        out["f_in"].append(bool(abs(out["f_z"][-1]) < 1.96))
        out["z_in"].append(bool(abs(out["zeta_z"][-1]) < 1.96))
    return out


def bandwidth_gb_s():
    a = np.ones(32 * 2**20)  # 256 MB
    b = np.empty_like(a)
    times = run_times(lambda: np.copyto(b, a), 5)
    return 2 * a.nbytes / np.median(times) / 1e9  # read + write


def real_clip(name, repeats):
    import pyidi

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        video = io.open_video(DATA / name)
    frames = io.ArrayVideo(video[:], video.fs)
    T, (H, W) = len(frames), frames.shape
    run_field = lambda: fullfield.displacement(frames)
    t0 = time.perf_counter()
    field = run_field()
    first = time.perf_counter() - t0
    field_s = float(np.median(run_times(run_field, repeats, warmup=0)))
    points = tracking.select_points(frames[0], subset=(9, 9), direction="gradient")
    lk = lambda: tracking.track(frames, points, method="lk", direction="gradient", subset=(9, 9))
    tracks = lk()
    lk_s = float(np.median(run_times(lk, repeats, warmup=0)))
    vp = pyidi.VideoReader(str(DATA / name))

    def pyidi_lk():
        m = pyidi.LucasKanade(vp)
        m.configure(roi_size=(9, 9), show_pbar=False, verbose=0, processes=1)
        m.set_points(np.round(points[:, ::-1]).astype(int))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return m.get_displacements(autosave=False)

    pyidi_lk()
    pyidi_s = float(np.median(run_times(pyidi_lk, repeats, warmup=0)))
    # agreement at LK's points, along the field's direction there
    d_lk = tracks.uv[0] - points[None]  # (T, P, 2)
    r, c = np.round(points[:, 1]).astype(int), np.round(points[:, 0]).astype(int)
    ok = field.setup.valid[r, c]
    n = field.setup.directions[r[ok], c[ok]]
    a = field.displacement[:, r[ok], c[ok]]
    b = np.sum(d_lk[:, ok] * n[None], -1)
    corr, rms = [], []
    for p in range(a.shape[1]):
        both = np.isfinite(a[:, p]) & np.isfinite(b[:, p])
        if both.mean() < 0.9:
            continue
        x, y = a[both, p] - a[both, p].mean(), b[both, p] - b[both, p].mean()
        corr.append(np.sum(x * y) / np.sqrt(np.sum(x * x) * np.sum(y * y)))
        rms.append(np.sqrt(np.mean((x - y) ** 2)))
    return {"frames": T, "size": [W, H], "field_first_s": first, "field_warm_s": field_s,
            "pixel_frames_per_s": W * H * T / field_s, "measured_pixels": int(field.setup.valid.sum()),
            "points": len(points), "lk_warm_s": lk_s, "lk_point_frames_per_s": len(points) * T / lk_s,
            "pyidi_lk_warm_s": pyidi_s, "pyidi_point_frames_per_s": len(points) * T / pyidi_s,
            "agreement_points": len(corr), "correlation_median": float(np.median(corr)) if corr else float("nan"),
            "rms_difference_px_median": float(np.median(rms)) if rms else float("nan"),
            "lk_signal_rms_px_median": float(np.nanmedian(np.nanstd(b, axis=0)))}


def figures():
    """README figures of the showcase clip: mode 1's shape image, and a space-time slice (the rows of
    one column through the frames) of the clip and of its mode-1 magnified video side by side."""
    from PIL import Image

    out = Path(__file__).parent / "results" / "figures"
    out.mkdir(parents=True, exist_ok=True)
    video = io.open_video(DATA / "data_showcase.cih")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = fullfield.modes(video)
    fullfield.mode_shape_image(result, 1, out / "fullfield_showcase_mode_1.png")
    column = 560
    with __import__("tempfile").TemporaryDirectory() as tmp:
        im = Image.open(fullfield.magnify(video, result, 1, 20.0, Path(tmp) / "m.gif"))
        magnified = []
        for i in range(im.n_frames):
            im.seek(i)
            magnified.append(np.asarray(im.convert("L"))[:, column])
    original = np.stack([np.asarray(video[i], float)[:, column] for i in range(len(video))], axis=1)
    lo, hi = np.percentile(original, [0.5, 99.5])
    original = np.clip((original - lo) * 255 / (hi - lo), 0, 255).astype(np.uint8)
    gap = np.full((original.shape[0], 4), 255, np.uint8)
    slices = np.concatenate([original, gap, np.stack(magnified, axis=1)], axis=1)
    Image.fromarray(slices).resize((slices.shape[1] * 6, slices.shape[0] * 6), Image.NEAREST).save(
        out / "fullfield_showcase_magnified.png")
    return result


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--ambient-frames", type=int, default=1000)
    args = ap.parse_args()
    t0 = time.perf_counter()
    rows, data = [], {"rendered": {}, "real": {}}
    for pattern in ("speckle", "stripes"):
        recs = [rendered_record(pattern, 10 + s, args.frames) for s in range(args.seeds)]
        data["rendered"][pattern] = recs
        mac = np.array([r["mac"] for r in recs])
        f_in = sum(sum(r["f_in"]) for r in recs)
        z_in = sum(sum(r["z_in"]) for r in recs)
        n_in = sum(len(r["f_in"]) for r in recs)
        rows.append([f"rendered {pattern}, {args.seeds} records x {args.frames} frames",
                     f"{min(r['slope'] for r in recs):.3f}-{max(r['slope'] for r in recs):.3f}",
                     f"{min(r['scatter_over_std'] for r in recs):.2f}-{max(r['scatter_over_std'] for r in recs):.2f}",
                     f"{min(r['tail_gain'] for r in recs):.2f}-{max(r['tail_gain'] for r in recs):.2f} "
                     f"(LK {min(r['lk_tail_gain'] for r in recs):.2f}-{max(r['lk_tail_gain'] for r in recs):.2f})",
                     " / ".join(f"{np.nanmin(mac[:, k]):.4f}" for k in range(2)), f"{f_in}/{n_in}, {z_in}/{n_in}",
                     "—", "—"])
        print(f"{pattern}: {time.perf_counter() - t0:.0f} s", flush=True)
    recs = [ambient_record(20 + s, args.ambient_frames) for s in range(args.seeds)]
    data["rendered"]["speckle_ambient"] = recs
    mac = np.array([r["mac"] for r in recs])
    n_in = sum(len(r["f_in"]) for r in recs)
    rows.append([f"rendered speckle, ambient (white-noise forcing), {args.seeds} records x {args.ambient_frames} frames; "
                 f"taken as ambient {sum(r['excitation'] == 'ambient' for r in recs)}/{args.seeds}, "
                 f"both modes found {sum(np.isfinite(r['mac']).all() for r in recs)}/{args.seeds}",
                 "—", "—", "—", " / ".join(f"{np.nanmin(mac[:, k]):.4f}" if np.isfinite(mac[:, k]).any() else "missed"
                                          for k in range(2)),
                 f"{sum(sum(r['f_in']) for r in recs)}/{n_in}, {sum(sum(r['z_in']) for r in recs)}/{n_in}", "—", "—"])
    print(f"ambient: {time.perf_counter() - t0:.0f} s", flush=True)
    bw = bandwidth_gb_s()
    for name in ("data_showcase.cih", "data_small_cine.cine"):
        v = real_clip(name, args.repeats)
        data["real"][name] = v
        roof = bw * 1e9 / 4
        rows.append([f"{name} ({v['size'][0]} x {v['size'][1]} px, {v['frames']} frames)", "—", "—", "—",
                     f"at {v['agreement_points']} LK points: correlation {v['correlation_median']:.3f}, "
                     f"RMS difference {v['rms_difference_px_median']:.4f} px (LK signal {v['lk_signal_rms_px_median']:.3f})",
                     "—",
                     f"field {v['pixel_frames_per_s'] / 1e6:.2f} M pixel-frames/s ({100 * v['pixel_frames_per_s'] / roof:.2f} % "
                     f"of one read at {bw:.1f} GB/s); first call {v['field_first_s']:.2f} s",
                     f"vgjax LK {v['lk_point_frames_per_s'] / 1e3:.1f} k, pyidi LK {v['pyidi_point_frames_per_s'] / 1e3:.1f} k "
                     f"point-frames/s ({v['points']} points); LK time / field time "
                     f"{v['lk_warm_s'] / v['field_warm_s']:.2f}x"])
    data["bandwidth_gb_s"] = bw
    shown = figures()
    data["showcase_modes"] = shown.table()
    report("fullfield", "Full-field modes: accuracy on rendered videos, agreement and speed on real clips",
           f"Defaults of fullfield.displacement and fullfield.modes. Command: `python benchmarks/fullfield.py --seeds "
           f"{args.seeds} --frames {args.frames} --ambient-frames {args.ambient_frames} --repeats {args.repeats}`; {time.perf_counter() - t0:.0f} s.",
           ["case", "slope vs truth (range of medians)", "scatter / predicted std",
            "gain in the last third (small motion), field (vgjax LK)", "shape MAC (worst, modes 1 / 2)",
            "95 % intervals hold f, ζ", "speed", "peers"], rows,
           "Rendered: not the phase model (perspective plate, PSF, photon noise); the predicted std is the "
           "unsmoothed one (an upper bound after the smoothing). Real clips: no modal reference exists (SOURCE.md); "
           "the comparison is with vgjax's LK on the same frames. Speed: warm medians; the field covers every "
           "pixel of the frame, the trackers their points.", data)


if __name__ == "__main__":
    main()
