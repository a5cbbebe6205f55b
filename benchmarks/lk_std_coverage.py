"""Does Lucas–Kanade's standard uncertainty hold on frames that break its model?

`tracking.track(..., method="lk")` reports each observation's noise-limited standard
uncertainty (`Tracks.std`, along the direction in the 1-D mode): white, independent pixel
noise in the frame and the template, the frame a shifted copy of the template. This
checks it on frames made another way than the tracker's model: the real texture of the
showcase clip's first frame (`tests/data/pyidi_beam_video/data_showcase.cih`, stripes on a
beam, 640 × 40 px, 8-bit) moved by a known sub-pixel shift per frame (a 2-D sinusoid, 0.4 px
along the stripes and 0.7 px across them, the first frame at rest) by a band-limited
Fourier shift of its even extension (the tracker interpolates by cubic B-splines), then,
per case, changed and rounded to 8 bits:

- ``quantised``: nothing added (the 8-bit rounding is the only noise);
- ``white``: white Gaussian noise of σ gray levels (the model's noise);
- ``coloured``: the same noise blurred by a Gaussian of 0.8 px and rescaled to σ
  (spatially correlated, as demosaicing, compression or a lens's blur of the sensor noise
  make it);
- ``defocus``: the image blurred by a Gaussian growing from 0 to 0.8 px over the record (a
  slow focus or depth change: the template no longer matches in shape), then white noise;
- ``light``: gain rising by 15 % and an offset ramp across the frame growing to 10 gray
  levels (the zero-normalised match takes a subset's mean and gain), then white noise.

Every record draws new noise (``--records`` per case and σ); the points are `select_points`'
defaults (1-D mode on the gradient; no subset within `EDGE_MARGIN_PX` of the frame's edges)
on the first frame of a white σ = 2 record, the same for all. For each case: the share of
observations whose error along the direction lies within ±1.96 reported std (95 % nominal;
pooled, and its range over the records), the RMS of the error in reported std (1 where the
std holds), the median over points of the scatter about the truth over the record against
the point's median reported std, and the RMS error and the median reported std in px. Then
the edge control: the same texture positions 1–3 px from a crop's edge and 5–7 px in (two
crops of the shifted frames, white noise of 2 gray levels). An
observation's frames share its template's noise, so the
records are the independent units: the range over them, not a binomial interval.

    python benchmarks/lk_std_coverage.py [--records 4] [--frames 120]
"""

import argparse
import warnings
from pathlib import Path

import numpy as np
from _common import report

DATA = Path(__file__).parent.parent / "tests" / "data" / "pyidi_beam_video"
SUBSET = (9, 9)
FS = 150.0
Z95 = 1.959964
#: Records of the edge control (white noise of 2 gray levels, subsets on every row).
EDGE_RECORDS = 2
#: The edge control's crops: their rows, and their first rows in the frame (a texture row whose
#: subset is 1–3 px from one crop's edge is 5–7 px from the other's).
CROP_ROWS, CROP_OFFSETS = 32, (3, 7)
CASES = (("quantised", 0.0), ("white", 0.5), ("white", 2.0), ("coloured", 0.5), ("coloured", 2.0),
         ("defocus", 0.5), ("defocus", 2.0), ("light", 2.0))


def texture() -> np.ndarray:
    """The showcase clip's first frame, ``(40, 640)`` float."""
    from vgjax import io

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return np.asarray(io.open_video(DATA / "data_showcase.cih")[0], float)


def fourier_shift(image: np.ndarray, shift_uv) -> np.ndarray:
    """``image`` moved by ``shift_uv = (u, v)`` px (band-limited: a phase ramp on the FFT of its
    even extension, so that its edges do not wrap)."""
    H, W = image.shape
    even = np.block([[image, image[:, ::-1]], [image[::-1], image[::-1, ::-1]]])
    ky, kx = np.fft.fftfreq(2 * H)[:, None], np.fft.fftfreq(2 * W)[None, :]
    ramp = np.exp(-2j * np.pi * (kx * shift_uv[0] + ky * shift_uv[1]))
    return np.real(np.fft.ifft2(np.fft.fft2(even) * ramp))[:H, :W]


def motion(frames: int) -> np.ndarray:
    """``(T, 2)`` shift (u, v) px per frame, the first at rest."""
    t = np.arange(frames) / FS
    shift = np.stack([0.4 * np.sin(2 * np.pi * 2.1 * t + 1.0), 0.7 * np.sin(2 * np.pi * 3.3 * t)], axis=1)
    shift[0] = 0.0
    return shift


