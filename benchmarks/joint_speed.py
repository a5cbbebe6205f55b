"""Speed of the joint fit: vgjax's Schur-complement LM against scipy's sparse TRF.

Both minimise the same residuals (vgjax's jitted residual function, flattened, with the
pixels at unit weight: `refine(..., noise_px=1.0)`, one solve) from the same start
(two-stage modes on `simulate.antenna`, 0.1 px, 2 cameras, 18 targets, 5 modes, 9000
frames). scipy gets the exact Jacobian of those residuals from JAX derivatives, as a
sparse matrix (a target's residuals depend on its own 3 + 6n parameters and on the poles
and poses, so 55 forward-mode products give every non-zero: Curtis, Powell & Reid 1974),
`x_scale="jac"` and the LSMR trust-region solver that sparse Jacobians get. A labelled
row gives scipy's finite differences on the same sparsity (one run: it is the slow one).
Rounds alternate the solvers; each round times one warm vgjax solve and one scipy solve,
and the ratio is reported as the median with its range over the rounds. scipy stops
(callback) once its cost is within 1e-6 of vgjax's, or at `--scipy-limit` seconds.

With ``--baseline-tree DIR`` (another checkout of vgjax) each round also times vgjax's warm
solves (one solve and the defaults, medians of ``--repeats``) in a fresh process of each
tree, rounds interleaved, and reports their ratio per round.

    python benchmarks/joint_speed.py [--duration 60] [--rounds 3] [--baseline-tree DIR]
"""

import argparse
import json
import os
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import scipy.optimize
import scipy.sparse
from _common import baseline_command, load_average, median_time, report, run_in_tree, span

import vgjax
from vgjax import simulate
from vgjax.joint import schur


def scipy_problem(ex, init):
    """Flat residual function, exact sparse Jacobian function, start and sparsity pattern
    of vgjax's joint problem."""
    model, y0, _ = vgjax.joint.joint_problem(ex.cameras, ex.uv, ex.fs, init)
    uv = np.asarray(ex.uv)
    # flat vector: the globals (poles, pose) first, then the targets' blocks
    g0 = schur.global_vector(y0)
    x0 = jnp.concatenate([g0, y0.local.reshape(-1)])
    unravel = lambda x: eqx.tree_at(lambda p: p.local, schur.with_globals(y0, x[:g0.size]),  # noqa: E731
                                    x[g0.size:].reshape(y0.local.shape))
    flat = lambda x: jax.flatten_util.ravel_pytree(model.residuals(unravel(x)))[0]  # noqa: E731
    res = jax.jit(flat)
    # residuals: obs (P, C, T, 2), then the prior (C, 6)
    n_poles, n_pose = y0.poles.size, y0.extra["pose"].size
    P, dp = y0.local.shape[0], y0.local[0].size
    C, T = uv.shape[0], uv.shape[1]
    n_global, per_target = n_poles + n_pose, C * T * 2
    n_obs, n_rows = P * per_target, P * per_target + C * 6
    # seed vectors: one per global parameter, and one per local index k perturbing parameter k
    # of every target at once (targets share no residual rows, so their columns separate)
    seeds = np.zeros((n_global + dp, x0.size))
    seeds[np.arange(n_global), np.arange(n_global)] = 1.0
    for k in range(dp):
        seeds[n_global + k, n_global + np.arange(P) * dp + k] = 1.0
    seeds = jnp.asarray(seeds)
    products = jax.jit(lambda x: jax.vmap(lambda v: jax.jvp(flat, (x,), (v,))[1])(seeds))  # (n_global + dp, rows)
    p_of_row = np.arange(n_obs) // per_target
    obs_cols = np.concatenate([np.broadcast_to(np.arange(n_global), (n_obs, n_global)),
                               n_global + p_of_row[:, None] * dp + np.arange(dp)], axis=1)
    indices = np.concatenate([obs_cols.ravel(), np.tile(np.arange(n_global), C * 6)]).astype(np.int64)
    indptr = np.concatenate([np.arange(n_obs + 1) * (n_global + dp),
                             n_obs * (n_global + dp) + np.arange(1, C * 6 + 1) * n_global]).astype(np.int64)

    def jac(x):
        JV = np.asarray(products(jnp.asarray(x)))  # (n_global + dp, rows): column k of J times seed k
        data_ = np.concatenate([JV[:, :n_obs].T.ravel(), JV[:n_global, n_obs:].T.ravel()])
        return scipy.sparse.csr_matrix((data_, indices, indptr), shape=(n_rows, x0.size))

    sparsity = scipy.sparse.csr_matrix((np.ones(indices.size, bool), indices, indptr), shape=(n_rows, x0.size))
    return (lambda x: np.asarray(res(x))), jac, np.asarray(x0), sparsity


