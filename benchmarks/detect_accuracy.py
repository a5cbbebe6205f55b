"""Corner detection + subpixel localisation: vgjax against cv2.cornerHarris + cv2.cornerSubPix.

Two renderings with exact truth, random subpixel positions and rotations:

1. model-matched: `vgjax.simulate.render_corners` (the erf x erf X-junction that
   `refine_corners` fits, point-sampled; Gaussian blur 0.8 px, contrast 100 grey levels) at
   image noise of 0.5, 1, 2 and 5 % of the contrast;
2. not model-matched: `vgjax.simulate.render_corners_optical` (a sharp printed checker
   area-integrated with 8 x 8 supersampling, a Gaussian lens PSF of 0.8 px, photon and read
   noise, 12- and 8-bit quantisation) at four exposures.
 Each side detects the corners itself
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

from vgjax import simulate
from vgjax.tracking import detect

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


def measure(render, frames: int, rng):
    """RMS errors, found counts and subpixel times of both methods on ``frames`` images."""
    err_vg, err_cv, n_vg, n_cv, images = [], [], 0, 0, []
    for k in range(frames):
        uv = GRID + rng.uniform(-0.5, 0.5, GRID.shape)
        img = render(uv, rng.uniform(-0.4, 0.4, len(uv)), k)
        images.append(img)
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
    img, start = images[0], detect.find_corners(images[0], max_corners=len(GRID), min_distance=6)
    t_vg = median_time(lambda: np.asarray(detect.refine_corners(img, start)), 5)
    t_cv = median_time(lambda: cv2.cornerSubPix(img.astype(np.float32), start.astype(np.float32).reshape(-1, 1, 2),
                                                (5, 5), (-1, -1), CRITERIA), 5)
    total = frames * len(GRID)
    return {"found_vgjax": n_vg, "found_opencv": n_cv, "corners": total, "rms_px_vgjax": rms_vg,
            "rms_px_opencv": rms_cv, "subpix_s_per_frame_vgjax": t_vg, "subpix_s_per_frame_opencv": t_cv}


def row(label, r):
    return [label, f"{r['found_vgjax']}/{r['corners']}", f"{r['found_opencv']}/{r['corners']}",
            f"{r['rms_px_vgjax']:.4f}", f"{r['rms_px_opencv']:.4f}", f"**{r['rms_px_opencv'] / r['rms_px_vgjax']:.1f}×**",
            f"{1e3 * r['subpix_s_per_frame_vgjax']:.1f}", f"{1e3 * r['subpix_s_per_frame_opencv']:.1f}"]


#: exposures of the optical rendering: (label, bits, background DN, contrast DN, e-/DN, read noise e-)
EXPOSURES = [("12-bit, bright", 12, 400.0, 3000.0, 4.0, 6.0), ("12-bit, dim", 12, 100.0, 800.0, 1.0, 6.0),
             ("8-bit, well exposed", 8, 40.0, 180.0, 40.0, 10.0), ("8-bit, dim", 8, 10.0, 40.0, 40.0, 10.0)]
COLUMNS = ["found vgjax", "found OpenCV", "RMS vgjax [px]", "RMS OpenCV [px]", "OpenCV / vgjax error",
           "subpixel vgjax [ms/frame]", "subpixel OpenCV [ms/frame]"]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=20)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    rows, data = [], []
    for noise_pct in (0.5, 1.0, 2.0, 5.0):
        r = measure(lambda uv, a, k: simulate.render_corners((256, 256), uv, angles=a, blur_px=0.8, noise=noise_pct,
                                                             radius_px=7.0, seed=k), args.frames, rng)
        rows.append(row(f"{noise_pct:g} %", r))
        data.append({"noise_pct_of_contrast": noise_pct, **r})
    report("detect_accuracy", "Corner localisation: vgjax vs OpenCV (model-matched rendering)",
           f"Command: `python benchmarks/detect_accuracy.py --frames {args.frames}` ({len(GRID)} corners per 256×256 "
           "frame). Rendering: `simulate.render_corners`, the model `refine_corners` fits (model-matched).",
           ["image noise (of contrast)"] + COLUMNS, rows,
           "vgjax: `find_corners` + `refine_corners` (model fit); OpenCV: `cornerHarris` + local maxima + "
           "`cornerSubPix`. Times: warm, one frame of all its corners, median of 5. The same comparison on "
           "images formed another way: `detect_accuracy_optical.md`.", {"rows": data})
    rows, data = [], []
    for label, bits, background, contrast, gain, read in EXPOSURES:
        r = measure(lambda uv, a, k: simulate.render_corners_optical(
            (256, 256), uv, angles=a, contrast=contrast, background=background, psf_px=0.8, supersample=8,
            electrons_per_dn=gain, read_noise_e=read, bit_depth=bits, radius_px=7.0, seed=k), args.frames, rng)
        mid = background + contrast / 2  # noise at mid-grey: photon + read + quantisation, DN
        noise_dn = np.sqrt(mid / gain + (read / gain) ** 2 + 1 / 12)
        rows.append(row(f"{label}: {bits} bit, dark {background:g} / bright {background + contrast:g} DN, "
                        f"{gain:g} e-/DN; noise {100 * noise_dn / contrast:.2g} % of contrast", r))
        data.append({"exposure": label, "bit_depth": bits, "background_dn": background, "contrast_dn": contrast,
                     "electrons_per_dn": gain, "read_noise_e": read, "noise_pct_of_contrast_mid_grey":
                     100 * noise_dn / contrast, **r})
    report("detect_accuracy_optical", "Corner localisation: vgjax vs OpenCV (not model-matched rendering)",
           f"Command: `python benchmarks/detect_accuracy.py --frames {args.frames}` ({len(GRID)} corners per 256×256 "
           "frame). Rendering: `simulate.render_corners_optical`: a sharp printed checker, area-integrated over "
           "8 × 8 sub-samples per pixel, a Gaussian lens PSF of 0.8 px, photon (Poisson) and read noise, "
           "quantisation: not the erf X-junction `refine_corners` fits.",
           ["exposure"] + COLUMNS, rows,
           "Same detection and refinement settings as the model-matched table (`detect_accuracy.md`).",
           {"rows": data})


if __name__ == "__main__":
    main()
