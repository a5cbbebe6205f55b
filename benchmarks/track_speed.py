"""Tracking throughput and accuracy: 18 corner targets in 512 × 512 frames.

A rendered 16-bit PNG sequence (`vgjax.simulate.render_corners`, 0.8 px blur, 1 % noise)
of 18 targets moving 2 px peak at 1.3 Hz, 150 fps, written to a temporary folder and read
back through `vgjax.io.open_video`. Reported: warm frames per second of `vgjax.track.track`
end to end (reading and decoding included), of the subpixel step alone on a 128-frame
chunk already in memory, the RMS error against the truth and the number of lost
observations. The issue's bar is 500 frames/s.

    python benchmarks/track_speed.py [--frames 300]
"""

import argparse
import tempfile
import time
from pathlib import Path

import cv2
import jax
import numpy as np
from _common import median_time, report

from vgjax import detect, io, simulate, track


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=300)
    args = ap.parse_args()
    T, P, fs = args.frames, 18, 150.0
    rng = np.random.default_rng(0)
    base = np.stack([np.linspace(60, 450, 6).repeat(3), np.tile([120.0, 256.0, 390.0], 6)], -1)
    t = np.arange(T) / fs
    truth = (base[None] + rng.uniform(-0.5, 0.5, (1, P, 2))
             + 2.0 * np.sin(2 * np.pi * 1.3 * t)[:, None, None] * np.array([1.0, 0.5]))
    with tempfile.TemporaryDirectory() as folder:
        for k in range(T):
            img = simulate.render_corners((512, 512), truth[k], angles=0.2, noise=1.0, radius_px=9.0, seed=k)
            cv2.imwrite(str(Path(folder) / f"f{k:05d}.png"), np.clip(img * 200, 0, 65535).astype(np.uint16))
        video = io.open_video(folder, fs=fs)
        start = np.round(truth[0])
        t0 = time.perf_counter()
        tracks = track.track(video, start)
        cold = time.perf_counter() - t0
        warm = median_time(lambda: track.track(video, start), 3, warmup=0)
        chunk = video[:128]
        subpix = median_time(lambda: jax.block_until_ready(detect.refine_corners(chunk, start, return_quality=True)), 3)
        read = median_time(lambda: video[:T], 3)
    err = tracks.uv[0] - truth
    rms = float(np.sqrt(np.nanmean(np.sum(err**2, -1))))
    lost = int(np.isnan(err[..., 0]).sum())
    rows = [[f"{T}", f"{P}", f"{T / warm:.0f}", f"{128 / subpix:.0f}", f"{T / read:.0f}", f"{rms:.4f}", f"{lost}",
             f"{cold:.1f}"]]
    report("track_speed", "Tracking throughput",
           f"Command: `python benchmarks/track_speed.py --frames {T}` (512 × 512 16-bit PNG frames).",
           ["frames", "targets", "track() frames/s (warm)", "subpixel step frames/s", "PNG reading frames/s",
            "RMS error [px]", "lost", "first call [s]"], rows,
           "Warm figures: median of 3 runs; the first call includes compilation. Bar: 500 frames/s.",
           {"frames": T, "targets": P, "track_fps": T / warm, "subpixel_fps": 128 / subpix, "read_fps": T / read,
            "rms_px": rms, "lost": lost, "first_call_s": cold})


if __name__ == "__main__":
    main()
