"""Shared timing helpers for the benchmark scripts (method: warm-up call, then the median of repeats)."""

import json
import os
import platform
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
