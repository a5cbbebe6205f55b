"""vgjax on a GPU against the CPU: timings and agreement (one short script, < 5 min).

Times triangulation, ``refine``, ``refine_batch`` (vmapped groups of 4, the setting that
pays on an accelerator) and tracking of rendered frames, warm (median of 3; compile time
apart), on the CPU and on the first GPU, and checks that both give the same numbers
(frequencies and damping ratios to 1e-6 relative, tracks to 1e-6 px). Without a GPU it
says so and times the CPU only.

    python benchmarks/gpu.py [--duration 60]
"""

import argparse

import time

import jax
import numpy as np
from _common import report, run_times

import vgjax
from vgjax import simulate, tracking


def timed(fn):
    t0 = time.perf_counter()
    out = fn()
    jax.block_until_ready(jax.tree_util.tree_leaves(out))
    compile_s = time.perf_counter() - t0
    times = run_times(lambda: jax.block_until_ready(jax.tree_util.tree_leaves(fn())), 3, warmup=0)
    return out, compile_s, float(np.median(times))


def suite(device, duration):
    ex = simulate.antenna(noise_px=0.1, duration=duration)
    batch = [simulate.antenna(noise_px=0.1, duration=duration, seed=s) for s in range(4)]
    with jax.default_device(device):
        start, _ = vgjax.two_stage(ex.cameras, ex.uv, ex.fs)
        inits = [start] * len(batch)
        uv_b = np.stack([b.uv for b in batch])
        out = {}
        out["triangulate"] = timed(lambda: vgjax.triangulate(ex.cameras, ex.uv, refine_steps=2))
        out["refine"] = timed(lambda: vgjax.refine(ex.cameras, ex.uv, ex.fs, start))
        out["refine_batch"] = timed(lambda: vgjax.refine_batch(ex.cameras, uv_b, ex.fs, inits, batch_size=4))
        short = simulate.antenna(noise_px=0.0, duration=2.0)
        videos = [simulate.render(short, c) for c in range(2)]
        uv0 = np.stack([v.uv_true[0] for v in videos])
        out["track"] = timed(lambda: tracking.track(videos, uv0).uv)
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=60.0, help="record length of the antenna preset, s")
    args = ap.parse_args()
    try:
        gpu = jax.devices("gpu")[0]
    except RuntimeError:
        gpu = None
    cpu = jax.devices("cpu")[0]
    results = {"cpu": suite(cpu, args.duration)}
    if gpu is not None:
        results["gpu"] = suite(gpu, args.duration)
    rows, agree = [], {}
    for name in ("triangulate", "refine", "refine_batch", "track"):
        c = results["cpu"][name]
        row = [name, f"{c[1]:.1f}", f"{c[2]:.3f}"]
        if gpu is not None:
            g = results["gpu"][name]
            row += [f"{g[1]:.1f}", f"{g[2]:.3f}", f"{c[2] / g[2]:.2f}"]
            if name in ("refine", "refine_batch"):
                for key in ("frequency", "damping"):
                    a, b = np.asarray(getattr(c[0].modes, key)), np.asarray(getattr(g[0].modes, key))
                    agree[f"{name} {key}"] = float(np.max(np.abs(a - b) / np.abs(a)))
            else:
                a, b = np.asarray(c[0]), np.asarray(g[0])
                agree[name] = float(np.nanmax(np.abs(a - b)))
        else:
            row += ["—", "—", "—"]
        rows.append(row)
    card = gpu.device_kind if gpu is not None else "none found"
    notes = ("Agreement (max relative difference of f and ζ; max |Δ| of positions mm / tracks px): "
             + (", ".join(f"{k} {v:.1e}" for k, v in agree.items()) if agree else "no GPU: not checked") + ".")
    report("gpu", "vgjax on a GPU against the CPU", f"GPU: {card}. Antenna preset, {args.duration:g} s at 150 fps, 0.1 px; "
           "refine_batch: 4 recordings, batch_size=4; tracking: 300 rendered frames, 2 cameras, 18 targets. "
           f"Command: `python benchmarks/gpu.py --duration {args.duration:g}`.",
           ["step", "CPU compile [s]", "CPU warm [s]", "GPU compile [s]", "GPU warm [s]", "CPU / GPU"], rows, notes,
           {"gpu": card, "agreement": agree,
            "times": {d: {k: {"compile_s": v[1], "warm_s": v[2]} for k, v in r.items()} for d, r in results.items()}})


if __name__ == "__main__":
    main()
