"""Lucas–Kanade's first pass: its starts for a block of frames, and its give-up rule.

On both real clips of `tests/data/pyidi_beam_video` (the first 128 frames; the 1-D mode,
9 × 9 subsets, track's default `min_correlation` 0.8), the compiled first pass
(`vgjax.tracking.subsets._lk_chunk`, at track's tolerance):

1. **Starts** (the most precise 50 points, as `benchmarks/lk_points.py` selects them): the
   share of observations matched and converged within 1, 2 and 3 Gauss–Newton iterations
   frame by frame, each frame started from `d + v` (the last good displacement and its
   step), and in blocks of 8 frames (track's `frames_per_step` there), every frame started
   from the last good displacement before the block.
2. **Giving up** (`select_points`' default points, without `max_std_px`, and the same with
   its former 1-px edge margin instead of `EDGE_MARGIN_PX`: some of those
   observations are lost): the first pass of 5 iterations with and without the give-up rule
   (`give_up`: a 1-D subset still unmatched after `_STEPS_BEFORE_GIVING_UP` steps stops),
   its warm time (medians of `--repeats` calls, the two in turn, `--rounds` rounds), the
   observations that end good and unmatched with each, and how many of those unmatched
   after the rule's steps match within 20 iterations without it.

    python benchmarks/lk_first_pass.py [--rounds 3] [--repeats 5]
"""

import argparse

import numpy as np
from _common import median_time, report, span
from lk_points import SUBSET, clip_points, clip_video, first_pass_inputs

CLIPS = ("data_showcase.cih", "data_small_cine.cine")
MIN_CORRELATION = 0.8  # track's default for subsets


def _first_pass(arrays, iterations, **kw):
    """``(d, zncc, std, good, start)`` of the 1-D first pass as NumPy arrays."""
    from vgjax.tracking import subsets

    out, _ = subsets._lk_chunk(*arrays, MIN_CORRELATION, subsets.TOL_PX, size=SUBSET, warp="translation",
                               interpolation="bspline", search=0, max_iterations=iterations, one_d=True, **kw)
    return [np.asarray(x) for x in out]


def starts(name: str) -> dict:
    """Share of observations good within 1..3 iterations, frame by frame and in blocks."""
    from vgjax.tracking import subsets

    points = clip_points(name, 50)
    k = subsets.frames_per_step(len(points))
    _, arrays = first_pass_inputs(name, points, k)
    return {f"K={step}": [float(_first_pass(arrays, m, frames_per_step=step)[3].mean()) for m in (1, 2, 3)]
            for step in (1, k)}


def giving_up(name: str, rounds: int, repeats: int, edge_margin_px: int) -> dict:
    """The first pass of 5 iterations with and without the give-up rule on default points,
    selected with ``edge_margin_px`` as `select_points`' edge margin."""
    import jax

    from vgjax import tracking
    from vgjax.tracking import subsets

    points = tracking.select_points(clip_video(name)[0], subset=SUBSET, direction="gradient",
                                    edge_margin_px=edge_margin_px)
    _, arrays = first_pass_inputs(name, points)
    runs = {flag: _first_pass(arrays, 5, give_up=flag) for flag in (False, True)}
    times = {False: [], True: []}
    for _ in range(rounds):
        for flag in times:
            times[flag].append(median_time(lambda: jax.block_until_ready(subsets._lk_chunk(
                *arrays, MIN_CORRELATION, subsets.TOL_PX, size=SUBSET, warp="translation", interpolation="bspline",
                search=0, max_iterations=5, one_d=True, give_up=flag)), repeats))
    after_steps = _first_pass(arrays, subsets._STEPS_BEFORE_GIVING_UP)[1] < MIN_CORRELATION
    long = _first_pass(arrays, 20)[3]
    return {"points": len(points), "observations": int(runs[False][3].size),
            "good": {str(f): int(r[3].sum()) for f, r in runs.items()},
            "unmatched": {str(f): int((r[1] < MIN_CORRELATION).sum()) for f, r in runs.items()},
            "unmatched_after_steps": int(after_steps.sum()), "of_those_good_within_20": int((after_steps & long).sum()),
            "max_diff_good_px": float(np.abs(runs[True][0] - runs[False][0])[runs[True][3] & runs[False][3]].max()),
            "time_s": {str(f): t for f, t in times.items()},
            "ratio_without_over_with": [a / b for a, b in zip(times[False], times[True])]}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    from vgjax.tracking import subsets

    # the defaults, and with the 1-px edge margin before EDGE_MARGIN_PX: its edge subsets lose
    # their match as the content beyond the edge moves in
    margins = {"default": subsets.EDGE_MARGIN_PX, "default, 1-px edge margin": 1}
    rows, data = [], {}
    for name in CLIPS:
        s = starts(name)
        g_all = {label: giving_up(name, args.rounds, args.repeats, m) for label, m in margins.items()}
        data[name] = {"starts": s, "giving_up": g_all}
        pct = " / ".join(f"{100 * x:.1f} %" for x in s["K=1"])
        blocks = next(k for k in s if k != "K=1")
        rows.append([name, "50 (most precise)", f"frame by frame: {pct}; {blocks} blocks: "
                     + " / ".join(f"{100 * x:.1f} %" for x in s[blocks]), "—", "—", "—"])
        for label, g in g_all.items():
            ratio, (without, with_) = span(g["ratio_without_over_with"], "{:.2f}".format), (
                span(g["time_s"][k], "{:.3f}".format) for k in ("False", "True"))
            rows.append([name, f"{g['points']} ({label})", "—",
                         f"{g['good']['False']} / {g['good']['True']} of {g['observations']}",
                         f"{g['unmatched_after_steps']} ({g['of_those_good_within_20']} good within 20)",
                         f"{ratio}× ({without} s / {with_} s; the good ones' largest difference "
                         f"{g['max_diff_good_px']:.1e} px)"])
    report("lk_first_pass", "Lucas–Kanade's first pass: block starts and the give-up rule",
           f"The first 128 frames, 1-D, 9 × 9 subsets, min_correlation {MIN_CORRELATION}; `python "
           f"benchmarks/lk_first_pass.py --rounds {args.rounds} --repeats {args.repeats}`.",
           ["clip", "points", "good within 1 / 2 / 3 iterations", "good without / with the give-up rule",
            f"unmatched after {subsets._STEPS_BEFORE_GIVING_UP} steps", "first pass: time without / with the rule"],
           rows, "Times: warm medians, the two in turn per round, ranges over the rounds (a shared machine). "
           "The give-up rule's effect on a whole track call (its second pass searches for what the first gave up) "
           "is not in this table.", data)


if __name__ == "__main__":
    main()
