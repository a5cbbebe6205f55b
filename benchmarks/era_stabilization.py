"""ERA speed at paper scale: vgjax.stabilization (orders 2..60) against pyyeti.era.ERA.

Data: the antenna preset (18 targets × 3 axes = 54 channels, 9000 samples at 150 Hz,
0.1 px noise), triangulated; then the data `vgjax.identify` works on by default (decimated
10x to 15 Hz, 900 samples: its `decimate="auto"` choice) and, for comparison, the full
rate with 29 and 40 block rows. vgjax computes the whole stabilization diagram (30 orders
from one decomposition); pyyeti computes one ERA at order 60 with the same data and
Hankel size (block rows ``alpha`` = vgjax's, columns ``T - alpha``). The modes of both at
order 60 are compared. Warm medians for both (pyyeti after a warm-up call too); vgjax's
compile time separately.

    pip install -e ".[bench]"; python benchmarks/era_stabilization.py
"""

import argparse
import time

import numpy as np

import vgjax
from vgjax import simulate
from vgjax.stabilization_diagram import decimate_signal
from _common import load_average, report, run_times


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--block-rows", type=int, nargs="*", default=[29, 40], help="full-rate block rows")
    ap.add_argument("--repeats", type=int, default=5, help="warm vgjax calls per block-row setting")
    ap.add_argument("--pyyeti-repeats", type=int, default=3, help="warm pyyeti calls (after one warm-up call)")
    args = ap.parse_args()
    load_start = load_average()
    from pyyeti import era as pyyeti_era

    ex = simulate.antenna(noise_px=0.1, duration=60.0)
    X = np.asarray(vgjax.triangulate(ex.cameras, ex.uv, refine_steps=2))
    y_full = (X - X.mean(0)).reshape(X.shape[0], -1)
    q = vgjax.identify(y_full, ex.fs, return_diagram=True)[1].decimation  # the default's choice
    y_dec = decimate_signal(y_full, q)
    orders = tuple(range(2, 61, 2))
    rows = []
    for label, y, fs, br in [(f"decimated {q}× (identify's default)", y_dec, ex.fs / q, None)] + [
            ("full rate", y_full, ex.fs, b) for b in args.block_rows]:
        t0 = time.perf_counter()
        d = vgjax.stabilization(y, fs, orders, block_rows=br)
        first = time.perf_counter() - t0
        r = d.block_rows
        vg = run_times(lambda: vgjax.stabilization(y, fs, orders, block_rows=r), args.repeats)
        t_vg = float(np.median(vg))
        t_id = float(np.median(run_times(lambda: vgjax.identify(y, fs, orders=orders, block_rows=r, decimate=None), args.repeats)))
        holder = {}

        def pyyeti_call():
            holder["e"] = pyyeti_era.ERA(y.T, fs, svd_tol=60, alpha=r, auto=True, all_lower_limits=0.0,
                                         damp_range=(0.0, 1.0), show_plot=False, verbose=False)

        py = run_times(pyyeti_call, args.pyyeti_repeats)
        t_py, e = float(np.median(py)), holder["e"]
        ours = d.modes_at(60)
        f_ours, z_ours = np.asarray(ours.frequency), np.asarray(ours.damping)
        worst_f = worst_z = 0.0
        for f in ex.truth.frequency:
            i = np.argmin(np.abs(f_ours - f))
            j = np.argmin(np.abs(e.freqs_hz - f))
            worst_f = max(worst_f, abs(f_ours[i] / e.freqs_hz[j] - 1))
            worst_z = max(worst_z, abs(z_ours[i] / e.zeta[j] - 1))
        rows.append({"data": label, "fs_hz": fs, "block_rows": r, "hankel": [r * y.shape[1], y.shape[0] - r], "vgjax_stabilization_s": t_vg,
                     "vgjax_identify_s": t_id, "vgjax_first_call_s": first, "pyyeti_era_one_order_s": t_py,
                     "pyyeti_runs_s": py, "vgjax_runs_s": vg, "ratio": t_py / t_vg,
                     "ratio_min": min(py) / max(vg), "ratio_max": max(py) / min(vg), "max_rel_diff_frequency": worst_f, "max_rel_diff_damping": worst_z,
                     "pyyeti_modes_at_60": int(e.freqs_hz.size), "vgjax_modes_at_60": int(f_ours.size)})
    report("era_stabilization", "ERA at paper scale: vgjax stabilization vs pyyeti",
           "Data: antenna preset, 54 channels × 9000 samples at 150 Hz, 0.1 px. "
           f"Command: `python benchmarks/era_stabilization.py --block-rows {' '.join(map(str, args.block_rows))}`.",
           ["data", "block rows", "Hankel H(0)", "vgjax diagram, 30 orders [s]", "vgjax identify [s]",
            "vgjax first call [s]", "pyyeti ERA, order 60 only [s]", "pyyeti / vgjax",
            "physical modes: max rel. diff f / ζ"],
           [[f"{r['data']}, {r['fs_hz']:g} Hz", str(r["block_rows"]), f"{r['hankel'][0]} × {r['hankel'][1]}", f"{r['vgjax_stabilization_s']:.2f}",
             f"{r['vgjax_identify_s']:.2f}", f"{r['vgjax_first_call_s']:.1f}", f"{r['pyyeti_era_one_order_s']:.1f}",
             f"**{r['ratio']:.2g}×** ({r['ratio_min']:.2g}–{r['ratio_max']:.2g})", f"{r['max_rel_diff_frequency']:.1e} / {r['max_rel_diff_damping']:.1e}"]
            for r in rows],
           f"pyyeti does one order per call (full SVD of H(0)); vgjax's time is for all 30 orders. Warm medians: "
           f"vgjax of {args.repeats} calls, pyyeti of {args.pyyeti_repeats} calls after a warm-up call; the ratio's "
           f"range pairs the slowest with the fastest runs. Load average (1 min) {load_start:.2f} when the run "
           "started.", {"rows": rows})

if __name__ == "__main__":
    main()
