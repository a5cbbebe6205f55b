"""Triangulation throughput: vgjax.triangulate against cv2.triangulatePoints, side by side.

10^6 two-view points, pixel noise 0.1 px. Both take NumPy arrays in and give the points
out; vgjax's time includes the host→device transfer and the input checks. Warm
(compile time reported separately), median of repeats. With lens distortion, OpenCV
needs cv2.undistortPoints first (both routes timed end to end).

    python benchmarks/triangulation.py [--points N]
"""

import argparse
import time

import cv2
import jax
import numpy as np

import vgjax
from vgjax import simulate
from _common import median_time, report


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--points", type=int, default=1_000_000)
    ap.add_argument("--repeats", type=int, default=11, help="timed calls per round (median taken)")
    ap.add_argument("--rounds", type=int, default=5, help="independent rounds, vgjax and OpenCV alternating")
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    rows = []
    for distorted in (False, True):
        dist = np.array([-0.21, 0.08, 0.0012, -0.0009, -0.01]) if distorted else None
        cams = [simulate.look_at(simulate.PAPER_N1, (-400, 0, 1450), dist=dist),
                simulate.look_at(simulate.PAPER_N2, (400, 0, 1450), dist=dist)]
        X = rng.uniform(-300, 300, (args.points, 3)) * [1, 1, 0.3]
        uv = np.stack([np.asarray(c.project(X)) for c in cams]) + 0.1 * rng.standard_normal((2, args.points, 2))
        t0 = time.perf_counter()
        jax.block_until_ready(vgjax.triangulate(cams, uv))
        first = time.perf_counter() - t0
        P = [np.asarray(c.P) for c in cams]
        K = [np.asarray(c.K) for c in cams]
        D = [np.asarray(c.dist) for c in cams]
        a, b = uv[0].T.copy(), uv[1].T.copy()

        def opencv():
            if distorted:
                pa = cv2.undistortPoints(uv[0][:, None], K[0], D[0], P=K[0])[:, 0].T
                pb = cv2.undistortPoints(uv[1][:, None], K[1], D[1], P=K[1])[:, 0].T
            else:
                pa, pb = a, b
            H = cv2.triangulatePoints(P[0], P[1], pa, pb)
            return H[:3] / H[3]

        t_vg, t_cv = [], []
        for _ in range(args.rounds):
            t_vg.append(median_time(lambda: jax.block_until_ready(vgjax.triangulate(cams, uv)), args.repeats))
            t_cv.append(median_time(opencv, max(3, args.repeats // 2)))
        ratios = np.array(t_cv) / np.array(t_vg)
        err_vg = np.sqrt(np.mean((np.asarray(vgjax.triangulate(cams, uv)) - X) ** 2))
        err_cv = np.sqrt(np.mean((opencv().T - X) ** 2))
        rows.append({"distortion": distorted, "points": args.points, "vgjax_s": float(np.median(t_vg)),
                     "opencv_s": float(np.median(t_cv)), "ratio_median": float(np.median(ratios)),
                     "ratio_min": float(ratios.min()), "ratio_max": float(ratios.max()), "vgjax_first_call_s": first,
                     "vgjax_rms_error_mm": err_vg, "opencv_rms_error_mm": err_cv})
    report("triangulation", "Triangulation throughput (two views)",
           f"Command: `python benchmarks/triangulation.py --points {args.points} --rounds {args.rounds}`.",
           ["distortion", "points", "vgjax [ms]", "OpenCV [ms]", "OpenCV / vgjax: median (min–max over rounds)",
            "vgjax first call [s]", "RMS error vgjax / OpenCV [mm]"],
           [["yes (OpenCV: undistortPoints + triangulatePoints)" if r["distortion"] else "no", f"{r['points']:,}",
             f"{1e3 * r['vgjax_s']:.1f}", f"{1e3 * r['opencv_s']:.1f}",
             f"**{r['ratio_median']:.1f}×** ({r['ratio_min']:.1f}–{r['ratio_max']:.1f})",
             f"{r['vgjax_first_call_s']:.2f}", f"{r['vgjax_rms_error_mm']:.4f} / {r['opencv_rms_error_mm']:.4f}"]
            for r in rows],
           f"Each round: median of {args.repeats} warm vgjax calls and of {max(3, args.repeats // 2)} OpenCV calls; "
           "times are medians over rounds; the first call includes JIT compilation.", {"rows": rows})

if __name__ == "__main__":
    main()
