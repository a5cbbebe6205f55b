"""A joint fit's first call: XLA compilations and seconds (cold), against its warm time.

A user's first ``vgjax.refine`` in a fresh process compiles the solve; the test suite pays
this for every fit configuration. Per round, in a fresh process each: the antenna preset
(2 cameras, 6 targets, 8 s at 150 fps, 0.1 px noise) refined from a perturbed start with the
defaults; then a refine with another step budget (``max_steps=60``), and ``refine_batch`` of
two recordings. Compilations are counted by JAX's monitoring events (the simulation before
the first fit is not counted), and so are the seconds of tracing the Python functions to
jaxprs and lowering those to MLIR (before XLA compiles; paid again in a process whose
compiled programs come from a persistent compilation cache). Warm: the median of repeated
refines in one process.

With ``--baseline-tree DIR`` (another checkout of vgjax, e.g. an older commit) the same
rounds run there too, interleaved, and the table gives both side by side. With
``--xla-flags FLAGS`` (repeatable) this tree also runs with ``XLA_FLAGS=FLAGS`` (interleaved
alike), e.g. ``--xla_cpu_use_fusion_emitters=false``, the XLA:CPU kernel emitters the test
suite compiles with, and ``"--xla_cpu_use_fusion_emitters=false --xla_backend_optimization_level=0"``,
both of the suite's flags (``tests/conftest.py``).

    python benchmarks/refine_compiles.py [--rounds 3] [--baseline-tree DIR] [--xla-flags FLAGS ...]
"""

import argparse
import json
import os
import time
import warnings

import numpy as np
from _common import baseline_command, counting_compilations, covered_seconds, report, run_in_tree, span


def _perturbed(truth):
    import jax.numpy as jnp

    import vgjax

    return vgjax.Modes(frequency=jnp.asarray(truth.frequency * 1.001), damping=jnp.asarray(truth.damping * 1.3),
                       shapes=jnp.asarray(truth.shapes * 1.02), emac=jnp.ones(5), mpc=jnp.ones(5))


def cold(repeats: int) -> dict:
    """The three calls in this (fresh) process: seconds, compilations, compile seconds each."""
    import jax

    jax.config.update("jax_enable_x64", True)

    import vgjax
    from vgjax import simulate

    exs = [simulate.antenna(noise_px=0.1, duration=8.0, n_targets=6, seed=s) for s in (0, 1)]
    init = _perturbed(exs[0].truth)
    count = counting_compilations()
    out = {}
    calls = {"refine": lambda: vgjax.refine(exs[0].cameras, exs[0].uv, exs[0].fs, init),
             "refine, another max_steps": lambda: vgjax.refine(exs[0].cameras, exs[0].uv, exs[0].fs, init,
                                                              max_steps=60),
             "refine_batch of 2": lambda: vgjax.refine_batch(exs[0].cameras, np.stack([ex.uv for ex in exs]),
                                                             exs[0].fs, [init, init])}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for name, call in calls.items():
            count.update(n=0, seconds=0.0, tracing=[])
            t0 = time.perf_counter()
            fit = call()
            out[name] = {"seconds": time.perf_counter() - t0, "compilations": count["n"],
                         "compile_seconds": count["seconds"], "tracing_seconds": covered_seconds(count["tracing"])}
        warm = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            fit = calls["refine"]()
            warm.append(time.perf_counter() - t0)
    out["warm_refine_seconds"] = float(np.median(warm))
    out["damping"] = np.asarray(fit.modes.damping).tolist()
    out["vgjax"] = os.path.dirname(vgjax.__file__)
    return out


def _seconds(run: dict, key: str) -> float:
    """A call's seconds in one round's results (a call's entry, or the warm median itself)."""
    return run[key]["seconds"] if isinstance(run[key], dict) else run[key]


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--baseline-tree", help="another vgjax checkout, run side by side")
    parser.add_argument("--xla-flags", action="append", default=[],
                        help="XLA_FLAGS for a further side: this tree compiled with them (repeatable)")
    parser.add_argument("--cold", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.cold:
        print(json.dumps(cold(args.repeats)))
        return
    default_flags = {"XLA_FLAGS": os.environ.get("XLA_FLAGS", "")}  # the sides without --xla-flags: as called
    sides = {"this tree": (None, default_flags)}
    if args.baseline_tree:
        sides["baseline"] = (args.baseline_tree, default_flags)
    for flags in args.xla_flags:
        sides[f"this tree, XLA_FLAGS={flags}"] = (None, {"XLA_FLAGS": flags})
    runs = {side: [] for side in sides}
    for _ in range(args.rounds):  # interleaved: every side sees the same machine load
        for side, (tree, env) in sides.items():
            runs[side].append(run_in_tree(__file__, ["--cold", "--repeats", str(args.repeats)], tree, env))
    rows = []
    for call in ("refine", "refine, another max_steps", "refine_batch of 2"):
        for side in sides:
            r = [x[call] for x in runs[side]]
            rows.append([call, side, span([x["seconds"] for x in r], lambda v: f"{v:.1f} s"),
                         span([x["compilations"] for x in r], str),
                         span([x["compile_seconds"] for x in r], lambda v: f"{v:.1f} s"),
                         span([x["tracing_seconds"] for x in r], lambda v: f"{v:.1f} s")])
    for side in sides:
        rows.append(["refine, warm (median)", side, span([x["warm_refine_seconds"] for x in runs[side]],
                                                          lambda v: f"{v:.3f} s"), "", "", ""])
    notes = ("Each call in the order listed, in one fresh process per round (the later calls reuse what the "
             "earlier compiled). ")
    this = runs["this tree"]
    for side in list(sides)[1:]:
        for key, what in (("refine", "first refine"), ("warm_refine_seconds", "warm refine")):
            ratio = np.array([_seconds(x, key) for x in this]) / np.array([_seconds(x, key) for x in runs[side]])
            rows.append([f"{what}, this tree / {side}", "", f"{ratio.min():.2f}–{ratio.max():.2f}×", "", "per round",
                         ""])
        same = np.allclose(this[0]["damping"], runs[side][0]["damping"], rtol=1e-8)
        notes += f"Fitted damping ratios the same in this tree and {side} (rtol 1e-8): {same}. "
    command = f"python benchmarks/refine_compiles.py --rounds {args.rounds}"
    for flags in args.xla_flags:
        command += f" --xla-flags={flags}" if " " not in flags else f' --xla-flags="{flags}"'
    command = baseline_command(command, args.baseline_tree)
    report("refine_compiles", "A joint fit's first call: compilations and seconds", command + ".",
           ["call", "code", "time", "compilations", "compiling", "tracing and lowering"], rows, notes, {"runs": runs})


if __name__ == "__main__":
    main()
