"""The ``vgjax`` command."""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

from vgjax.errors import InputError


class _Progress:
    def __init__(self, total: int):
        self.total, self.i, self.t0 = total, 0, time.perf_counter()

    def step(self, what: str):
        self.i += 1
        print(f"[{self.i}/{self.total}] {what} ...", end="", flush=True)
        self.ts = time.perf_counter()

    def done(self, extra: str = ""):
        print(f" done in {time.perf_counter() - self.ts:.1f} s{extra}", flush=True)


def _write_atomic(path: Path, text: str):
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.replace(tmp, path)


def _demo(args) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import numpy as np

    import vgjax
    from vgjax import plot, simulate

    if args.noise < 0 or args.duration <= 0:
        raise InputError("--noise must be >= 0 px and --duration > 0 s")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {str(out)!r} exists and is not a directory")
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    prog = _Progress(4)
    prog.step(f"simulating the antenna test ({args.duration:g} s at 150 fps, {args.noise:g} px noise)")
    ex = simulate.antenna(noise_px=args.noise, duration=args.duration, seed=args.seed)
    prog.done(f": uv {ex.uv.shape}")
    prog.step("two-stage identification (triangulate, stabilization diagram, ERA)")
    X = np.asarray(vgjax.triangulate(ex.cameras, ex.uv, refine_steps=2))
    Y = X - X.mean(axis=0)
    modes, diagram = vgjax.identify(Y, ex.fs, return_diagram=True)
    prog.done(f": {modes.n_modes} modes")
    truth = ex.truth
    paper = simulate.PAPER_TABLE1
    match = [int(np.argmin(np.abs(np.asarray(modes.frequency) - f))) if modes.n_modes else -1
             for f in truth.frequency]
    print()
    print(f"{'mode':>4} | {'paper f':>8} {'true f':>8} {'ERA f':>9} {'err %':>7} | "
          f"{'paper ζ%':>8} {'true ζ%':>8} {'ERA ζ%':>8} {'err %':>7}")
    rows = []
    for i, j in enumerate(match):
        f_id = float(modes.frequency[j]) if j >= 0 else float("nan")
        z_id = float(modes.damping[j]) if j >= 0 else float("nan")
        ef = 100 * (f_id / truth.frequency[i] - 1)
        ez = 100 * (z_id / truth.damping[i] - 1)
        print(f"{i + 1:>4} | {paper['frequency'][i]:>8.2f} {truth.frequency[i]:>8.4f} {f_id:>9.5f} {ef:>7.3f} | "
              f"{100 * paper['damping'][i]:>8.2f} {100 * truth.damping[i]:>8.3f} {100 * z_id:>8.4f} {ez:>7.1f}")
        rows.append({"mode": i + 1, "paper_frequency_hz": paper["frequency"][i], "true_frequency_hz": truth.frequency[i],
                     "two_stage_frequency_hz": f_id, "paper_damping_ratio": paper["damping"][i],
                     "true_damping_ratio": truth.damping[i], "two_stage_damping_ratio": z_id})
    print()
    prog.step("writing results.json and plots")
    point = 3  # the paper's point 4
    plot.displacement(truth.time, Y, point, truth=truth.displacement, path=out / "displacement_point4.png",
                      title="Target 4 displacement (two-stage triangulation)")
    plot.stabilization_diagram(diagram, modes=modes, y=Y, fmax=3.0, path=out / "stabilization.png")
    plot.mode_shapes(truth.X0, modes, path=out / "mode_shapes.png")
    doc = {"software": f"vgjax {vgjax.__version__}", "experiment": {"preset": "antenna", "noise_px": args.noise,
                                                                       "duration_s": args.duration, "fs_hz": ex.fs,
                                                                       "seed": args.seed},
           "table": rows, "two_stage": modes.to_dict()}
    _write_atomic(out / "results.json", json.dumps(doc, indent=2, default=float) + "\n")
    prog.done()
    prog.step("done")
    prog.done(f"; total {time.perf_counter() - t_start:.1f} s; files in {out}")
    return 0


def main(argv=None) -> int:
    """Entry point of the ``vgjax`` console script."""
    parser = argparse.ArgumentParser(prog="vgjax", description="Videogrammetric modal identification in JAX.")
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="simulate the seed paper's antenna test and identify its modes")
    demo.add_argument("--out", default="vgjax-demo", help="output folder (default: vgjax-demo)")
    demo.add_argument("--noise", type=float, default=0.1, help="pixel noise, px (default 0.1)")
    demo.add_argument("--duration", type=float, default=60.0, help="record length, s (default 60)")
    demo.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    try:
        return _demo(args)
    except InputError as exc:
        if args.debug:
            raise
        print(f"vgjax: error: {exc}", file=sys.stderr)
        return 2
    except Exception as exc:  # internal error: one line unless --debug
        if args.debug:
            raise
        print(f"vgjax: internal error: {type(exc).__name__}: {exc} (rerun with --debug for the traceback)",
              file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
