import os

os.environ.setdefault("MPLBACKEND", "Agg")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import pytest  # noqa: E402


@pytest.fixture(scope="module", autouse=True)
def _release_compiled_programs():
    """Free each module's compiled programs after it. Every XLA:CPU executable holds a few
    memory maps (about 3.4, measured) until it is freed, and a process may hold at most
    ``vm.max_map_count`` (65530 by default); the clean-clone CI died twice in an XLA compile
    late in the suite though every module passes alone. Compiled functions are shared within
    modules, not across them."""
    yield
    jax.clear_caches()
