"""ERA's damping bias against the Hankel block rows (why the default uses ~1600 rows).

Data: the antenna preset (54 channels, 9000 samples at 150 Hz, 0.1 px noise), triangulated.
For each block-row count, `vgjax.identify` picks the modes; the table lists each mode's
identified damping next to the truth, and the warm time.

    python benchmarks/era_block_rows.py [--block-rows 10 20 29 40]
"""

import argparse

import numpy as np

import vgjax
from vgjax import simulate
from _common import median_time, report


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--block-rows", type=int, nargs="*", default=[10, 20, 29, 40])
    args = ap.parse_args()
    ex = simulate.antenna(noise_px=0.1, duration=60.0)
    X = np.asarray(vgjax.triangulate(ex.cameras, ex.uv, refine_steps=2))
    y = (X - X.mean(0)).reshape(X.shape[0], -1)
    truth = ex.truth
    rows = []
    for r in args.block_rows:
        modes = vgjax.identify(y, ex.fs, block_rows=r)
        seconds = median_time(lambda: vgjax.identify(y, ex.fs, block_rows=r), 3)
        f = np.asarray(modes.frequency)
        found = [int(np.argmin(np.abs(f - ft))) if f.size else -1 for ft in truth.frequency]
        damping = [float(modes.damping[j]) if j >= 0 and abs(f[j] / ft - 1) < 0.01 else float("nan")
                   for j, ft in zip(found, truth.frequency)]
        rows.append({"block_rows": r, "damping": damping, "identify_s": seconds})
    report("era_block_rows", "ERA damping against Hankel block rows",
           "Data: antenna preset, 54 channels × 9000 samples, 0.1 px. "
           f"Command: `python benchmarks/era_block_rows.py --block-rows {' '.join(map(str, args.block_rows))}`.",
           ["block rows", "Hankel rows"] + [f"ζ mode {i + 1} [%] (true {100 * z:.2f})"
                                            for i, z in enumerate(truth.damping)] + ["identify [s]"],
           [[str(r["block_rows"]), str(54 * r["block_rows"])] + [f"{100 * d:.4f}" for d in r["damping"]]
            + [f"{r['identify_s']:.2f}"] for r in rows],
           "NaN: the mode was not among the identified ones.", {"rows": rows})


if __name__ == "__main__":
    main()
