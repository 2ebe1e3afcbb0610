"""Strict JAX settings for the whole suite: rank promotion is an error, as in equinox's tests."""

import os

import chex
import jax
import pytest

jax.config.update("jax_numpy_rank_promotion", "raise")


@pytest.fixture
def x64():
    """Run a test body with float64 enabled, restoring the previous setting afterwards."""
    previous = jax.config.jax_enable_x64
    jax.config.update("jax_enable_x64", True)
    try:
        yield
    finally:
        jax.config.update("jax_enable_x64", previous)


@pytest.fixture(scope="session", autouse=True)
def shared_compilation_cache(tmp_path_factory):
    """One persistent compilation cache for the session, shared by the xdist workers, the CLI
    subprocesses and the notebook kernels (JAX_COMPILATION_CACHE_DIR): a programme compiled
    once is not compiled again in another process. It lives under this run's temporary root,
    so every run starts empty (a clean clone's CI run measures its compile time in full)."""
    root = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        root = root.parent
    cache = root / "jax-cache"
    cache.mkdir(exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(cache))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    os.environ["JAX_COMPILATION_CACHE_DIR"] = str(cache)
    os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"
    os.environ["JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES"] = "0"
    # The subprocesses and notebook kernels trace with the suite's rank-promotion setting too:
    # a programme traced under another setting has another cache key, so without it nothing a
    # test compiled would be reused in a subprocess (or the other way round).
    os.environ["JAX_NUMPY_RANK_PROMOTION"] = "raise"
    yield


@pytest.fixture(scope="session")
def exact_in_jit():
    """`plan_segments(problem, key=key, solver="exact", tile=8)` inside a user's `jax.jit`,
    traced at most once per worker (`chex.assert_max_traces`): the tests that plan inside jit
    share this one programme (tests/test_core.py, tests/test_reliability.py), and a retrace
    when only the data change fails them."""
    from jaxqpso import plan_segments

    @jax.jit
    @chex.assert_max_traces(n=1)
    def planned(problem, key):
        return plan_segments(problem, key=key, solver="exact", tile=8)

    return planned
