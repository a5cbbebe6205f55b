"""choose_rate_and_duration over its default grid: XLA compilations (cold) and time (cold and warm).

The seed case: the antenna (18 targets, the paper's two cameras, its five modes), the
default grid of 4 frame rates × 4 record lengths (50–300 fps, 10–120 s: 500 to 36 000
frames a cell), 0.1 px noise. Cold: a fresh process per round, the first call (compilations
counted by JAX's monitoring events from the process's start, the simulated layout's and
the cells' small eager operations included, and their seconds); warm: a second call on the
same grid in the same process. With ``--baseline-tree DIR`` (another checkout of vgjax) the same
measurement runs on it, rounds interleaved, and the two tables of bounds are compared.
With its default XLA flags (what users get).

    python benchmarks/design_compiles.py [--rounds 3] [--baseline-tree DIR]
"""

import argparse
import json
import os
import time

import numpy as np
from _common import baseline_command, counting_compilations, load_average, report, run_in_tree, span


def measure() -> dict:
    """In this (fresh) process: the cold call, then the warm one."""
    import vgjax
    from vgjax import design, simulate

    count = counting_compilations()
    ex = simulate.antenna(noise_px=0.1, duration=3.0)  # the layout and modes; its record is not used
    prediction = {"frequency": ex.truth.frequency, "damping": ex.truth.damping, "shapes": ex.truth.shapes}
    t0 = time.perf_counter()
    table = design.choose_rate_and_duration(ex.cameras, ex.truth.X0, prediction, 0.1)
    cold = time.perf_counter() - t0
    compilations, compile_seconds = count["n"], count["seconds"]
    t0 = time.perf_counter()
    design.choose_rate_and_duration(ex.cameras, ex.truth.X0, prediction, 0.1)
    warm = time.perf_counter() - t0
    return {"cold_seconds": cold, "warm_seconds": warm, "compilations": compilations,
            "compile_seconds": compile_seconds, "damping": np.asarray(table["damping"]).tolist(),
            "frequency": np.asarray(table["frequency"]).tolist(), "cells": int(np.asarray(table["damping"]).shape[0]
                                                                              * np.asarray(table["damping"]).shape[1]),
            "vgjax": os.path.dirname(vgjax.__file__)}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--baseline-tree", help="another vgjax checkout, run side by side")
    parser.add_argument("--measure", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.measure:
        print(json.dumps(measure()))
        return
    sides = {"this tree": None} | ({"baseline": args.baseline_tree} if args.baseline_tree else {})
    runs = {side: [] for side in sides}
    for _ in range(args.rounds):  # interleaved, a fresh process each: both sides see the same machine load
        for side, tree in sides.items():
            runs[side].append(run_in_tree(__file__, ["--measure"], tree))
    # one table of bounds per side (every round's is the same: the same program in a fresh process)
    bounds = {side: {k: r[0][k] for k in ("damping", "frequency")} for side, r in runs.items()}
    runs = {side: [{k: v for k, v in x.items() if k not in ("damping", "frequency")} for x in r]
            for side, r in runs.items()}
    rows = []
    for side, r in runs.items():
        compilations = sorted({x["compilations"] for x in r})
        rows += [[side, f"cold choose_rate_and_duration ({r[0]['cells']} cells, fresh process)",
                  span([x["cold_seconds"] for x in r], "{:.1f}".format) + " s",
                  f"{'–'.join(map(str, compilations[::max(1, len(compilations) - 1)]))} compilations, "
                  f"{span([x['compile_seconds'] for x in r], '{:.1f}'.format)} s compiling"],
                 [side, "warm (the same grid again)", span([x["warm_seconds"] for x in r], "{:.2f}".format) + " s",
                  "right after the cold call"]]
    notes = f"{args.rounds} rounds. Load average (1 min) {load_average():.2f} when the run ended."
    if args.baseline_tree:
        this, base = runs["this tree"], runs["baseline"]
        rows += [["this tree / baseline", what, span([a[key] / b[key] for a, b in zip(this, base)],
                                                     lambda v: f"{v:.2f}×"), "per round"]
                 for what, key in (("cold", "cold_seconds"), ("warm", "warm_seconds"))]
        worst = max(float(np.max(np.abs(np.asarray(bounds["this tree"][k]) / np.asarray(bounds["baseline"][k]) - 1)))
                    for k in ("damping", "frequency"))
        notes += f" The two trees' bounds agree to {worst:.1e} (largest relative difference over cells and modes)."
    command = baseline_command(f"python benchmarks/design_compiles.py --rounds {args.rounds}", args.baseline_tree)
    report("design_compiles", "choose_rate_and_duration on the antenna's default grid: compilations and time",
           command + ".", ["code", "what", "time", "notes"], rows, notes, {"runs": runs, "bounds": bounds})


if __name__ == "__main__":
    main()
