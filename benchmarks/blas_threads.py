"""vgjax's entry points with the BLAS libraries at one thread (the default) and as they are.

jaxlib's LAPACK kernels (ERA's decompositions, the eigenvalue problems, small inverses) run
inside XLA's programs on the CPU while XLA's own thread pool runs the rest; the BLAS
libraries' thread pools (NumPy's and SciPy's OpenBLAS here) compete with it for the cores.
``vgjax.linalg.few_blas_threads`` keeps them at one thread while an entry point runs;
``VGJAX_BLAS_THREADS=0`` leaves them as they are (what the code before did). Both settings
run in one process, in turn, warm (the median of ``--repeats`` calls each), the ratio per
round and its range over ``--rounds`` rounds:

- ``identify`` on 300 samples × 1000 channels (``benchmarks/era_compiles.py``'s case), with
  the NumPy SVD of its Hankel matrix at NumPy's own thread count (its fastest here) timed
  in the same round: issue 28's goal is the warm ``identify`` within 3× of it;
- ``identify`` on the long record (9000 samples × 54 channels);
- ``two_stage`` and ``refine`` on the antenna (2 cameras × 6 targets, 8 s, 0.1 px);
- ``track`` with Lucas–Kanade on the real Photron clip (500 points, 1-D mode;
  ``benchmarks/lk_points.py``'s case).

    python benchmarks/blas_threads.py [--rounds 3] [--repeats 7]
"""

import argparse
import os
import warnings

import numpy as np
from _common import load_average, median_time, report, span
from era_compiles import FS, LONG_FREQUENCY, LONG_M, LONG_T, hankel_of_identify, signal


def cases():
    """``{name: fn}``: each a warm call of one entry point (its set-up and first call done here)."""
    import jax

    import vgjax
    from vgjax import simulate

    from lk_points import clip_points, vgjax_lk

    y = signal()
    y_long = signal(LONG_T, LONG_M, LONG_FREQUENCY, (0.003, 0.014, 0.006, 0.038, 0.026))
    ex = simulate.antenna(noise_px=0.1, duration=8.0, n_targets=6)
    modes = vgjax.two_stage(ex.cameras, ex.uv, ex.fs)[0]
    points = clip_points("data_showcase.cih", 500)
    out = {
        "identify 300 x 1000": lambda: vgjax.identify(y, FS),
        "identify 9000 x 54": lambda: vgjax.identify(y_long, FS),
        "two_stage (antenna)": lambda: jax.block_until_ready(vgjax.two_stage(ex.cameras, ex.uv, ex.fs)[0].frequency),
        "refine (antenna)": lambda: jax.block_until_ready(
            vgjax.refine(ex.cameras, ex.uv, ex.fs, modes).modes.frequency),
        "track LK (showcase, 500 points)": lambda: vgjax_lk("data_showcase.cih", points),
    }
    for fn in out.values():
        fn()
    return out


def hankel_svd():
    """The NumPy SVD of the short record's Hankel matrix (``era_compiles``' baseline)."""
    H = hankel_of_identify(signal())
    return lambda: np.linalg.svd(H, full_matrices=False), H.shape


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args()
    warnings.simplefilter("ignore")
    import vgjax.linalg

    fns = cases()
    svd, svd_shape = hankel_svd()
    times = {name: {"one": [], "as_is": []} for name in fns}
    svd_times, goal = [], []
    for r in range(args.rounds):
        for name, fn in fns.items():
            order = ("one", "as_is") if r % 2 == 0 else ("as_is", "one")
            for setting in order:
                os.environ["VGJAX_BLAS_THREADS"] = "1" if setting == "one" else "0"
                times[name][setting].append(median_time(fn, args.repeats))
        os.environ.pop("VGJAX_BLAS_THREADS")
        svd_times.append(median_time(svd, args.repeats))
        goal.append(times["identify 300 x 1000"]["one"][-1] / svd_times[-1])
        print(f"round {r + 1}: " + ", ".join(f"{k} {v['as_is'][-1] / v['one'][-1]:.2f}x" for k, v in times.items()),
              flush=True)
    rows = []
    for name, t in times.items():
        ratio = np.array(t["as_is"]) / np.array(t["one"])
        rows.append([name, span(t["one"], "{:.3f}".format), span(t["as_is"], "{:.3f}".format),
                     span(ratio, "{:.2f}".format) + "×"])
    rows.append([f"NumPy SVD of the Hankel matrix {svd_shape[0]} × {svd_shape[1]} (NumPy's threads)",
                 span(svd_times, "{:.3f}".format), "", ""])
    rows.append(["identify 300 x 1000 (one thread) / NumPy SVD", span(goal, "{:.2f}".format) + "×", "",
                 "goal ≤ 3× (issue 28)"])
    threads = vgjax.linalg.DEFAULT_BLAS_THREADS
    report("blas_threads", "vgjax's entry points with the BLAS libraries at one thread and as they are",
           f"`python benchmarks/blas_threads.py --rounds {args.rounds} --repeats {args.repeats}`; warm medians of "
           f"{args.repeats} calls per setting and round, ranges over {args.rounds} rounds, the two settings in turn "
           "in one process.",
           ["entry point", f"BLAS at {threads} thread (default) s", "BLAS as they are (VGJAX_BLAS_THREADS=0) s",
            "as they are / one thread"], rows,
           f"BLAS libraries found by threadpoolctl: {', '.join(blas_libraries())}. Load average (1 min) "
           f"{load_average():.2f} when the run ended.",
           {"rounds": args.rounds, "repeats": args.repeats, "times_s": times, "svd_s": svd_times,
            "svd_shape": list(svd_shape), "identify_over_svd": goal})


def blas_libraries() -> list[str]:
    from threadpoolctl import threadpool_info

    return [" ".join(filter(None, [i["internal_api"], i.get("version")])) + f" ({i['num_threads']} threads)"
            for i in threadpool_info() if i["user_api"] == "blas"]


if __name__ == "__main__":
    main()
