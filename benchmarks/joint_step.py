"""One step of the joint fit against its memory-bandwidth bound.

A Levenberg–Marquardt step of :func:`vgjax.refine` forms the Gauss–Newton blocks at the
current point (``model.normal_blocks``), solves the Schur-reduced system
(:func:`vgjax.joint.schur.schur_solve`) and evaluates the residuals at the trial point.
Its bound is one pass over the Jacobian's non-zeros at the machine's read bandwidth:
``8 nnz / bandwidth``, with ``nnz`` the structural non-zeros of ``J`` (each observed pixel
coordinate depends on its target's ``3q`` coefficients, the ``2n`` poles and its camera's
``m`` other globals: that camera's pose); beside it the arithmetic bound of the products
that form the normal blocks at the machine's matrix-product rate, and the bandwidth the
fastest of a NumPy and a compiled JAX sum over a 512 MB array (median of 5 each). The step
is warm, each part the median of ``--repeats`` calls, compiled beforehand (its compile time
reported separately).

Cases: the antenna (2 cameras × 18 targets × 9000 frames, 5 modes: ``joint_speed``'s
problem) and the scale case of ``joint_scale`` (4 cameras × 100 targets × 20 000 frames,
10 modes). With ``--baseline-tree DIR`` (another checkout of vgjax) the same measurement
runs in a fresh process of each tree, rounds interleaved.

    python benchmarks/joint_step.py [--rounds 3] [--repeats 5] [--baseline-tree DIR]
"""

import argparse
import json
import os
import time

import numpy as np
from _common import baseline_command, load_average, median_time, report, run_in_tree, span


def bandwidth(repeats: int = 5) -> float:
    """Read bandwidth (bytes/s) of float64 data: the faster of NumPy's and a compiled JAX sum
    of 512 MB (the bytes counted are the array's own: without 64-bit mode JAX would hold
    float32, half of them)."""
    import jax
    import jax.numpy as jnp

    a = np.random.default_rng(0).random(64 * 2**20)
    total = jax.jit(jnp.sum)
    a_jax = _as(a, np.float64)
    return max(x.nbytes / median_time(fn, repeats) for x, fn in ((a, a.sum),
                                                                 (a_jax, lambda: total(a_jax).block_until_ready())))


def matmul_rate(repeats: int = 5, dtype=np.float64) -> float:
    """Matrix-product rate (flop/s) of a compiled 2000 × 2000 product in ``dtype`` (float64 by default)."""
    import jax

    A = _as(np.random.default_rng(0).random((2000, 2000)), dtype)
    product = jax.jit(lambda a: a @ a)
    return 2 * 2000**3 / median_time(lambda: product(A).block_until_ready(), repeats)


def _as(a: np.ndarray, dtype):
    """``a`` as a JAX array of ``dtype``, 64-bit mode on for float64 (the default
    float32 would make a float64 figure of a float32 measurement)."""
    import jax
    import jax.numpy as jnp

    if np.dtype(dtype).itemsize == 8:
        jax.config.update("jax_enable_x64", True)
    out = jnp.asarray(a, dtype=dtype)
    if out.dtype != np.dtype(dtype):
        raise RuntimeError(f"JAX holds {out.dtype}, not {np.dtype(dtype)}")
    return out


def _problem(case: str):
    import vgjax
    from vgjax import simulate

    if case == "antenna":
        from joint_speed import antenna_problem

        return antenna_problem(60.0)
    from joint_scale import plate

    cams, X0, truth = plate(100, 10, 4)
    ex = simulate.experiment(cams, X0, truth, 150.0, 20000 / 150.0, 0.1, seed=1)
    tr = ex.truth
    start = vgjax.Modes(frequency=tr.frequency * 1.002, damping=tr.damping * 1.5, shapes=tr.shapes * 1.05,
                        emac=np.ones(10), mpc=np.ones(10))
    return ex, start


