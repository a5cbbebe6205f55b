"""ERA's damping bias against the time horizon: Hankel block rows at the full rate, and
the default (`decimate="auto"`: the data decimated to ~6x the top mode first).

Data: the antenna preset (54 channels, 9000 samples at 150 Hz, 0.1 px noise), triangulated.
For each setting, `vgjax.identify` picks the modes; the table lists each mode's identified
damping next to the truth, and the warm time.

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
    settings = [(r, None) for r in args.block_rows] + [(None, "auto")]
    for r, dec in settings:
        modes, diagram = vgjax.identify(y, ex.fs, block_rows=r, decimate=dec, return_diagram=True)
        seconds = median_time(lambda: vgjax.identify(y, ex.fs, block_rows=r, decimate=dec), 3)
        pairs = vgjax.pair_modes(modes, truth.frequency, frequency_tol=0.01)
        damping = [float(modes.damping[j]) if j >= 0 else float("nan") for j in pairs]
        rows.append({"block_rows": diagram.block_rows, "decimation": diagram.decimation, "fs_hz": diagram.fs,
                     "horizon_s": diagram.horizon_s, "damping": damping, "identify_s": seconds})
    report("era_block_rows", "ERA damping against Hankel block rows",
           "Data: antenna preset, 54 channels × 9000 samples, 0.1 px. "
           f"Command: `python benchmarks/era_block_rows.py --block-rows {' '.join(map(str, args.block_rows))}`.",
           ["decimation", "block rows", "Hankel rows", "horizon [s]"]
           + [f"ζ mode {i + 1} [%] (true {100 * z:.2f})" for i, z in enumerate(truth.damping)] + ["identify [s]"],
           [[("none" if r["decimation"] == 1 else f"auto: {r['decimation']}× to {r['fs_hz']:g} Hz (default)"),
             str(r["block_rows"]), str(54 * r["block_rows"]), f"{r['horizon_s']:.2f}"]
            + [f"{100 * d:.4f}" for d in r["damping"]] + [f"{r['identify_s']:.2f}"] for r in rows],
           "NaN: the mode was not among the identified ones (frequency within 1 %). Horizon: the time one Hankel "
           "block column spans, block rows / rate. The auto row's time includes its first pass at the full rate.",
           {"rows": rows})


if __name__ == "__main__":
    main()