def record(clean: np.ndarray, case: str, sigma: float, rng) -> np.ndarray:
    """``(T, H, W)`` uint8 frames of one record of ``case`` from the shifted ``clean`` frames."""
    import cv2

    frames = clean.copy()
    T, _, W = frames.shape
    if case == "defocus":
        for i, blur in enumerate(np.linspace(0.0, 0.8, T)):
            if blur > 0.05:
                frames[i] = cv2.GaussianBlur(frames[i], (0, 0), blur)
    if case == "light":
        ramp = np.linspace(0.0, 1.0, T)[:, None, None]
        frames = frames * (1 + 0.15 * ramp) + 10.0 * ramp * np.linspace(0.0, 1.0, W)[None, None, :]
    noise = rng.normal(0.0, 1.0, frames.shape)
    if case == "coloured":
        noise = np.stack([cv2.GaussianBlur(n, (0, 0), 0.8) for n in noise])
        noise /= noise.std()
    return np.clip(np.round(frames + sigma * noise), 0, 255).astype(np.uint8)


def errors_in_std(clean, shift, points, case: str, sigma: float, seed: int):
    """One record's ``(err, std)`` ``(T - 1, P)`` px along each point's direction (the
    reference frame left out: its error is 0 by construction), NaN where lost."""
    from vgjax import io, tracking

    video = io.ArrayVideo(record(clean, case, sigma, np.random.default_rng(seed)), FS)
    with warnings.catch_warnings():  # a few points' directions near the 1-D sign boundary: the same truth
        warnings.simplefilter("ignore")
        tracks = tracking.track(video, points, method="lk", direction="gradient", subset=SUBSET)
    n = tracks.directions[0]  # (P, 2)
    err = np.einsum("tpk,pk->tp", tracks.uv[0] - points[None] - shift[:, None], n)[1:]
    return err, tracks.std[0, 1:, :, 0]


def edge_control(clean, shift) -> dict:
    """The same texture rows 1–3 px from a frame's edge and 5–7 px in: the shifted frames cropped
    to :data:`CROP_ROWS` rows at each of :data:`CROP_OFFSETS` (real texture moves in across the
    crops' edges), subsets on every row and column of each (`select_points`, grid 1, a 1-px
    margin), white noise of 2 gray levels, :data:`EDGE_RECORDS` records; the points of both crops
    at the same texture position whose subset is 1–3 px from the top (bottom) edge in one crop,
    and at least EDGE_MARGIN_PX from the left and right edges. Returns per edge the share within ±1.96
    std and the RMS error in std, near and far, pooled and per record."""
    from vgjax import tracking
    from vgjax.tracking import subsets

    half = SUBSET[0] // 2
    seen = {}
    for o in CROP_OFFSETS:
        crop = clean[:, o:o + CROP_ROWS]
        pts = tracking.select_points(record(crop, "white", 2.0, np.random.default_rng(0))[0], subset=SUBSET,
                                     direction="gradient", grid=1, max_points=10**6, edge_margin_px=1)
        runs = [errors_in_std(crop, shift, pts, "white", 2.0, 7 + r) for r in range(EDGE_RECORDS)]
        z = np.stack([err / std for err, std in runs])  # (records, T - 1, P)
        for k, (u, v) in enumerate(pts.astype(int)):
            if min(u - half, crop.shape[2] - 1 - u - half) >= subsets.EDGE_MARGIN_PX:
                seen[(o, u, v + o)] = (z[:, :, k], v - half, CROP_ROWS - 1 - v - half)  # top, bottom distance
    a, b = CROP_OFFSETS
    out = {}
    for edge, (near_o, far_o), which in (("top", (b, a), 1), ("bottom", (a, b), 2)):
        pairs = [(seen[key], seen[(far_o, *key[1:])]) for key in seen
                 if key[0] == near_o and (far_o, *key[1:]) in seen and 1 <= seen[key][which] <= 3]
        result = {"points": len(pairs)}
        for side, k in (("near", 0), ("far", 1)):
            z = np.stack([pair[k][0] for pair in pairs], axis=-1)  # (records, T - 1, pairs)
            per_record = [float(np.mean(np.abs(x[np.isfinite(x)]) <= Z95)) for x in z]
            zz = z[np.isfinite(z)]
            result[side] = {"distance_px": sorted({int(pair[k][which]) for pair in pairs}),
                            "coverage": float(np.mean(np.abs(zz) <= Z95)), "coverage_per_record": per_record,
                            "rms_z": float(np.sqrt(np.mean(zz**2)))}
        out[edge] = result
    return out


