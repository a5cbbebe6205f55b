"""Speed of the joint fit: vgjax's Schur-complement LM against scipy's sparse TRF.

Both minimise the same residuals (vgjax's jitted residual function, flattened, with the
pixels at unit weight: `refine(..., noise_px=1.0)`, one solve) from the same start (two-stage modes on `simulate.antenna`, 0.1 px, 2 cameras, 18 targets, 5 modes,
9000 frames); scipy gets the exact block sparsity (`jac_sparsity`: a target's residuals
depend on its own 3 + 6n parameters and on the poles and poses) and `x_scale="jac"`.
Reported: warm wall time (median; compile time of vgjax's first call separately), final
cost and their relative difference. scipy stops (callback) once its cost is within 1e-6 of
vgjax's, or at `--scipy-limit` seconds.

    python benchmarks/joint_speed.py [--duration 60] [--repeats 3]
"""

import argparse
import importlib
import time

import jax
import numpy as np
import scipy.optimize
import scipy.sparse
from _common import median_time, report

import vgjax
from vgjax import simulate



def scipy_problem(ex, init):
    """Flat residual function, start and sparsity pattern of vgjax's joint problem."""
    refine_mod = importlib.import_module("vgjax.joint")
    cams, uv, fs, layout, data = refine_mod._prepare(ex.cameras, ex.uv, ex.fs, init, None, False, 0)
    y0 = refine_mod._initial_params(cams, uv, fs, init, layout, data)
    x0, unravel = jax.flatten_util.ravel_pytree(y0)
    res = jax.jit(lambda x: jax.flatten_util.ravel_pytree(refine_mod._residuals(unravel(x), data, layout))[0])
    # ravel_pytree orders dict keys: poles, pose, targets; residuals: obs (P, C, T, 2), prior (C, 6)
    n_poles, n_pose = y0["poles"].size, y0["pose"].size
    P, dp = y0["targets"].shape
    C, T = uv.shape[0], uv.shape[1]
    per_target = C * T * 2
    rows_obs = np.arange(P * per_target)
    p_of_row = rows_obs // per_target
    blocks = [scipy.sparse.csr_matrix(np.ones((P * per_target, n_poles + n_pose), bool)),
              scipy.sparse.csr_matrix((np.ones(P * per_target * dp, bool),
                                       (np.repeat(rows_obs, dp), (p_of_row[:, None] * dp + np.arange(dp)).ravel())),
                                      shape=(P * per_target, P * dp))]
    obs = scipy.sparse.hstack(blocks)
    prior = scipy.sparse.hstack([scipy.sparse.csr_matrix((C * 6, n_poles)), scipy.sparse.eye(C * 6, dtype=bool),
                                 scipy.sparse.csr_matrix((C * 6, P * dp))])
    sparsity = scipy.sparse.vstack([obs, prior]).tocsr()
    return (lambda x: np.asarray(res(x))), np.asarray(x0), sparsity


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--tol", type=float, default=1e-10, help="refine's rtol and atol")
    ap.add_argument("--scipy-limit", type=float, default=900.0, help="stop scipy after this many seconds")
    args = ap.parse_args()
    ex = simulate.antenna(noise_px=0.1, duration=args.duration, seed=0)
    modes, _ = vgjax.two_stage(ex.cameras, ex.uv, ex.fs)
    f = np.asarray(modes.frequency)
    init = modes.select(np.asarray([int(np.argmin(np.abs(f - ft))) for ft in ex.truth.frequency]))

    t0 = time.perf_counter()
    fit = vgjax.refine(ex.cameras, ex.uv, ex.fs, init, noise_px=1.0, rtol=args.tol, atol=args.tol)
    fit.cost.block_until_ready()
    cold = time.perf_counter() - t0
    warm = median_time(lambda: vgjax.refine(ex.cameras, ex.uv, ex.fs, init, noise_px=1.0, rtol=args.tol,
                                            atol=args.tol).cost.block_until_ready(), args.repeats)
    t0 = time.perf_counter()
    vgjax.refine(ex.cameras, ex.uv, ex.fs, init, rtol=args.tol, atol=args.tol).cost.block_until_ready()
    warm_ml = time.perf_counter() - t0
    cost_v = float(fit.cost)

    fun, x0, sparsity = scipy_problem(ex, init)
    fun(x0)  # compile the residual function outside the timing
    trace = []
    t0 = time.perf_counter()

    def stop(intermediate_result):
        """Stop at vgjax's cost (+1e-6 relative) or at the time limit."""
        trace.append((time.perf_counter() - t0, float(intermediate_result.cost)))
        if trace[-1][1] <= cost_v * (1 + 1e-6) or trace[-1][0] > args.scipy_limit:
            raise StopIteration

    sol = scipy.optimize.least_squares(fun, x0, jac_sparsity=sparsity, method="trf", x_scale="jac",
                                       ftol=1e-12, xtol=1e-12, gtol=1e-12, callback=stop)
    t_scipy = time.perf_counter() - t0
    cost_s = float(sol.cost)
    rel = (cost_s - cost_v) / cost_v
    reached = abs(rel) <= 1e-6 or cost_s < cost_v
    rows = [[f"vgjax.refine (Schur LM, rtol = atol = {args.tol:g})", f"{warm:.2f}", f"{cold:.1f}", str(int(fit.n_steps)), f"{cost_v:.10g}", "—"],
            ["scipy least_squares trf + jac_sparsity", f"{t_scipy:.1f}", "—", f"{sol.nfev} nfev, {sol.njev} njev",
             f"{cost_s:.10g}", f"{rel:+.2e}"]]
    speedup = f"{t_scipy / warm:.1f}×" if reached else f"more than {t_scipy / warm:.0f}× (limit hit)"
    notes = (f"Speed-up (scipy time to vgjax's cost / vgjax warm): {speedup}. scipy reached vgjax's cost to "
             f"1e-6 relative: {'yes' if reached else 'NO'} ({rel:+.2e} after {len(trace)} iterations, "
             f"{t_scipy:.0f} s; limit {args.scipy_limit:g} s). With the default noise estimation (a second "
             f"solve weighted by the first one's rms) `refine` takes {warm_ml:.2f} s warm.\n\n"
             f"Problem: {x0.size} parameters, {sparsity.shape[0]} residuals, {sparsity.nnz} Jacobian non-zeros. "
             "scipy time is one run (its residual function is vgjax's, jitted and compiled beforehand); vgjax warm is "
             f"the median of {args.repeats}, cold includes compilation.")
    name = "joint_speed" if args.tol == 1e-10 else f"joint_speed_tol{args.tol:g}"
    report(name, "Joint fit speed: vgjax vs scipy.optimize.least_squares",
           f"Data: antenna preset, {args.duration:g} s at 150 fps, 0.1 px, seed 0, two-stage start. Command: "
           f"`python benchmarks/joint_speed.py --duration {args.duration:g} --repeats {args.repeats} --tol {args.tol:g} "
           f"--scipy-limit {args.scipy_limit:g}`.",
           ["solver", "warm s", "cold s", "steps", "final cost", "cost rel. to vgjax"], rows, notes,
           {"vgjax_warm_s": warm, "vgjax_cold_s": cold, "scipy_s": t_scipy, "cost_vgjax": cost_v, "cost_scipy": cost_s,
            "vgjax_default_warm_s": warm_ml, "scipy_nfev": int(sol.nfev), "scipy_njev": int(sol.njev), "scipy_reached_cost": bool(reached),
            "speedup": t_scipy / warm, "scipy_trace_s_cost": trace})


if __name__ == "__main__":
    main()
