"""identify on a short clip's many channels: XLA compilations (cold) and time (warm) against
a plain NumPy SVD of the same block-Hankel matrix.

The case of issue 28: 300 samples × 1000 channels (a grid of tracked points on a 2 s clip at
150 fps), three decaying modes in 1 % noise. ``identify`` works on the channels' 37
principal components (one per 8 samples); its ERA Hankel matrix is ``(r m) × (T - r)``
with the block rows it picks. Cold: a fresh process per round (compilations counted by
JAX's monitoring events, and their seconds). Warm: the median of repeated calls in the
same process, the NumPy SVD of that Hankel matrix timed beside it, the ratio per round.

Then a long record, 9000 samples × 54 channels (60 s at 150 fps of 18 targets in 3D: the
antenna preset's size), five decaying modes: the cold identify, a cold identify of a record of
another length (7200 samples: only its decomposition is new) and the warm identify.

With ``--baseline-tree DIR`` (another checkout of vgjax) the same measurement runs on it,
rounds interleaved.

    python benchmarks/era_compiles.py [--rounds 3] [--repeats 9] [--baseline-tree DIR]
"""

import argparse
import json
import os
import time
import warnings

import numpy as np
from _common import baseline_command, counting_compilations, load_average, report, run_in_tree, run_times, span

T, M, FS = 300, 1000, 150.0
TRUE_FREQUENCY = np.array([3.1, 7.4, 12.9])
LONG_T, LONG_M = 9000, 54
LONG_FREQUENCY = np.array([0.21, 1.07, 1.26, 2.21, 2.39])  # the antenna preset's modes


def signal(n_samples=T, n_channels=M, frequency=TRUE_FREQUENCY, damping=(0.01, 0.015, 0.02)):
    rng = np.random.default_rng(0)
    t = np.arange(n_samples) / FS
    shapes = rng.normal(size=(len(frequency), n_channels))
    y = sum(np.exp(-2 * np.pi * f * d * t)[:, None] * np.cos(2 * np.pi * f * t)[:, None] * s[None]
            for f, d, s in zip(frequency, damping, shapes))
    return y + 0.01 * rng.normal(size=y.shape)


