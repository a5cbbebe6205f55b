"""A pytest plugin: how much of a test run is JAX's tracing, lowering and XLA compilation, and of which programs.

    PYTHONPATH=benchmarks JAX_COMPILATION_CACHE_DIR=$(mktemp -d) pytest -n 0 -p compile_profile tests/test_refine.py
    PYTHONPATH=benchmarks pytest -p compile_profile           # the whole suite, in its workers, from a clean clone

It turns on ``jax_log_compiles`` and sums the seconds JAX logs for each program: "Finished
tracing" (tracing), "Finished jaxpr to MLIR module conversion" (lowering; a
program read back from the persistent compilation cache is traced and lowered again) and
"Finished XLA compilation" (compiling, which a cache hit skips). It prints the stages' totals
and the programs that took longest to compile at the end, and writes them all, per program
and per test, to ``build/compile_profile_<pid>.json`` under the rootdir; with pytest-xdist
each worker writes its own file and the controller prints the workers' sums. Notebook
kernels and CLI subprocesses are not counted.
"""

import collections
import json
import logging
import os
import re

import pytest

_STAGES = {"tracing": re.compile(r"Finished tracing (?:\+ transforming )?(.*) in ([0-9.e-]+) sec"),
           "lowering": re.compile(r"Finished jaxpr to MLIR module conversion (.*) in ([0-9.e-]+) sec"),
           "compiling": re.compile(r"Finished XLA compilation of (.*) in ([0-9.e-]+) sec")}
_by_stage = collections.Counter()  # stage -> seconds
_by_program = collections.defaultdict(lambda: [0, 0.0])  # name -> [programs compiled, seconds compiling]
_by_test = collections.defaultdict(collections.Counter)  # test id -> stage -> seconds
_workers = {}  # with pytest-xdist, in the controller: worker id -> its stage totals and programs
_current = {"test": None}


class _Handler(logging.Handler):
    def emit(self, record):
        message = record.getMessage()
        for stage, pattern in _STAGES.items():
            match = pattern.match(message)
            if match:
                seconds = float(match.group(2))
                _by_stage[stage] += seconds
                _by_test[_current["test"]][stage] += seconds
                if stage == "compiling":
                    entry = _by_program[match.group(1)]
                    entry[0] += 1
                    entry[1] += seconds
                return


def pytest_configure(config):
    import jax

    jax.config.update("jax_log_compiles", True)
    logger = logging.getLogger("jax")
    logger.addHandler(_Handler())
    logger.setLevel(logging.WARNING)
    logger.propagate = False  # the lines are counted, not printed


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    _current["test"] = item.nodeid  # setup, call and teardown
    yield


def pytest_sessionfinish(session):
    if not _by_stage:
        return
    summary = {"by_stage": dict(_by_stage), "by_program": dict(_by_program)}
    if hasattr(session.config, "workeroutput"):  # a pytest-xdist worker: to the controller too
        session.config.workeroutput["compile_profile"] = summary
    out = session.config.rootpath / "build" / f"compile_profile_{os.getpid()}.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps({**summary, "by_test": _by_test}, indent=1) + "\n")


@pytest.hookimpl(optionalhook=True)
def pytest_testnodedown(node, error):
    """pytest-xdist, in the controller: a worker's sums as it stops."""
    if "compile_profile" in getattr(node, "workeroutput", {}):
        _workers[node.gateway.id] = node.workeroutput["compile_profile"]


def pytest_terminal_summary(terminalreporter):
    parts = [{"by_stage": _by_stage, "by_program": _by_program}] if _by_stage else list(_workers.values())
    if not parts:
        return
    stages, programs = collections.Counter(), collections.defaultdict(lambda: [0, 0.0])
    for part in parts:
        stages.update(part["by_stage"])
        for name, (n, s) in part["by_program"].items():
            programs[name][0] += n
            programs[name][1] += s
    count = sum(n for n, _ in programs.values())
    where = "this process" if _by_stage else f"{len(parts)} workers"
    terminalreporter.write_line(
        f"compile_profile ({where}): tracing {stages['tracing']:.1f} s, lowering {stages['lowering']:.1f} s, "
        f"compiling {stages['compiling']:.1f} s ({count} programs); the longest to compile:")
    for name, (n, s) in sorted(programs.items(), key=lambda kv: -kv[1][1])[:15]:
        terminalreporter.write_line(f"  {s:8.1f} s {n:5d}  {name}")
