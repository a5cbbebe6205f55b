"""A pytest plugin: the memory maps and resident memory of each test process, module by module.

    PYTHONPATH=benchmarks pytest -p map_count                                # as the suite runs
    PYTHONPATH=benchmarks VGJAX_TEST_KEEP_COMPILED=1 pytest -p map_count     # never freeing programs
    PYTHONPATH=benchmarks VGJAX_TEST_KEEP_COMPILED=0 pytest -p map_count     # freeing after every module

Every XLA:CPU executable holds memory maps until it is freed, and a process may hold at most
``vm.max_map_count`` of them (65530 by default; past it, the next compile aborts). A test
process frees its compiled programs after a module once it holds half of them or 8 GiB
(``tests/conftest.py``; ``VGJAX_TEST_KEEP_COMPILED`` overrides it, for this measurement).
After every test's call this counts the lines of ``/proc/self/maps`` and reads the resident
set (VmRSS) and its peak (VmHWM); at the end each process (with workers, each worker) writes
the largest per module to ``build/map_count_<pid>.json`` (under the rootdir), and the
process that reports (with workers, the controller, from what each sends back) prints each
process's peak. Linux only.
"""

import json
import os
from pathlib import Path

import pytest

_by_module = {}  # module -> [maps, rss_kib, hwm_kib], the largest after any of its tests
_workers = {}  # with pytest-xdist, in the controller: worker id -> its _by_module


def _sample():
    with open("/proc/self/maps") as f:
        maps = sum(1 for _ in f)
    with open("/proc/self/status") as f:
        status = dict(line.split(":", 1) for line in f if ":" in line)
    return [maps, int(status["VmRSS"].split()[0]), int(status["VmHWM"].split()[0])]


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_call(item):
    yield
    now, module = _sample(), item.nodeid.split("::")[0]  # the test file (doctests: the module's file)
    _by_module[module] = [max(a, b) for a, b in zip(_by_module.get(module, now), now)]


def _limit() -> int:
    try:
        return int(Path("/proc/sys/vm/max_map_count").read_text())
    except OSError:
        return 65530


def pytest_sessionfinish(session):
    if not _by_module:
        return
    if hasattr(session.config, "workeroutput"):  # a pytest-xdist worker: to the controller too
        session.config.workeroutput["map_count"] = _by_module
    out = session.config.rootpath / "build" / f"map_count_{os.getpid()}.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps({"max_map_count": _limit(), "keep_compiled": os.environ.get("VGJAX_TEST_KEEP_COMPILED"),
                               "by_module": _by_module}, indent=1) + "\n")


@pytest.hookimpl(optionalhook=True)
def pytest_testnodedown(node, error):
    """pytest-xdist, in the controller: a worker's samples as it stops."""
    if "map_count" in getattr(node, "workeroutput", {}):
        _workers[node.gateway.id] = node.workeroutput["map_count"]


def pytest_terminal_summary(terminalreporter):
    """Each process's peak: this one's, or with workers each worker's."""
    found = {"this process": _by_module} if _by_module else dict(sorted(_workers.items()))
    for name, by_module in found.items():
        maps = max(v[0] for v in by_module.values())
        hwm = max(v[2] for v in by_module.values()) / 2**20
        terminalreporter.write_line(f"map_count: {name}: at most {maps} memory maps ({maps / _limit():.0%} of "
                                    f"vm.max_map_count), peak resident {hwm:.1f} GiB")
