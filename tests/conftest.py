import json
import os
import subprocess
import sys
from importlib import metadata
from pathlib import Path

os.environ.setdefault("MPLBACKEND", "Agg")
_BUILD = Path(__file__).resolve().parents[1] / "build"

#: XLA flags the suite compiles with: the same results to rounding, and a first refine
#: compiles in 4.0-4.2 s instead of 10.9-14.2 s with XLA's defaults
#: (``benchmarks/results/refine_compiles.md``); with the defaults the suite is about 40 %
#: compilation (README, Set-up):
#:
#: - XLA:CPU's older elemental kernel emitters instead of its MLIR fusion emitters: they
#:   compile faster and, for the joint fit, run about as fast (0.98-1.11x warm);
#: - no LLVM optimisation in XLA:CPU's code generation: compiling halves again, and the
#:   compiled code runs slower (a warm refine 0.508-1.062 s against 0.241-0.269 s with the
#:   first flag alone). From an empty cache the suite is faster with it (538 s against 673-692 s in
#:   a working tree), from a full one slower (the inner loop 180 s against 148 s; README, Set-up).
#:
#: Users get XLA's defaults: the library sets no flag.
FAST_COMPILE_FLAGS = {"xla_cpu_use_fusion_emitters": "--xla_cpu_use_fusion_emitters=false",
                      "xla_backend_optimization_level": "--xla_backend_optimization_level=0"}


def _with_fast_compile(flags: str) -> str:
    """``flags`` plus each of :data:`FAST_COMPILE_FLAGS` it does not set, where this jaxlib
    knows them (an unknown flag would abort every process, and XLA plans to retire the older
    emitters); unchanged in an xdist worker: the controller probed once, and its workers,
    notebook kernels and CLI subprocesses inherit what it chose. The probe's answer is kept
    in ``build/`` per interpreter, jaxlib version and flags (the probe starts a process that
    imports JAX: seconds before any test runs)."""
    if os.environ.get("PYTEST_XDIST_WORKER"):
        return flags
    added = [flag for name, flag in FAST_COMPILE_FLAGS.items() if name not in flags]
    if not added:
        return flags
    candidate = " ".join([flags, *added]).strip()
    answers = _BUILD / "xla-flags-probe.json"
    key = f"{sys.executable} jaxlib {metadata.version('jaxlib')} {candidate}"
    try:
        known = json.loads(answers.read_text())
    except (OSError, ValueError):
        known = {}
    if not isinstance(known, dict) or not isinstance(known.get(key), bool):
        try:
            probe = subprocess.run([sys.executable, "-c", "import jax; jax.jit(lambda x: x + 1)(1.0)"],
                                   env={**os.environ, "XLA_FLAGS": candidate}, capture_output=True, timeout=300)
        except subprocess.TimeoutExpired:
            return flags
        known = {**(known if isinstance(known, dict) else {}), key: probe.returncode == 0}
        try:
            answers.parent.mkdir(parents=True, exist_ok=True)
            answers.write_text(json.dumps(known, indent=1))
        except OSError:
            pass
    return candidate if known[key] else flags


os.environ["XLA_FLAGS"] = _with_fast_compile(os.environ.get("XLA_FLAGS", ""))

# One persistent compilation cache for the suite and every process it starts (notebook kernels,
# CLI subprocesses, xdist workers): a program compiled once is read back from disk after
# jax.clear_caches() below and in the other processes instead of being compiled again.
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(_BUILD / "jax-cache"))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
# the same in this process where a plugin imported jax before this file set the variables
# (``pytest -n0``: jax reads them once, when it is imported)
for _variable, _type in (("JAX_COMPILATION_CACHE_DIR", str), ("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", float),
                         ("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", int)):
    jax.config.update(_variable.lower(), _type(os.environ[_variable]))

import pytest  # noqa: E402


#: A test process frees its compiled programs after a module once it holds this share of
#: ``vm.max_map_count``'s memory maps, or this resident memory.
RELEASE_AT_MAP_SHARE, RELEASE_AT_RESIDENT_GIB = 0.5, 8.0


def _maps_and_resident_gib():
    """``(memory maps / vm.max_map_count, resident GiB)`` of this process, or None where
    ``/proc`` does not tell (off Linux)."""
    try:
        with open("/proc/self/maps") as f:
            maps = sum(1 for _ in f)
        limit = max(int(Path("/proc/sys/vm/max_map_count").read_text()), 1)
        with open("/proc/self/status") as f:
            resident_kib = next(int(line.split()[1]) for line in f if line.startswith("VmRSS:"))
    except (OSError, ValueError, StopIteration):
        return None
    return maps / limit, resident_kib / 2**20


@pytest.fixture(scope="module", autouse=True)
def _release_compiled_programs():
    """Free the compiled programs after a module once the process holds half of
    ``vm.max_map_count`` in memory maps or 8 GiB resident (after every module where ``/proc``
    does not tell). Every XLA:CPU executable holds a few memory maps (about 3.4, measured) until it
    is freed, and a process may hold at most ``vm.max_map_count`` (65530 by default); the
    clean-clone CI died twice in an XLA compile late in the suite though every module passes
    alone. Measured (``benchmarks/map_count.py``): never freeing, a worker held 47 793 maps
    (73 % of the limit) at the end of the suite, growing with every module, and peaked at
    6.0 GiB resident; freeing after every module, at most 18 568 (28 %) and 3.4 GiB, but each
    module traced, lowered and compiled again programs the modules before it had (the
    persistent cache did not spare it all: the workers' tracing, lowering and compiling took
    111, 116 and 291 s over 5631 programs, against 90, 112 and 254 s over 4950 freeing at half;
    ``benchmarks/compile_profile.py``, one run each); freeing at half, at most 38 361 (59 %) and 5.3 GiB, and a
    clean clone's suite took 882 s of CPU, against 942 s never freeing and 1101 s freeing
    after every module (1064 s with a compile-logging plugin; ``benchmarks/results/suite_times.md``).
    ``VGJAX_TEST_KEEP_COMPILED=1`` never frees (for the measurement), ``=0`` frees after every
    module."""
    yield
    keep = os.environ.get("VGJAX_TEST_KEEP_COMPILED")
    if keep == "1":
        return
    held = _maps_and_resident_gib()
    if keep == "0" or held is None or held[0] >= RELEASE_AT_MAP_SHARE or held[1] >= RELEASE_AT_RESIDENT_GIB:
        jax.clear_caches()
