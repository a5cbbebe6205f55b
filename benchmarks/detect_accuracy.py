"""Corner detection + subpixel localisation: vgjax against cv2.cornerHarris + cv2.cornerSubPix.

Rendered checkerboard corners with exact truth (`vgjax.simulate.render_corners`: Gaussian
blur 0.8 px, random subpixel positions and rotations, contrast 100 grey levels) at image
noise of 0.5, 1, 2 and 5 % of the contrast. Each side detects the corners itself
(vgjax: `detect.find_corners`; OpenCV: `cornerHarris`, 3×3 local maxima) and refines them
(`detect.refine_corners`, 11×11 window; `cornerSubPix`, 11×11 window, 100 iterations,
eps 1e-6). Reported: RMS localisation error (px) over the matched corners, the ratio, and
the warm time per frame of the subpixel step (median of repeats).

    python benchmarks/detect_accuracy.py [--frames 20]
"""

import argparse

import cv2
import numpy as np
from _common import median_time, report

from vgjax import detect, simulate

GRID = np.stack(np.meshgrid(np.arange(20.0, 240.0, 20.0), np.arange(20.0, 240.0, 20.0)), -1).reshape(-1, 2)
CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-6)


def opencv_corners(img, n):
    R = cv2.cornerHarris(img.astype(np.float32), 3, 3, 0.04)
    is_max = (R == cv2.dilate(R, np.ones((13, 13), np.uint8))) & (R > 0.05 * R.max())
    v, u = np.nonzero(is_max)
    order = np.argsort(-R[v, u])[:n]
    return np.stack([u[order], v[order]], axis=1).astype(np.float32)


def matched_error(est, truth):
    d = np.linalg.norm(est[:, None] - truth[None], axis=-1)
    j = d.argmin(axis=1)
    ok = d[np.arange(len(est)), j] < 1.5
    return est[ok] - truth[j[ok]], int(ok.sum())


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=20)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    rows, data = [], []
    for noise_pct in (0.5, 1.0, 2.0, 5.0):
        err_vg, err_cv, n_vg, n_cv, frames = [], [], 0, 0, []
        for k in range(args.frames):
            uv = GRID + rng.uniform(-0.5, 0.5, GRID.shape)
            img = simulate.render_corners((256, 256), uv, angles=rng.uniform(-0.4, 0.4, len(uv)), blur_px=0.8,
                                          noise=noise_pct, radius_px=7.0, seed=k)
            frames.append(img)
            start = detect.find_corners(img, max_corners=len(uv), min_distance=6)
            e, n = matched_error(np.asarray(detect.refine_corners(img, start)), uv)
            err_vg.append(e)
            n_vg += n
            start_cv = opencv_corners(img, len(uv))
            refined = cv2.cornerSubPix(img.astype(np.float32), start_cv.reshape(-1, 1, 2), (5, 5), (-1, -1),
                                       CRITERIA).reshape(-1, 2)
            e, n = matched_error(refined.astype(np.float64), uv)
            err_cv.append(e)
            n_cv += n
        rms_vg = float(np.sqrt(np.mean(np.sum(np.concatenate(err_vg) ** 2, -1))))
        rms_cv = float(np.sqrt(np.mean(np.sum(np.concatenate(err_cv) ** 2, -1))))
        img, start = frames[0], detect.find_corners(frames[0], max_corners=len(GRID), min_distance=6)
        t_vg = median_time(lambda: np.asarray(detect.refine_corners(img, start)), 5)
        t_cv = median_time(lambda: cv2.cornerSubPix(img.astype(np.float32), start.astype(np.float32).reshape(-1, 1, 2),
                                                    (5, 5), (-1, -1), CRITERIA), 5)
        total = args.frames * len(GRID)
        rows.append([f"{noise_pct:g} %", f"{n_vg}/{total}", f"{n_cv}/{total}", f"{rms_vg:.4f}", f"{rms_cv:.4f}",
                     f"**{rms_cv / rms_vg:.1f}×**", f"{1e3 * t_vg:.1f}", f"{1e3 * t_cv:.1f}"])
        data.append({"noise_pct_of_contrast": noise_pct, "found_vgjax": n_vg, "found_opencv": n_cv, "corners": total,
                     "rms_px_vgjax": rms_vg, "rms_px_opencv": rms_cv, "subpix_s_per_frame_vgjax": t_vg,
                     "subpix_s_per_frame_opencv": t_cv})
    report("detect_accuracy", "Corner localisation: vgjax vs OpenCV",
           f"Command: `python benchmarks/detect_accuracy.py --frames {args.frames}` ({len(GRID)} corners per 256×256 "
           "frame).",
           ["image noise (of contrast)", "found vgjax", "found OpenCV", "RMS vgjax [px]", "RMS OpenCV [px]",
            "OpenCV / vgjax error", "subpixel vgjax [ms/frame]", "subpixel OpenCV [ms/frame]"], rows,
           "vgjax: `find_corners` + `refine_corners` (model fit); OpenCV: `cornerHarris` + local maxima + "
           "`cornerSubPix`. Times: warm, one frame of all its corners, median of 5.", {"rows": data})


if __name__ == "__main__":
    main()