def measure(repeats: int) -> dict:
    """In this (fresh) process: one cold identify (seconds, compilations, compile seconds),
    then the warm medians of identify, identify(excitation='free') and the NumPy SVD."""
    import vgjax

    count = counting_compilations()
    y = signal()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        t0 = time.perf_counter()
        modes = vgjax.identify(y, FS)
        seconds = time.perf_counter() - t0
        compilations, compile_seconds = count["n"], count["seconds"]
        H0 = hankel_of_identify(y)
        calls = {"warm_seconds": lambda: vgjax.identify(y, FS),
                 "warm_free_seconds": lambda: vgjax.identify(y, FS, excitation="free")}
        times = {k: [] for k in calls}
        for _ in range(repeats + 1):  # interleaved: both see the same load; the first call of each is dropped
            for k, call in calls.items():
                times[k].append(run_times(call, 1, warmup=0)[0])
        # the SVD at its best: its own run of calls (right after XLA's, NumPy's BLAS threads share the
        # cores with XLA's still spinning ones: right after an identify, the SVD took up to 1.6x as long, one-off)
        svd = run_times(lambda: np.linalg.svd(H0, full_matrices=False), repeats, warmup=2)
        long = signal(LONG_T, LONG_M, LONG_FREQUENCY, (0.0003, 0.0014, 0.0006, 0.0038, 0.0026))
        t0 = time.perf_counter()
        long_modes = vgjax.identify(long, FS)
        long_cold = time.perf_counter() - t0
        t0 = time.perf_counter()
        vgjax.identify(long[: LONG_T * 4 // 5], FS)
        long_second = time.perf_counter() - t0
        long_warm = run_times(lambda: vgjax.identify(long, FS), max(3, repeats // 3), warmup=0)
    return {"long_cold_seconds": long_cold, "long_second_length_seconds": long_second,
            "long_warm_seconds": float(np.median(long_warm)),
            "long_frequency": np.asarray(long_modes.frequency).tolist(),
            "seconds": seconds, "compilations": compilations, "compile_seconds": compile_seconds,
            **{k: float(np.median(v[1:])) for k, v in times.items()}, "svd_seconds": float(np.median(svd)),
            "hankel_shape": list(H0.shape),
            "frequency": np.asarray(modes.frequency).tolist(), "vgjax": os.path.dirname(vgjax.__file__)}


def hankel_of_identify(y):
    """The ERA block-Hankel matrix identify factors (its principal components, its block rows)."""
    from vgjax import eigensystem
    from vgjax.stabilization_diagram import SAMPLES_PER_CHANNEL

    flat = y - y.mean(axis=0)
    basis = np.linalg.svd(flat, full_matrices=False)[2][:T // SAMPLES_PER_CHANNEL].T
    reduced = flat @ basis
    _, _, _, r, _ = eigensystem.check_signal(reduced, FS, None, None)
    c = T - r
    return np.concatenate([reduced[i:i + c] for i in range(r)], axis=1).T  # (r m, c)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--repeats", type=int, default=9)
    parser.add_argument("--baseline-tree", help="another vgjax checkout, run side by side")
    parser.add_argument("--measure", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.measure:
        print(json.dumps(measure(args.repeats)))
        return
    sides = {"this tree": None} | ({"baseline": args.baseline_tree} if args.baseline_tree else {})
    runs = {side: [] for side in sides}
    for _ in range(args.rounds):  # interleaved, a fresh process each: both sides see the same machine load
        for side, tree in sides.items():
            runs[side].append(run_in_tree(__file__, ["--measure", "--repeats", str(args.repeats)], tree))
    rows = []
    for side, r in runs.items():
        ratio = [x["warm_seconds"] / x["svd_seconds"] for x in r]
        ratio_free = [x["warm_free_seconds"] / x["svd_seconds"] for x in r]
        compilations = sorted({x["compilations"] for x in r})
        long_rows = [[side, f"long record {LONG_T} × {LONG_M}: cold identify",
                      span([x["long_cold_seconds"] for x in r], "{:.1f}".format) + " s", "after the short case"],
                     [side, f"long record: cold identify of another length ({LONG_T * 4 // 5} samples)",
                      span([x["long_second_length_seconds"] for x in r], "{:.1f}".format) + " s", "right after it"],
                     [side, "long record: warm identify", span([x["long_warm_seconds"] for x in r], "{:.2f}".format)
                      + " s", "median of each round"]]
        rows += [[side, "cold identify (fresh process)", span([x["seconds"] for x in r], "{:.1f}".format) + " s",
                  f"{'–'.join(map(str, compilations[::max(1, len(compilations) - 1)]))} compilations, "
                  f"{span([x['compile_seconds'] for x in r], '{:.1f}'.format)} s compiling"],
                 [side, "warm identify", span([x["warm_seconds"] for x in r], "{:.3f}".format) + " s",
                  "median of each round"],
                 [side, "warm identify(excitation='free')",
                  span([x["warm_free_seconds"] for x in r], "{:.3f}".format) + " s", "ERA only: no SSI-cov check pass"],
                 [side, "NumPy SVD of its Hankel matrix {} × {}".format(*r[0]["hankel_shape"]),
                  span([x["svd_seconds"] for x in r], "{:.3f}".format) + " s", "in the same process"],
                 [side, "warm identify / NumPy SVD", span(ratio, lambda v: f"{v:.1f}×"),
                  f"goal ≤ 3×; {args.rounds} rounds"],
                 [side, "warm identify(excitation='free') / NumPy SVD", span(ratio_free, lambda v: f"{v:.1f}×"), ""],
                 *long_rows]
    if args.baseline_tree:
        this, base = runs["this tree"], runs["baseline"]
        rows.append(["this tree / baseline", "warm identify", span([a["warm_seconds"] / b["warm_seconds"]
                                                                    for a, b in zip(this, base)], lambda v: f"{v:.2f}×"),
                     "per round"])
        rows += [["this tree / baseline", f"long record: {what}",
                  span([a[key] / b[key] for a, b in zip(this, base)], lambda v: f"{v:.2f}×"), "per round"]
                 for what, key in (("warm identify", "long_warm_seconds"),
                                   ("cold identify of another length", "long_second_length_seconds"))]
    found = runs["this tree"][0]["frequency"]
    long_found = runs["this tree"][0]["long_frequency"]
    notes = (f"Modes found: {', '.join(f'{f:.3f}' for f in found)} Hz "
             f"(true {', '.join(f'{f:g}' for f in TRUE_FREQUENCY)}); "
             f"in the long record {', '.join(f'{f:.3f}' for f in long_found)} Hz (true "
             f"{', '.join(f'{f:g}' for f in LONG_FREQUENCY)}; its Gram matrix is 1566², of which ERA keeps 60 "
             "eigenpairs). "
             "identify with its defaults (excitation='auto': ERA, the excitation check, SSI-cov's check pass; "
             "decimate='auto'); each decomposition is compiled once per data shape and reused for every order, "
             "and a short record of many channels factors its Hankel matrix directly (its columns are fewer than "
             f"its rows), not the Gram matrix. Warm: the median of {args.repeats} calls after one, in the process "
             "that made the cold call, the two identify calls taking turns; the SVD's then in a run of their own. Load average (1 min) {:.2f} when the run ended.".format(load_average()))
    command = baseline_command(f"python benchmarks/era_compiles.py --rounds {args.rounds} --repeats {args.repeats}",
                               args.baseline_tree)
    report("era_compiles", "identify on 300 samples × 1000 channels: compilations and warm time", command + ".",
           ["code", "what", "time", "notes"], rows, notes, {"runs": runs})


if __name__ == "__main__":
    main()
