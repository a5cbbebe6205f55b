"""Scale test of the joint fit: 4 cameras, 100 targets, 10 modes, 20 000 frames.

A 1 m × 1 m plate with a 10 × 10 grid of targets, filmed at 150 fps (133 s) by four
1280 × 1024 px cameras 2.5 m away; ten lightly damped modes (0.3–4.5 Hz, damping
0.2–1 %) with smooth random shapes of 1–5 mm peak; 0.1 px noise. The fit starts from the
truth perturbed by +0.2 % in frequency, ×1.5 in damping and ×1.05 in the shapes (ERA
on this many channels is not what is being timed). Reported: wall time (cold, including
compilation, and warm), solver steps, result, rms, and the process's peak resident
memory (``resource.getrusage``; target under 6 GB).

    python benchmarks/joint_scale.py [--frames 20000] [--targets 100] [--modes 10] [--cameras 4]
"""

import argparse
import resource
import time

import numpy as np
from _common import report

import vgjax
from vgjax import simulate


def plate(n_targets, n_modes, n_cameras, seed=0):
    rng = np.random.default_rng(seed)
    side = int(round(np.sqrt(n_targets)))
    g = np.linspace(-500.0, 500.0, side)
    X0 = np.stack([*np.meshgrid(g, g, indexing="ij"), np.zeros((side, side))], -1).reshape(-1, 3)[:n_targets]
    frequency = np.geomspace(0.3, 4.5, n_modes)
    damping = np.linspace(0.002, 0.01, n_modes)
    shapes = []
    for r in range(n_modes):
        k = rng.uniform(0.5, 3.0, (3, 2)) * np.pi / 1000.0
        phase = rng.uniform(0, 2 * np.pi, 3)
        s = np.sin(X0[:, :2] @ k.T + phase) * np.array([0.3, 0.3, 1.0])  # mostly out of plane
        shapes.append(rng.uniform(1.0, 5.0) * s / np.abs(s).max())
    K = np.array([[1400.0, 0.0, 640.0], [0.0, 1400.0, 512.0], [0.0, 0.0, 1.0]])
    centres = [(-700.0, -500.0, 2500.0), (700.0, -500.0, 2500.0), (700.0, 500.0, 2500.0), (-700.0, 500.0, 2500.0)]
    cams = [simulate.look_at(K, centres[c], image_size=(1280, 1024)) for c in range(n_cameras)]
    return cams, X0, {"frequency": frequency, "damping": damping, "shapes": np.stack(shapes).astype(complex)}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=20000)
    ap.add_argument("--targets", type=int, default=100)
    ap.add_argument("--modes", type=int, default=10)
    ap.add_argument("--cameras", type=int, default=4)
    args = ap.parse_args()
    fs = 150.0
    cams, X0, modes = plate(args.targets, args.modes, args.cameras)
    ex = simulate.experiment(cams, X0, modes, fs, args.frames / fs, 0.1, seed=1)
    tr = ex.truth
    start = vgjax.Modes(frequency=tr.frequency * 1.002, damping=tr.damping * 1.5, shapes=tr.shapes * 1.05,
                        emac=np.ones(args.modes), mpc=np.ones(args.modes))
    rss_data = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6
    t0 = time.perf_counter()
    fit = vgjax.refine(ex.cameras, ex.uv, fs, start)
    fit.cost.block_until_ready()
    cold = time.perf_counter() - t0
    t0 = time.perf_counter()
    fit = vgjax.refine(ex.cameras, ex.uv, fs, start)
    fit.cost.block_until_ready()
    warm = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6  # kB -> GB on Linux
    f_err = np.max(np.abs(np.asarray(fit.modes.frequency) - tr.frequency) / np.asarray(fit.modes.frequency_std))
    z_err = np.max(np.abs(np.asarray(fit.modes.damping) - tr.damping) / np.asarray(fit.modes.damping_std))
    n_obs = int(np.isfinite(ex.uv[..., 0]).sum())
    rows = [[f"{args.cameras}", f"{args.targets}", f"{args.modes}", f"{args.frames}", f"{2 * n_obs:,}",
             f"{cold:.0f}", f"{warm:.0f}", str(int(fit.n_steps)), str(int(fit.result)), f"{float(fit.rms_px):.4f}",
             f"{peak:.2f}"]]
    notes = (f"Peak memory {peak:.2f} GB (of which {rss_data:.2f} GB before the fit: interpreter, JAX and the "
             f"simulated data); target < 6 GB. Largest |error| / reported std over the modes: frequency "
             f"{f_err:.1f}, damping {z_err:.1f}.")
    report("joint_scale", "Joint fit at scale",
           f"Data: plate, 150 fps, 0.1 px, start from perturbed truth. Command: `python benchmarks/joint_scale.py "
           f"--frames {args.frames} --targets {args.targets} --modes {args.modes} --cameras {args.cameras}`.",
           ["cameras", "targets", "modes", "frames", "residuals", "cold s", "warm s", "steps", "result", "rms px",
            "peak GB"], rows, notes,
           {"cold_s": cold, "warm_s": warm, "n_steps": int(fit.n_steps), "result": int(fit.result),
            "rms_px": float(fit.rms_px), "peak_rss_gb": peak, "max_freq_err_over_std": float(f_err),
            "max_damp_err_over_std": float(z_err)})


if __name__ == "__main__":
    main()
