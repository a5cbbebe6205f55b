"""Tracking throughput and accuracy: 18 corner targets in 512 × 512 frames.

Rendered 16-bit frames (`vgjax.simulate.render_corners`, 0.8 px blur, 1 % noise) of 18
targets moving 2 px peak at 1.3 Hz, 150 fps, written to a temporary folder twice: as a
PNG sequence and as a Photron MRAW recording (16-bit, with its .cih header: the raw
format of high-speed cameras), each read back through `vgjax.io.open_video`. Reported per
format: warm frames per second of `vgjax.tracking.track` end to end (reading and decoding
included), of reading alone, and of the two tracking steps alone on a 128-frame chunk in
memory (template matching; subpixel fit with fixed corner shapes), the RMS error against
the truth and the number of lost observations. The issue's bar is 500 frames/s.

    python benchmarks/track_speed.py [--frames 300]
"""

import argparse
import tempfile
import time
from pathlib import Path

import cv2
import jax
import numpy as np
from _common import load_average, median_time, report, run_times

from vgjax import io, simulate, tracking
from vgjax.tracking import detect
from vgjax.tracking.targets import coarse_search, target_templates

CIH = """#Camera Information Header
Record Rate(fps) : {fs:g}
Shutter Speed(s) : 1/{fs:g}
Total Frame : {T}
Image Width : {W}
Image Height : {H}
File Format : MRaw
Color Type : Mono
Color Bit : 16
Save Step : 1
"""


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--runs", type=int, default=5, help="warm runs of track() per input")
    args = ap.parse_args()
    load_start = load_average()
    T, P, fs = args.frames, 18, 150.0
    rng = np.random.default_rng(0)
    base = np.stack([np.linspace(60, 450, 6).repeat(3), np.tile([120.0, 256.0, 390.0], 6)], -1)
    t = np.arange(T) / fs
    truth = (base[None] + rng.uniform(-0.5, 0.5, (1, P, 2))
             + 2.0 * np.sin(2 * np.pi * 1.3 * t)[:, None, None] * np.array([1.0, 0.5]))
    frames = np.stack([np.clip(simulate.render_corners((512, 512), truth[k], angles=0.2, noise=1.0, radius_px=9.0,
                                                       seed=k) * 200, 0, 65535).astype(np.uint16) for k in range(T)])
    start = np.round(truth[0])
    rows, data = [], {"frames": T, "targets": P}
    with tempfile.TemporaryDirectory() as folder:
        folder = Path(folder)
        (folder / "png").mkdir()
        for k in range(T):
            cv2.imwrite(str(folder / "png" / f"f{k:05d}.png"), frames[k])
        (folder / "rec.cih").write_text(CIH.format(fs=fs, T=T, W=512, H=512), encoding="latin-1")
        (folder / "rec.mraw").write_bytes(frames.astype(">u2").tobytes())
        chunk = frames[:128]
        templates = target_templates(chunk[0], start, 5)
        coarse = median_time(lambda: coarse_search(chunk, templates, start, 4, 0.5, np.zeros(P, int)), 3)
        seeds = coarse_search(chunk, templates, start, 4, 0.5, np.zeros(P, int))[0]
        shapes = detect.corner_shapes(chunk[0], start)[0]
        fit = median_time(lambda: detect.fit_corner_windows(chunk, seeds, shapes), 3)
        full = median_time(lambda: jax.block_until_ready(detect.refine_corners(chunk, seeds, return_quality=True)), 3)
        for name, video in (("PNG sequence", io.open_video(folder / "png", fs=fs)),
                            ("MRAW 16-bit", io.open_video(folder / "rec.cih"))):
            t0 = time.perf_counter()
            tracks = tracking.track(video, start)
            cold = time.perf_counter() - t0
            runs = run_times(lambda: tracking.track(video, start), args.runs, warmup=0)
            warm = float(np.median(runs))
            read = median_time(lambda: video[:T], 3)
            err = tracks.uv[0] - truth
            rms = float(np.sqrt(np.nanmean(np.sum(err**2, -1))))
            lost = int(np.isnan(err[..., 0]).sum())
            rows.append([name, f"{T / warm:.0f} ({T / max(runs):.0f}–{T / min(runs):.0f})", f"{T / read:.0f}", f"{128 / coarse:.0f}", f"{128 / fit:.0f}",
                         f"{128 / full:.0f}", f"{rms:.4f}", f"{lost}", f"{cold:.1f}"])
            data[name] = {"track_fps": T / warm, "track_fps_runs": [T / r for r in runs], "read_fps": T / read, "rms_px": rms, "lost": lost, "first_call_s": cold}
    data.update(coarse_fps=128 / coarse, fixed_shape_fit_fps=128 / fit, full_fit_fps=128 / full,
                load_average_start=load_start)
    report("track_speed", "Tracking throughput",
           f"Command: `python benchmarks/track_speed.py --frames {T} --runs {args.runs}` ({T} frames of 512 × 512 px, {P} corner "
           "targets, one camera).",
           ["input", f"track() frames/s (warm, end to end): median (range over {args.runs} runs)", "reading alone frames/s", "template matching frames/s",
            "subpixel fit, fixed shapes, frames/s", "full 7-parameter fit frames/s (refine_corners)",
            "RMS error [px]", "lost", "first call [s]"], rows,
           f"Warm figures: track() median and range of {args.runs} runs, the stages' medians of 3; the first call "
           f"includes compilation. Bar: 500 frames/s. Load average (1 min) {load_start:.2f} when the run "
           "started.", data)


if __name__ == "__main__":
    main()
