"""Shared timing helpers for the benchmark scripts (method: warm-up call, then the median of repeats)."""

import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).parent / "results"


def run_times(fn, repeats: int, warmup: int = 1) -> list[float]:
    """Wall times (s) of ``repeats`` calls of ``fn()`` after ``warmup`` calls."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return times


def median_time(fn, repeats: int, warmup: int = 1) -> float:
    """Median wall time (s) of ``fn()`` over ``repeats`` calls after ``warmup`` calls."""
    return float(np.median(run_times(fn, repeats, warmup)))


#: JAX's monitoring events of the Python side of a first call: tracing to a jaxpr, and lowering
#: it to an MLIR module (before XLA compiles it).
TRACING_EVENTS = ("/jax/core/compile/jaxpr_trace_duration", "/jax/core/compile/jaxpr_to_mlir_module_duration")


def counting_compilations() -> dict:
    """Count XLA compilations (``"n"``, and their ``"seconds"``) from now on, by JAX's
    monitoring events; ``"tracing"`` collects the ``(start, end)`` intervals of tracing and
    lowering (:func:`covered_seconds` sums them)."""
    from jax._src import monitoring

    count = {"n": 0, "seconds": 0.0, "tracing": []}

    def listener(event, duration, **_):
        if event == "/jax/core/compile/backend_compile_duration":
            count["n"] += 1
            count["seconds"] += duration
        elif event in TRACING_EVENTS:  # the event comes as it ends
            end = time.perf_counter()
            count["tracing"].append((end - duration, end))

    monitoring.register_event_duration_secs_listener(listener)
    return count


def covered_seconds(intervals) -> float:
    """Seconds covered by the ``(start, end)`` intervals: a jitted function traced inside
    another's trace reports its own event within the outer one, counted once here."""
    total, reach = 0.0, -np.inf
    for start, end in sorted(intervals):
        total += max(0.0, end - max(start, reach))
        reach = max(reach, end)
    return total


def load_average() -> float:
    """The 1-minute load average (0 where the OS gives none): above the core count, the
    machine was shared while it ran."""
    try:
        return float(os.getloadavg()[0])
    except (AttributeError, OSError):
        return 0.0


def machine() -> str:
    import jax

    return f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, jax {jax.__version__} on {jax.devices()[0].platform}"


def report(name: str, title: str, intro: str, columns: list[str], rows: list[list[str]], notes: str,
           data: dict) -> None:
    """Print a Markdown table and save it with the raw numbers to ``results/<name>.md`` and ``.json``."""
    load = load_average()
    lines = [f"# {title}", "", f"Machine: {machine()}; load average (1 min) {load:.2f} when the run ended (above "
             f"{os.cpu_count()}, the machine was shared). {intro}", "",
             "| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    markdown = "\n".join(lines + ["", notes]) + "\n"
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / f"{name}.md").write_text(markdown)
    (RESULTS / f"{name}.json").write_text(json.dumps({"machine": machine(), "load_average_end": load, **data},
                                                     indent=2) + "\n")
    print(markdown)


# -- records made by other means than the estimators' models, shared by the benchmarks ----------
def ar1_noise(rng, shape, coefficient: float, innovation_std: float):
    """``shape`` AR(1) noise along axis 0: ``e[k] = coefficient e[k-1] + w[k]``, ``w ~ N(0, innovation_std^2)``."""
    w = innovation_std * rng.standard_normal(shape)
    e = np.zeros(shape)
    for k in range(1, shape[0]):
        e[k] = coefficient * e[k - 1] + w[k]
    return e


def ar2_coordinates(f, zeta, fs: float, n: int, rng):
    """``(n, len(f))`` unit-RMS modal coordinates under white-noise forcing: per mode the AR(2)
    recursion whose poles are the continuous poles at ``fs`` (a stationary start: 2000 samples dropped)."""
    from vgjax.joint.motion import poles

    lam = np.exp(np.asarray(poles(f, zeta)) / fs)
    q = np.zeros((n + 2000, len(f)))
    e = rng.standard_normal(q.shape)
    for k in range(2, len(q)):
        q[k] = 2 * lam.real * q[k - 1] - np.abs(lam) ** 2 * q[k - 2] + e[k]
    q = q[2000:]
    return q / q.std(axis=0)


def nonlinear_decay(f, z0, amp, kappa: float, fs: float, n: int, sub: int = 20):
    """``(n, len(f))`` modal coordinates with damping ``z0 (1 + kappa (a / a0)^2)`` (``a`` the
    amplitude, ``a0 = amp`` the initial one), integrated by RK4 at ``sub x fs``."""
    w = 2 * np.pi * np.asarray(f)
    x = np.stack([np.asarray(amp, float), np.zeros(len(f))], axis=1)  # (n, 2): q, q'
    a0 = np.asarray(amp, float)

    def rhs(x):
        zz = z0 * (1 + kappa * (x[:, 0] ** 2 + (x[:, 1] / w) ** 2) / a0**2)
        return np.stack([x[:, 1], -2 * zz * w * x[:, 1] - w**2 * x[:, 0]], axis=1)

    h = 1.0 / (fs * sub)
    out = np.empty((n, len(f)))
    for k in range(n):
        out[k] = x[:, 0]
        for _ in range(sub):
            k1 = rhs(x)
            k2 = rhs(x + 0.5 * h * k1)
            k3 = rhs(x + 0.5 * h * k2)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + rhs(x + h * k3))
    return out


def span(values, fmt) -> str:
    """``min–max`` of ``values``, each formatted by ``fmt``."""
    return f"{fmt(min(values))}–{fmt(max(values))}"


def run_in_tree(script: str, args: list[str], tree: str | None, env: dict | None = None) -> dict:
    """Run ``script args`` in a fresh process, with another vgjax checkout ``tree`` first on
    the path (``None``: this one) and the variables ``env`` set; return the JSON object its
    last output line holds, less its ``"vgjax"`` entry (the package folder it imported,
    checked against ``tree``)."""
    env = dict(os.environ) | (env or {})
    if tree:
        env["PYTHONPATH"] = os.path.abspath(tree) + os.pathsep + env.get("PYTHONPATH", "")
    proc = subprocess.run([sys.executable, script, *args], capture_output=True, text=True, check=True, env=env)
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    imported = out.pop("vgjax")
    if tree and not os.path.samefile(imported, os.path.join(tree, "vgjax")):
        raise SystemExit(f"--baseline-tree {tree}: its vgjax was not the one imported")
    return out


def baseline_command(command: str, tree: str | None) -> str:
    """``command`` in backticks, with ``--baseline-tree DIR`` named by its commit (not by
    where it lies on this machine) when there is one."""
    if not tree:
        return f"`{command}`"
    commit = subprocess.run(["git", "-C", tree, "rev-parse", "--short", "HEAD"], capture_output=True,
                            text=True).stdout.strip() or "unknown"
    return f"`{command} --baseline-tree DIR` (DIR: a checkout of {commit})"
