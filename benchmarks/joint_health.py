"""The joint fit's reliability figures of issue 12, re-measured on the current code.

Model-matched data throughout (pixels from the antenna preset's modal model and true
cameras): these rows check that the solver returns, says what it cannot resolve and
survives mis-tracks, not its accuracy outside its own model.

* ``refine_batch`` from two-stage starts (the case that hung): the issue's script (one
  10 s recording), then 4 recordings of 20 s with ``batch_size`` 1, 2 and all (vmapped);
  steps, result codes, wall time (compile included), and the largest difference of the
  estimates between batch sizes.
* A 2 s record started from the true modes: the 0.21 Hz mode's damping estimate and its
  standard error against the Cramér–Rao bound at the truth, and the warnings.
* Outliers (30 s, 0.1 px, 1 % of the observations moved 5-50 px): the modes two-stage
  finds with and without its default Hampel pass, and the warnings of ``refine`` without it.

    python benchmarks/joint_health.py
"""

import time
import warnings

import numpy as np
from _common import report

import vgjax
from vgjax import simulate


def caught(fn):
    """``fn()``'s result and the warnings it raised, as ``ClassName: message`` lines."""
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        out = fn()
    return out, [f"{w.category.__name__}: {w.message}" for w in seen]


def main():
    rows, data = [], {}
    t0 = time.perf_counter()
    ex = simulate.antenna(noise_px=0.1, duration=10.0, seed=500)
    init = [vgjax.two_stage(ex.cameras, ex.uv, ex.fs)[0]]
    start = time.perf_counter()
    fb = vgjax.refine_batch(ex.cameras, np.stack([ex.uv]), ex.fs, init)
    wall = time.perf_counter() - start
    rows.append(["issue script: refine_batch, 1 × 10 s, two-stage start", f"steps {int(fb.n_steps[0])}, "
                 f"result {int(fb.result[0])}, f1 = {float(fb.modes.frequency[0, 0]):.6f} Hz", f"{wall:.1f} s"])
    data["issue_script"] = {"n_steps": int(fb.n_steps[0]), "result": int(fb.result[0]), "wall_s": wall}

    exs = [simulate.antenna(noise_px=0.1, duration=20.0, seed=500 + i) for i in range(4)]
    starts = [vgjax.two_stage(e.cameras, e.uv, e.fs)[0] for e in exs]
    uv = np.stack([e.uv for e in exs])
    batches = {}
    for size in (1, 2, None):
        start = time.perf_counter()
        fit, _ = caught(lambda: vgjax.refine_batch(exs[0].cameras, uv, exs[0].fs, starts, batch_size=size))
        wall = time.perf_counter() - start
        batches[str(size)] = fit
        rows.append([f"refine_batch, 4 × 20 s, batch_size={size}", f"steps {np.asarray(fit.n_steps).tolist()}, "
                     f"results {np.asarray(fit.result).tolist()}", f"{wall:.1f} s"])
        data[f"batch_size_{size}"] = {"n_steps": np.asarray(fit.n_steps).tolist(),
                                      "result": np.asarray(fit.result).tolist(), "wall_s": wall}
    diff = max(float(np.max(np.abs(np.asarray(f.modes.damping) - np.asarray(batches["1"].modes.damping))))
               for f in batches.values())
    rows.append(["largest damping difference between batch sizes", f"{diff:.1e}", ""])
    data["largest_damping_difference"] = diff

    short = simulate.antenna(noise_px=0.1, duration=2.0, seed=1)
    fit, said = caught(lambda: vgjax.refine(short.cameras, short.uv, short.fs, short.truth.modes))
    bound = vgjax.crlb(short.cameras, short.truth.X0, short.truth.modes, short.fs, 2.0, 0.1)["damping"][0]
    z, z_std = float(fit.modes.damping[0]), float(fit.modes.damping_std[0])
    rows.append(["2 s record, 0.21 Hz mode (true ζ 0.0003)", f"ζ = {z:.2g} ± {z_std:.3f} (CRLB {bound:.3f}); "
                 f"{sum('ResolutionWarning' in w for w in said)} ResolutionWarnings", ""])
    data["short_record"] = {"damping": z, "damping_std": z_std, "crlb": float(bound), "warnings": said}

    out = simulate.antenna(noise_px=0.1, duration=30.0, seed=3)
    uv, _ = simulate.mistracks(out.uv, 7, fraction=0.01)
    (plain, _), _ = caught(lambda: vgjax.two_stage(out.cameras, uv, out.fs, despike_tracks=False))
    (default, _), said_two = caught(lambda: vgjax.two_stage(out.cameras, uv, out.fs))
    fit, said_joint = caught(lambda: vgjax.refine(out.cameras, uv, out.fs, default, despike_tracks=False))
    listed = lambda m: ", ".join(f"{f:.3f}" for f in np.asarray(m.frequency))  # noqa: E731
    rows.append(["outliers: two_stage(despike_tracks=False)", f"{plain.n_modes} modes: {listed(plain)} Hz", ""])
    rows.append(["outliers: two_stage defaults", f"{default.n_modes} modes: {listed(default)} Hz", ""])
    misfit = [w for w in said_joint if w.startswith("ModelWarning") and "rms residual" in w]
    rows.append(["outliers: refine(despike_tracks=False)", misfit[0].split(": ", 2)[-1] if misfit else "no warning",
                 ""])
    data["outliers"] = {"two_stage_plain_hz": np.asarray(plain.frequency).tolist(),
                        "two_stage_default_hz": np.asarray(default.frequency).tolist(),
                        "two_stage_warnings": said_two, "refine_warnings": said_joint}
    report("joint_health", "Joint fit health: batch refinement, short records, outliers",
           f"Antenna preset, model-matched data. Command: `python benchmarks/joint_health.py`; "
           f"{time.perf_counter() - t0:.0f} s (wall times include compilation).",
           ["case", "result", "wall"], rows, "", data)


if __name__ == "__main__":
    main()