def measure(case: str, repeats: int) -> dict:
    """Warm times (s) of the step's parts, their compile time and the Jacobian's size."""
    import jax

    import vgjax
    from vgjax.joint import schur

    ex, start = _problem(case)
    model, y0, _ = vgjax.joint.joint_problem(ex.cameras, ex.uv, ex.fs, start)
    normal_blocks = jax.jit(lambda m, y: m.normal_blocks(y))
    residuals = jax.jit(lambda m, y: m.residuals(y))
    solve = jax.jit(schur.schur_solve)
    t0 = time.perf_counter()
    blocks = jax.block_until_ready(normal_blocks(model, y0))
    jax.block_until_ready((residuals(model, y0), solve(*blocks, 1e-3)))
    compile_s = time.perf_counter() - t0
    out = {"compile_s": compile_s}
    for name, fn in (("normal_blocks", lambda: normal_blocks(model, y0)), ("residuals", lambda: residuals(model, y0)),
                     ("schur_solve", lambda: solve(*blocks, 1e-3))):
        out[name] = median_time(lambda: jax.block_until_ready(fn()), repeats)
    out["step_s"] = out["normal_blocks"] + out["residuals"] + out["schur_solve"]
    C, T, P, _ = ex.uv.shape
    rows = 2 * int(np.sum(np.asarray(model.weight) > 0))  # observed pixel coordinates
    n, q = y0.poles.shape[0], y0.local.shape[1]
    m = 6 * model.free_cameras + 9 * model.free_intrinsics + model.time_offsets  # a camera's globals but the poles
    m_y = 9 * model.free_intrinsics + model.time_offsets  # those with per-sample columns (the pose's come from U)
    # the products of Cameras.normal_blocks per (target, camera, frame): U = B B^T kron M and its two time-weighted
    # copies (the poles' blocks) from the q (q + 1) / 2 distinct products B_i B_j and the 6 distinct entries of the
    # symmetric M (9 q (q + 1) multiply-adds), [W, bp] = [B, t B] kron P^T Y (6 q (m_y + 1)), [V, bg] = Y^T Y
    # (2 (m_y + 1)^2); the pose's and poles' blocks from U per target and camera are not per frame (left out)
    flops = 2 * P * C * T * (9 * q * (q + 1) + 6 * q * (m_y + 1) + 2 * (m_y + 1) ** 2)
    out.update(rows=rows, nnz=rows * (3 * q + 2 * n + m), flops=flops, cameras=C, targets=P, frames=T, modes=n,
               vgjax=os.path.dirname(vgjax.__file__))
    return out


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--cases", default="antenna,scale")
    parser.add_argument("--baseline-tree", help="another vgjax checkout, run side by side")
    parser.add_argument("--measure", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.measure:
        print(json.dumps(measure(args.measure, args.repeats)))
        return
    load_start = load_average()
    bw, rate = bandwidth(), matmul_rate()
    sides = {"this tree": None} | ({"baseline": args.baseline_tree} if args.baseline_tree else {})
    cases = args.cases.split(",")
    runs = {case: {side: [] for side in sides} for case in cases}
    for _ in range(args.rounds):  # interleaved: both sides see the same machine load
        for case in cases:
            for side, tree in sides.items():
                run = run_in_tree(__file__, ["--measure", case, "--repeats", str(args.repeats)], tree)
                if tree:  # the products counted are this tree's (the baseline's differ)
                    run.pop("flops")
                runs[case][side].append(run)
    rows = []
    for case in cases:
        for side in sides:
            r = runs[case][side]
            bound = 8 * r[0]["nnz"] / bw
            flop_bound = r[0]["flops"] / rate if "flops" in r[0] else None
            rows.append([f"{case}: {r[0]['cameras']} cameras × {r[0]['targets']} targets × {r[0]['frames']} frames, "
                         f"{r[0]['modes']} modes", side, f"{r[0]['nnz'] / 1e6:.0f} M",
                         f"{1e3 * bound:.0f} ms",
                         span([x["normal_blocks"] for x in r], lambda v: f"{1e3 * v:.0f}"),
                         span([x["residuals"] for x in r], lambda v: f"{1e3 * v:.1f}"),
                         span([x["schur_solve"] for x in r], lambda v: f"{1e3 * v:.1f}"),
                         span([x["step_s"] for x in r], lambda v: f"{1e3 * v:.0f} ms"),
                         span([x["step_s"] / bound for x in r], lambda v: f"{v:.1f}×"),
                         f"{1e3 * flop_bound:.0f} ms" if flop_bound else "—",
                         span([x["step_s"] / flop_bound for x in r], lambda v: f"{v:.1f}×") if flop_bound else "—",
                         span([x["compile_s"] for x in r], lambda v: f"{v:.1f} s")])
        if args.baseline_tree:
            ratio = [a["step_s"] / b["step_s"] for a, b in zip(runs[case]["this tree"], runs[case]["baseline"])]
            rows.append([f"{case}: step, this tree / baseline", "", "", "", "", "", "", span(ratio, lambda v: f"{v:.2f}×"),
                         "per round", "", "", ""])
    command = baseline_command(f"python benchmarks/joint_step.py --rounds {args.rounds} --repeats {args.repeats}",
                               args.baseline_tree)
    notes = (f"Read bandwidth {bw / 1e9:.1f} GB/s and float64 matrix-product rate {rate / 1e9:.0f} Gflop/s (measured "
             "in this run). Step = normal blocks + residuals + Schur "
             f"solve, each the median of {args.repeats} warm calls, ranges over {args.rounds} rounds (a fresh process "
             "each). Bound = one pass over the Jacobian's structural non-zeros (8 bytes each) at that bandwidth; "
             "the solver never forms J, so the bound is what streaming J once would cost. Products bound = the "
             "multiply-adds of the normal blocks' products over time (9 q (q + 1) + 6 q (m + 1) + 2 (m + 1)^2 per "
             "target, camera and frame; q coefficients per coordinate, m a camera's globals with per-sample columns: "
             "its intrinsics and time offset where free, not its pose or the 2n poles, whose blocks come from U and "
             "its time-weighted copies) at that rate: the step cannot be faster than its "
             "arithmetic either (this tree's products; the baseline's differ). "
             f"Load average (1 min) {load_start:.2f} when the run started.")
    report("joint_step", "One joint-fit step against its memory-bandwidth bound", command + ".",
           ["problem", "code", "J non-zeros", "bandwidth bound", "normal blocks ms", "residuals ms", "Schur solve ms",
            "step", "step / bandwidth bound", "products bound", "step / products bound", "compile"], rows, notes,
           {"bandwidth_bytes_per_s": bw, "matmul_flops_per_s": rate, "runs": runs,
                                                      "load_average_start": load_start})


if __name__ == "__main__":
    main()
