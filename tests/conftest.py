"""Strict JAX settings for the whole suite, and an x64 switch for tests that need it."""

import contextlib
import os

import jax
import pytest
from hypothesis import HealthCheck, settings

jax.config.update("jax_numpy_rank_promotion", "raise")
# No persistent compilation cache in the test process: with jax 0.9.2, serializing the
# tuning step's executable late in a full run crashed the interpreter (twice, in
# compilation_cache.put/get_executable_and_time). Subprocess tests share one among themselves.

settings.register_profile(
    "default",
    max_examples=25,
    deadline=None,
    derandomize=True,
    suppress_health_check=[
        HealthCheck.too_slow,
        HealthCheck.data_too_large,
        HealthCheck.function_scoped_fixture,  # the x64 fixture holds for all examples
    ],
)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))


@contextlib.contextmanager
def x64_enabled(enabled: bool = True):
    previous = jax.config.jax_enable_x64
    jax.config.update("jax_enable_x64", enabled)
    try:
        yield
    finally:
        jax.config.update("jax_enable_x64", previous)


@pytest.fixture
def x64():
    """Run the test with float64 enabled, restoring the setting afterwards."""
    with x64_enabled(True):
        yield


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_programs():
    """Free each module's compiled programs when it ends.

    MJX programs are large; a full run that kept every module's executables
    alive aborted inside XLA's CPU compiler late in the suite (twice, in the
    tuning test's compile), while each module alone passes.
    """
    yield
    import gc
    import sys

    # The modules (mjx_hand.rollout and mjx_hand.tune are also the functions' names).
    rollout = sys.modules.get("mjx_hand.rollout")
    if rollout is not None:
        rollout._compiled.cache_clear()
    ik = sys.modules.get("mjx_hand.ik")
    for cached in (getattr(ik, name) for name in dir(ik)) if ik is not None else ():
        if hasattr(cached, "cache_clear"):
            cached.cache_clear()
    tune = sys.modules.get("mjx_hand.tune")
    if tune is not None:
        tune._FUNCTIONS.clear()
    jax.clear_caches()
    gc.collect()
