import os

os.environ.setdefault("MPLBACKEND", "Agg")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import pytest  # noqa: E402


@pytest.fixture(scope="module", autouse=True)
def _release_compiled_programs():
    """Free each module's compiled programs after it. The whole suite in one process holds
    hundreds of XLA executables; the clean-clone CI died twice in an XLA compile late in the
    suite (in test_subsets) though every module passes alone, and shared compiled functions
    live within modules, not across them."""
    yield
    jax.clear_caches()
