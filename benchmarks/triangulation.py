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
from _common import machine, median_time, write


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--points", type=int, default=1_000_000)
    ap.add_argument("--repeats", type=int, default=11)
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
        t_vg = median_time(lambda: jax.block_until_ready(vgjax.triangulate(cams, uv)), args.repeats)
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

        t_cv = median_time(opencv, max(3, args.repeats // 2))
        ours = np.asarray(vgjax.triangulate(cams, uv))
        ref = opencv().T
        err_vg = np.sqrt(np.mean((ours - X) ** 2))
        err_cv = np.sqrt(np.mean((ref - X) ** 2))
        rows.append({"distortion": distorted, "points": args.points, "vgjax_s": t_vg, "opencv_s": t_cv,
                     "ratio": t_cv / t_vg, "vgjax_first_call_s": first, "vgjax_rms_error_mm": err_vg,
                     "opencv_rms_error_mm": err_cv})
    md = ["# Triangulation throughput (two views)", "",
          f"Machine: {machine()}. Command: `python benchmarks/triangulation.py --points {args.points}`.", "",
          "| distortion | points | vgjax [ms] | OpenCV [ms] | OpenCV / vgjax | vgjax first call [s] | RMS error vgjax / OpenCV [mm] |",
          "|---|---|---|---|---|---|---|"]
    for r in rows:
        md.append(f"| {'yes (OpenCV: undistortPoints + triangulatePoints)' if r['distortion'] else 'no'} | {r['points']:,} | "
                  f"{1e3 * r['vgjax_s']:.1f} | {1e3 * r['opencv_s']:.1f} | **{r['ratio']:.1f}×** | "
                  f"{r['vgjax_first_call_s']:.2f} | {r['vgjax_rms_error_mm']:.4f} / {r['opencv_rms_error_mm']:.4f} |")
    md.append("")
    md.append("Warm times are medians; the first call includes JIT compilation.")
    write("triangulation", "\n".join(md) + "\n", {"machine": machine(), "rows": rows})


if __name__ == "__main__":
    main()
