"""identify on a short clip's many channels: XLA compilations (cold) and time (warm) against
a plain NumPy SVD of the same block-Hankel matrix.

The case of issue 28: 300 samples × 1000 channels (a grid of tracked points on a 2 s clip at
150 fps), three decaying modes in 1 % noise. ``identify`` works on the channels' 37
principal components (one per 8 samples); its ERA Hankel matrix is ``(r m) × (T - r)``
with the block rows it picks. Cold: a fresh process per round (compilations counted by
JAX's monitoring events, and their seconds). Warm: the median of repeated calls in one
process, the NumPy SVD of that Hankel matrix timed beside it, the ratio per round.

    python benchmarks/era_compiles.py [--rounds 3] [--repeats 5]
"""

import argparse
import json
import subprocess
import sys
import time
import warnings

import numpy as np
from _common import median_time, report

T, M, FS = 300, 1000, 150.0
TRUE_FREQUENCY = np.array([3.1, 7.4, 12.9])


def signal():
    rng = np.random.default_rng(0)
    t = np.arange(T) / FS
    z = np.array([0.01, 0.015, 0.02])
    shapes = rng.normal(size=(3, M))
    y = sum(np.exp(-2 * np.pi * f * d * t)[:, None] * np.cos(2 * np.pi * f * t)[:, None] * s[None]
            for f, d, s in zip(TRUE_FREQUENCY, z, shapes))
    return y + 0.01 * rng.normal(size=y.shape)


def cold() -> dict:
    """One cold identify in this (fresh) process: seconds, compilations, compile seconds."""
    from jax._src import monitoring

    import vgjax

    count = {"n": 0, "seconds": 0.0}

    def listener(event, duration, **_):
        if event == "/jax/core/compile/backend_compile_duration":
            count["n"] += 1
            count["seconds"] += duration

    monitoring.register_event_duration_secs_listener(listener)
    y = signal()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        t0 = time.perf_counter()
        modes = vgjax.identify(y, FS)
        seconds = time.perf_counter() - t0
    return {"seconds": seconds, "compilations": count["n"], "compile_seconds": count["seconds"],
            "frequency": np.asarray(modes.frequency).tolist()}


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
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--cold", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.cold:
        print(json.dumps(cold()))
        return
    import vgjax

    colds = []
    for _ in range(args.rounds):
        out = subprocess.run([sys.executable, __file__, "--cold"], capture_output=True, text=True, check=True)
        colds.append(json.loads(out.stdout.strip().splitlines()[-1]))
    y = signal()
    H0 = hankel_of_identify(y)
    warm, free, svd = [], [], []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for _ in range(args.rounds):  # interleaved: both sides see the same machine load
            warm.append(median_time(lambda: vgjax.identify(y, FS), args.repeats))
            free.append(median_time(lambda: vgjax.identify(y, FS, excitation="free"), args.repeats))
            svd.append(median_time(lambda: np.linalg.svd(H0, full_matrices=False), args.repeats))
    ratio, ratio_free = np.array(warm) / np.array(svd), np.array(free) / np.array(svd)
    found = colds[0]["frequency"]
    rows = [["cold identify (fresh process)", f"{min(c['seconds'] for c in colds):.1f}–{max(c['seconds'] for c in colds):.1f} s",
             f"{min(c['compilations'] for c in colds)}–{max(c['compilations'] for c in colds)} compilations, "
             f"{min(c['compile_seconds'] for c in colds):.1f}–{max(c['compile_seconds'] for c in colds):.1f} s compiling"],
            ["warm identify", f"{min(warm):.3f}–{max(warm):.3f} s", "median of each round"],
            ["warm identify(excitation='free')", f"{min(free):.3f}–{max(free):.3f} s", "ERA only: no SSI-cov check pass"],
            [f"NumPy SVD of its Hankel matrix {H0.shape[0]} × {H0.shape[1]}", f"{min(svd):.3f}–{max(svd):.3f} s", ""],
            ["warm identify / NumPy SVD", f"{ratio.min():.1f}–{ratio.max():.1f}×", f"goal ≤ 3×; {args.rounds} rounds"],
            ["warm identify(excitation='free') / NumPy SVD", f"{ratio_free.min():.1f}–{ratio_free.max():.1f}×", ""]]
    notes = (f"Modes found: {', '.join(f'{f:.3f}' for f in found)} Hz (true {', '.join(f'{f:g}' for f in TRUE_FREQUENCY)}). "
             "identify with its defaults (excitation='auto': ERA, the excitation check, SSI-cov's check pass; "
             "decimate='auto'); each decomposition is compiled once per data shape and reused for every order, "
             "and a short record of many channels factors its Hankel matrix directly (its columns are fewer than "
             "its rows), not the Gram matrix.")
    report("era_compiles", "identify on 300 samples × 1000 channels: compilations and warm time",
           f"`python benchmarks/era_compiles.py --rounds {args.rounds} --repeats {args.repeats}`.",
           ["what", "time", "notes"], rows, notes,
           {"cold": colds, "warm_seconds": warm, "warm_free_seconds": free, "svd_seconds": svd, "hankel_shape": list(H0.shape),
            "ratio": ratio.tolist(), "ratio_free": ratio_free.tolist()})


if __name__ == "__main__":
    main()
