import os
from pathlib import Path

os.environ.setdefault("MPLBACKEND", "Agg")
# One persistent compilation cache for the suite and every process it starts (notebook kernels,
# CLI subprocesses, xdist workers): a program compiled once is read back from disk after
# jax.clear_caches() below and in the other processes instead of being compiled again.
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(Path(__file__).resolve().parents[1] / "build" / "jax-cache"))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import pytest  # noqa: E402


@pytest.fixture(scope="module", autouse=True)
def _release_compiled_programs():
    """Free each module's compiled programs after it. Every XLA:CPU executable holds a few
    memory maps (about 3.4, measured) until it is freed, and a process may hold at most
    ``vm.max_map_count`` (65530 by default); the clean-clone CI died twice in an XLA compile
    late in the suite though every module passes alone. Compiled functions are shared within
    modules in memory, and across them through the persistent compilation cache."""
    yield
    jax.clear_caches()
