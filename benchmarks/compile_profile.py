"""A pytest plugin: how much of a test run is XLA compilation, and of which programs.

    PYTHONPATH=benchmarks JAX_COMPILATION_CACHE_DIR=$(mktemp -d) pytest -n 0 -p compile_profile tests/test_refine.py

(an empty compilation cache, one process: with workers each writes its own file). It turns on
``jax_log_compiles``, sums the seconds of every "Finished XLA compilation of NAME" per program
name and per test, prints the largest at the end and writes them all to
``build/compile_profile_<pid>.json``. Notebook kernels and CLI subprocesses are not counted.
"""

import collections
import json
import logging
import os
import re
from pathlib import Path

import pytest

_PATTERN = re.compile(r"Finished XLA compilation of (.*) in ([0-9.e-]+) sec")
_by_program = collections.defaultdict(lambda: [0, 0.0])  # name -> [programs, seconds]
_by_test = collections.Counter()  # test id -> seconds
_current = {"test": None}


class _Handler(logging.Handler):
    def emit(self, record):
        match = _PATTERN.match(record.getMessage())
        if match:
            entry = _by_program[match.group(1)]
            entry[0] += 1
            entry[1] += float(match.group(2))
            _by_test[_current["test"]] += float(match.group(2))


def pytest_configure(config):
    import jax

    jax.config.update("jax_log_compiles", True)
    logger = logging.getLogger("jax")
    logger.addHandler(_Handler())
    logger.setLevel(logging.WARNING)
    logger.propagate = False  # the compile lines are counted, not printed


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_call(item):
    _current["test"] = item.nodeid
    yield


def pytest_terminal_summary(terminalreporter):
    total = sum(s for _, s in _by_program.values())
    count = sum(n for n, _ in _by_program.values())
    terminalreporter.write_line(f"compile_profile: {total:.1f} s compiling {count} programs; the largest:")
    for name, (n, s) in sorted(_by_program.items(), key=lambda kv: -kv[1][1])[:15]:
        terminalreporter.write_line(f"  {s:8.1f} s {n:5d}  {name}")
    out = Path("build") / f"compile_profile_{os.getpid()}.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps({"total_seconds": total, "programs": count, "by_program": _by_program,
                               "by_test": _by_test}, indent=1) + "\n")
