"""NumPy arrays into JAX on the CPU: `jnp.asarray`, `jax.device_put` and vgjax.host_transfer.

The arrays vgjax hands to its compiled programs: a chunk of the tracker's interpolation
coefficients (128 frames of a 357 × 357 px region, float32: the 1024 × 1024 case of
`lk_points`), the 10⁶ two-view points of `triangulation` and the joint fit's pixel record
(`uv (C, T, P, 2)`) of the antenna (2 × 9000 × 18) and of the scale case (4 × 20 000 × 100).
Each is put on the device warm by `jnp.asarray`, by `jax.device_put` of the (16-byte
aligned) NumPy array, by `vgjax.host_transfer.to_device` (one aligned NumPy copy, then an
aliasing put) and by `jax.device_put` of an array from `aligned_empty` (no copy at all:
what the tracker now does with the coefficients it makes), beside a plain `ndarray.copy`;
each the median of `--repeats` calls, ranges over `--rounds` rounds, in turn in one process.

    python benchmarks/host_transfer.py [--rounds 3] [--repeats 7]
"""

import argparse

import numpy as np
from _common import median_time, report, span

CASES = {
    "LK coefficients, 128 × 357 × 357 float32": ((128, 357, 357), np.float32),
    "triangulation, 2 × 10⁶ × 2 float64": ((2, 1_000_000, 2), np.float64),
    "antenna uv, 2 × 9000 × 18 × 2 float64": ((2, 9000, 18, 2), np.float64),
    "scale-case uv, 4 × 20 000 × 100 × 2 float64": ((4, 20000, 100, 2), np.float64),
}
WAYS = ("jnp.asarray", "jax.device_put", "to_device", "aligned device_put", "ndarray.copy")


def main():
    import jax
    import jax.numpy as jnp

    from vgjax.host_transfer import aligned_empty, to_device

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    runs = {}
    for name, (shape, dtype) in CASES.items():
        x = rng.random(shape).astype(dtype)
        aligned = aligned_empty(shape, dtype)
        aligned[...] = x
        ways = {"jnp.asarray": lambda: jnp.asarray(x), "jax.device_put": lambda: jax.device_put(x),
                "to_device": lambda: to_device(x), "aligned device_put": lambda: jax.device_put(aligned),
                "ndarray.copy": x.copy}
        times = {w: [] for w in WAYS}
        for r in range(args.rounds):
            for w in (WAYS if r % 2 == 0 else WAYS[::-1]):
                times[w].append(median_time(lambda: jax.block_until_ready(ways[w]()), args.repeats))
        same = all(np.array_equal(np.asarray(ways[w]()), x) for w in WAYS[:4])
        runs[name] = {"megabytes": x.nbytes / 1e6, "offset_mod_64": int(x.ctypes.data % 64), "equal": same,
                      "times_s": times}
    rows = [[name, f"{r['megabytes']:.0f}", *(span(r["times_s"][w], lambda v: f"{1e3 * v:.2f}") for w in WAYS),
             span([a / b for a, b in zip(r["times_s"]["jnp.asarray"], r["times_s"]["to_device"])],
                  lambda v: f"{v:.1f}×"), "yes" if r["equal"] else "NO"]
            for name, r in runs.items()]
    report("host_transfer", "NumPy arrays into JAX on the CPU",
           f"`python benchmarks/host_transfer.py --rounds {args.rounds} --repeats {args.repeats}`; warm medians of "
           f"{args.repeats} calls per way and round, ranges over {args.rounds} rounds, in turn in one process; "
           f"jax {jax.__version__} on {jax.default_backend()}.",
           ["array", "MB", *(f"{w} ms" for w in WAYS), "jnp.asarray / to_device", "same values"], rows,
           "The NumPy arrays are NumPy's own allocations (16-byte aligned); `aligned device_put` is an array from "
           "`vgjax.host_transfer.aligned_empty`, which the CPU client aliases (64-byte aligned). `to_device` copies "
           "once with NumPy into such an array, so the caller's array can change afterwards without reaching "
           "the JAX array.",
           {"rounds": args.rounds, "repeats": args.repeats, "runs": runs})


if __name__ == "__main__":
    main()