def run_scipy(fun, x0, cost_v, limit, **kwargs):
    """One scipy solve, stopped at vgjax's cost (+1e-6 relative) or the time limit."""
    trace = []
    t0 = time.perf_counter()

    def stop(intermediate_result):
        trace.append((time.perf_counter() - t0, float(intermediate_result.cost)))
        if trace[-1][1] <= cost_v * (1 + 1e-6) or trace[-1][0] > limit:
            raise StopIteration

    sol = scipy.optimize.least_squares(fun, x0, method="trf", x_scale="jac", ftol=1e-12, xtol=1e-12, gtol=1e-12,
                                       callback=stop, **kwargs)
    return time.perf_counter() - t0, sol, trace


def antenna_problem(duration: float):
    """The antenna preset and its two-stage start (the modes nearest the true frequencies)."""
    ex = simulate.antenna(noise_px=0.1, duration=duration, seed=0)
    modes, _ = vgjax.two_stage(ex.cameras, ex.uv, ex.fs)
    f = np.asarray(modes.frequency)
    return ex, modes.select(np.asarray([int(np.argmin(np.abs(f - ft))) for ft in ex.truth.frequency]))


def measure_vgjax(duration: float, tol: float, repeats: int) -> dict:
    """Warm medians (s) of one solve and of the defaults in this process's vgjax."""
    ex, init = antenna_problem(duration)

    def solve(**kw):
        return lambda: vgjax.refine(ex.cameras, ex.uv, ex.fs, init, rtol=tol, atol=tol, **kw).cost.block_until_ready()

    one, default = solve(noise_px=1.0), solve()
    return {"one_solve_s": median_time(one, repeats), "default_s": median_time(default, repeats),
            "vgjax": os.path.dirname(vgjax.__file__)}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--rounds", type=int, default=3, help="alternating warm rounds of vgjax and scipy (exact J)")
    ap.add_argument("--tol", type=float, default=1e-10, help="refine's rtol and atol")
    ap.add_argument("--scipy-limit", type=float, default=900.0, help="stop scipy after this many seconds")
    ap.add_argument("--baseline-tree", help="another vgjax checkout: its warm solves side by side with this tree's")
    ap.add_argument("--repeats", type=int, default=5, help="warm solves per tree and round (with --baseline-tree)")
    ap.add_argument("--measure", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.measure:
        print(json.dumps(measure_vgjax(args.duration, args.tol, args.repeats)))
        return
    load_start = load_average()
    ex, init = antenna_problem(args.duration)

    def solve(**kw):
        t0 = time.perf_counter()
        out = vgjax.refine(ex.cameras, ex.uv, ex.fs, init, rtol=args.tol, atol=args.tol, **kw)
        out.cost.block_until_ready()
        return time.perf_counter() - t0, out

    cold, fit = solve(noise_px=1.0)
    cost_v = float(fit.cost)
    fun, jac, x0, sparsity = scipy_problem(ex, init)
    t0 = time.perf_counter()
    fun(x0), jac(x0)  # compile the residual and Jacobian functions outside the timing
    jac_compile = time.perf_counter() - t0
    t0 = time.perf_counter()
    jac(x0)
    jac_time = time.perf_counter() - t0
    rounds = []
    for _ in range(args.rounds):
        t_v, _ = solve(noise_px=1.0)
        t_s, sol, trace = run_scipy(fun, x0, cost_v, args.scipy_limit, jac=jac)
        t_ml, _ = solve()
        rounds.append({"vgjax_s": t_v, "scipy_exact_s": t_s, "vgjax_default_s": t_ml, "ratio": t_s / t_v,
                       "scipy_cost": float(sol.cost), "scipy_nfev": int(sol.nfev), "scipy_njev": int(sol.njev),
                       "scipy_iterations": len(trace)})
    trees = []  # per round: this tree's and the baseline's warm medians, fresh processes, interleaved
    for _ in range(args.rounds if args.baseline_tree else 0):
        measure = ["--measure", "--duration", str(args.duration), "--tol", str(args.tol),
                   "--repeats", str(args.repeats)]
        trees.append({side: run_in_tree(__file__, measure, tree)
                      for side, tree in (("this tree", None), ("baseline", args.baseline_tree))})
    t_fd, sol_fd, trace_fd = run_scipy(fun, x0, cost_v, args.scipy_limit, jac_sparsity=sparsity)
    med = {k: float(np.median([r[k] for r in rounds])) for k in ("vgjax_s", "scipy_exact_s", "vgjax_default_s", "ratio")}
    ratios = [r["ratio"] for r in rounds]
    cost_s = rounds[-1]["scipy_cost"]
    rel, rel_fd = (cost_s - cost_v) / cost_v, (float(sol_fd.cost) - cost_v) / cost_v
    reached = abs(rel) <= 1e-6 or cost_s < cost_v
    reached_fd = abs(rel_fd) <= 1e-6 or sol_fd.cost < cost_v
    rows = [[f"vgjax.refine(noise_px=1.0): one solve (Schur LM, rtol = atol = {args.tol:g})", f"{med['vgjax_s']:.2f}",
             f"{cold:.1f}", str(int(fit.n_steps)), f"{cost_v:.10g}", "—", "—"],
            ["vgjax.refine() defaults: two solves (noise estimated), what `vgjax demo` runs",
             f"{med['vgjax_default_s']:.2f}", "—", "—", "—", "—", "—"],
            ["scipy least_squares trf, exact sparse Jacobian (JAX jvp), lsmr", f"{med['scipy_exact_s']:.1f}", "—",
             f"{rounds[-1]['scipy_nfev']} nfev, {rounds[-1]['scipy_njev']} njev", f"{cost_s:.10g}", f"{rel:+.2e}",
             f"**{med['ratio']:.1f}×** ({min(ratios):.1f}–{max(ratios):.1f})"],
            ["scipy least_squares trf, finite differences on jac_sparsity (one run)", f"{t_fd:.1f}", "—",
             f"{sol_fd.nfev} nfev, {sol_fd.njev} njev", f"{float(sol_fd.cost):.10g}", f"{rel_fd:+.2e}",
             f"{t_fd / med['vgjax_s']:.1f}×"]]
    for key, label in (("one_solve_s", "one solve"), ("default_s", "defaults")):
        if trees:
            this, base = [r["this tree"][key] for r in trees], [r["baseline"][key] for r in trees]
            rows.append([f"vgjax {label}, this tree / the code before (fresh processes, medians of {args.repeats})",
                         f"{span(this, lambda v: f'{v:.2f}')} / {span(base, lambda v: f'{v:.2f}')}", "—", "—",
                         "—", "—", span([a / b for a, b in zip(this, base)], lambda v: f"{v:.2f}×")
                         + " per round"])
    notes = (f"Ratio: scipy's time to vgjax's cost over vgjax's warm time, per round; median (min–max) over "
             f"{args.rounds} rounds. scipy reached vgjax's cost to 1e-6 relative: exact Jacobian "
             f"{'yes' if reached else 'NO'} ({rel:+.2e}), finite differences {'yes' if reached_fd else 'NO'} "
             f"({rel_fd:+.2e}); limit {args.scipy_limit:g} s. One exact Jacobian evaluation takes {jac_time:.2f} s "
             f"(compiled beforehand in {jac_compile:.1f} s, outside the timing).\n\n"
             f"Problem: {x0.size} parameters, {sparsity.shape[0]} residuals, {sparsity.nnz} Jacobian non-zeros. "
             f"Load average (1 min) {load_start:.2f} when the run started.")
    name = "joint_speed" if args.tol == 1e-10 else f"joint_speed_tol{args.tol:g}"
    report(name, "Joint fit speed: vgjax vs scipy.optimize.least_squares",
           f"Data: antenna preset, {args.duration:g} s at 150 fps, 0.1 px, seed 0, two-stage start. Command: "
           + baseline_command(f"python benchmarks/joint_speed.py --duration {args.duration:g} --rounds {args.rounds} "
                              f"--tol {args.tol:g} --scipy-limit {args.scipy_limit:g}", args.baseline_tree) + ".",
           ["solver", "warm s (median)", "cold s", "steps / evaluations", "final cost", "cost rel. to vgjax",
            "scipy / vgjax"], rows, notes,
           {"vgjax_warm_s": med["vgjax_s"], "vgjax_cold_s": cold, "vgjax_steps": int(fit.n_steps),
            "vgjax_default_warm_s": med["vgjax_default_s"], "scipy_exact_s": med["scipy_exact_s"],
            "speedup": med["ratio"], "speedup_min": min(ratios), "speedup_max": max(ratios), "rounds": rounds,
            "cost_vgjax": cost_v, "cost_scipy_exact": cost_s, "scipy_exact_reached_cost": bool(reached),
            "scipy_fd_s": t_fd, "cost_scipy_fd": float(sol_fd.cost), "scipy_fd_reached_cost": bool(reached_fd),
            "scipy_fd_trace_s_cost": trace_fd, "jacobian_eval_s": jac_time, "load_average_start": load_start,
            "trees": trees})


if __name__ == "__main__":
    main()
