"""Calibration on OpenCV's 13 real stereo pairs against OpenCV's published reference.

Left camera with `fix_aspect_ratio=True` (the flags of OpenCV's `left_intrinsics.yml`):
fx, cx, cy and RMS against that file; then both cameras: stereo RMS and baseline
(nominal 100 mm with 30 mm squares). Then the same calibrations with vgjax's own corner
refinement (`refine="vgjax"`: OpenCV's detection, then the X-junction fit of
`detect.refine_corners` instead of `cv2.cornerSubPix`), at two window sizes: the
reprojection RMS on real boards, the one corner benchmark nobody can call model-matched.

    python benchmarks/calibration_opencv.py
"""

from pathlib import Path

import cv2
import numpy as np
from _common import report

from vgjax import calibrate

DATA = Path(__file__).parents[1] / "tests" / "data" / "opencv_stereo_chessboard"


def main():
    left = sorted(str(p) for p in DATA.glob("left*.jpg"))
    right = sorted(str(p) for p in DATA.glob("right*.jpg"))
    fs = cv2.FileStorage(str(DATA / "left_intrinsics.yml"), cv2.FILE_STORAGE_READ)
    K_ref, rms_ref = fs.getNode("camera_matrix").mat(), fs.getNode("avg_reprojection_error").real()
    fs.release()
    single = calibrate.chessboard(left, board=(9, 6), square=30.0, fix_aspect_ratio=True)
    K = np.asarray(single.cameras[0].K)
    stereo = calibrate.chessboard([left, right], board=(9, 6), square=30.0)
    rows = [[name, f"{K[i, j]:.3f}", f"{K_ref[i, j]:.3f}", f"{100 * (K[i, j] / K_ref[i, j] - 1):+.3f} %"]
            for name, (i, j) in (("fx [px]", (0, 0)), ("cx [px]", (0, 2)), ("cy [px]", (1, 2)))]
    rows.append(["left RMS [px]", f"{single.rms[0]:.3f}", f"{rms_ref:.3f}", ""])
    baseline = float(np.linalg.norm(np.asarray(stereo.cameras[1].center)))
    rows.append(["stereo baseline [mm]", f"{baseline:.2f}", "100 (nominal)", f"{baseline - 100:+.2f} mm"])
    rows.append(["stereo RMS [px]", f"{stereo.stereo_rms[0]:.3f}", "", ""])
    refined, arms = [], [("opencv", (11, 11)), ("opencv", (5, 5)), ("vgjax", (11, 11)), ("vgjax", (5, 5))]
    for refine, window in arms:
        one = calibrate.chessboard(left, board=(9, 6), square=30.0, fix_aspect_ratio=True, refine=refine,
                                   subpix_window=window)
        two = calibrate.chessboard([left, right], board=(9, 6), square=30.0, refine=refine, subpix_window=window)
        refined.append({"refine": refine, "half_window_px": window[0], "left_rms_fix_aspect": one.rms[0],
                        "left_rms": two.rms[0], "right_rms": two.rms[1], "stereo_rms": two.stereo_rms[0],
                        "baseline_mm": float(np.linalg.norm(np.asarray(two.cameras[1].center))),
                        "views": [len(v) for v in two.views]})
    table = "\n".join(
        ["| subpixel step | half window [px] | left RMS, fx = fy [px] | left RMS [px] | right RMS [px] | "
         "stereo RMS [px] | baseline [mm] | views used |", "|---|---|---|---|---|---|---|---|"]
        + [f"| `refine=\"{r['refine']}\"` | {r['half_window_px']} | {r['left_rms_fix_aspect']:.4f} | "
           f"{r['left_rms']:.4f} | {r['right_rms']:.4f} | {r['stereo_rms']:.4f} | {r['baseline_mm']:.2f} | "
           f"{'/'.join(map(str, r['views']))} |" for r in refined])
    report("calibration_opencv", "Calibration on OpenCV's stereo chessboard pairs",
           "Command: `python benchmarks/calibration_opencv.py` (13 pairs, 9 × 6 corners, 30 mm squares).",
           ["quantity", "vgjax", "reference", "difference"], rows,
           "Reference: OpenCV's published `left_intrinsics.yml` (flags CALIB_FIX_ASPECT_RATIO).\n\n"
           "Corner refinement on these real boards (the reprojection RMS of the calibration it feeds):\n\n"
           + table,
           {"K": K.tolist(), "K_ref": np.asarray(K_ref).tolist(), "rms": single.rms[0], "rms_ref": rms_ref,
            "baseline_mm": baseline, "stereo_rms": stereo.stereo_rms[0], "refinement": refined})


if __name__ == "__main__":
    main()