def measure(records: int, frames: int) -> dict:
    from vgjax import tracking
    from vgjax.tracking import subsets

    shift = motion(frames)
    clean = np.stack([fourier_shift(texture(), s) for s in shift])
    first = record(clean, "white", 2.0, np.random.default_rng(0))[0]
    points = tracking.select_points(first, subset=SUBSET, direction="gradient")
    out = {"points": len(points), "frames": frames, "edge_margin_px": subsets.EDGE_MARGIN_PX, "cases": {}}
    for k, (case, sigma) in enumerate(CASES):
        runs = [errors_in_std(clean, shift, points, case, sigma, 1000 * k + r + 1) for r in range(records)]
        z = [(err / std)[np.isfinite(err)] for err, std in runs]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # a point lost in all frames
            scatter = np.concatenate([np.sqrt(np.nanmean(err**2, axis=0)) / np.nanmedian(std, axis=0)
                                      for err, std in runs])
        zz = np.concatenate(z)
        out["cases"][f"{case} {sigma:g}"] = {
            "case": case, "sigma": sigma, "coverage": float(np.mean(np.abs(zz) <= Z95)),
            "coverage_per_record": [float(np.mean(np.abs(x) <= Z95)) for x in z],
            "rms_z": float(np.sqrt(np.mean(zz**2))), "median_scatter_over_std": float(np.nanmedian(scatter)),
            "rms_error_px": float(np.sqrt(np.nanmean(np.concatenate([err for err, _ in runs]) ** 2))),
            "median_std_px": float(np.nanmedian(np.concatenate([std for _, std in runs]))),
            "lost": float(np.mean([np.mean(~np.isfinite(err)) for err, _ in runs]))}
    out["edges"] = edge_control(clean, shift)
    return out


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--records", type=int, default=4)
    parser.add_argument("--frames", type=int, default=120)
    args = parser.parse_args()
    result = measure(args.records, args.frames)
    rows = [[c["case"], f"{c['sigma']:g}", (f"{100 * c['coverage']:.1f} % ({100 * min(c['coverage_per_record']):.1f}–"
                                            f"{100 * max(c['coverage_per_record']):.1f})"), f"{c['rms_z']:.2f}",
             f"{c['median_scatter_over_std']:.2f}", f"{c['rms_error_px']:.4f}", f"{c['median_std_px']:.4f}",
             f"{100 * c['lost']:.1f} %"] for c in result["cases"].values()]
    edges = ["| edge | texture positions | 1–3 px from it: within ±1.96 std (range over records), RMS error / std "
             "| the same positions 5–7 px in: within ±1.96 std, RMS error / std |", "|---|---|---|---|"]
    def side(c):  # within ±1.96 std (range over records), RMS error / std
        return (f"{100 * c['coverage']:.1f} % ({100 * min(c['coverage_per_record']):.1f}–"
                f"{100 * max(c['coverage_per_record']):.1f}), {c['rms_z']:.2f}")

    edges += [f"| {edge} | {e['points']} | {side(e['near'])} | {side(e['far'])} |" for edge, e in result["edges"].items()]
    report("lk_std_coverage", "Lucas–Kanade's standard uncertainty on frames that break its model",
           f"{result['points']} points (`select_points`' defaults) × the {result['frames'] - 1} frames after the "
           f"reference, {args.records} records per row, defaults (`track(..., method=\"lk\", direction=\"gradient\")`, "
           f"9 × 9 subsets); `python benchmarks/lk_std_coverage.py --records {args.records} --frames {args.frames}`.",
           ["case", "σ (gray levels)", "within ±1.96 std (95 % nominal; range over records)", "RMS error / std",
            "median scatter / std (per point)", "RMS error px", "median std px", "lost"], rows,
           "Texture: the showcase clip's first frame, moved by a band-limited Fourier shift (not the tracker's "
           "B-spline interpolant), rounded to 8 bits; the cases as in the script's docstring. The error is along "
           "each point's direction, about the imposed shift; the reference frame is left out (its error is 0 by "
           "construction). The records are the independent units (a point's frames share its template's noise).\n\n"
           f"Near the edge, the same texture: the shifted frames cropped to {CROP_ROWS} rows from rows "
           f"{CROP_OFFSETS[0]} and {CROP_OFFSETS[1]} (real texture moves in across the crops' edges), subsets on every "
           f"row and column of each (`select_points(..., grid=1)` with a 1-px margin instead of `EDGE_MARGIN_PX` = "
           f"{result['edge_margin_px']} px), white noise of 2 gray levels, {EDGE_RECORDS} records; the texture positions "
           "tracked in both crops whose subset is 1–3 px from the top (bottom) edge in one of them and 5–7 px in the "
           f"other (at least {result['edge_margin_px']} px from the left and right edges):\n\n"
           + "\n".join(edges),
           result)


if __name__ == "__main__":
    main()
