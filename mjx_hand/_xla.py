"""XLA settings MJX needs on CPUs, applied before JAX starts its CPU backend.

With jax/jaxlib 0.10 the first run of a jitted MJX rollout at batch >= 128
deadlocks on a 2-core CPU: no result, no CPU used (the project's GPU notes,
outside this repository; seen with MuJoCo/MJX 3.17 and 4.1). The cause, from
the hung process's thread stacks (gdb, 2026-12-16): MJX's Newton solver factors one matrix per batch element
(``cho_factor`` under ``vmap``: LAPACK ``spotrf`` through jaxlib's FFI). In
0.10 that kernel splits the batch over XLA's intra-op thread pool
(``jax::ParallelBatchMap``) and blocks its calling thread in a
``BlockingCounter`` until the pieces finish. XLA CPU's
concurrency-optimized scheduler (``xla_cpu_enable_concurrency_optimized_scheduler``)
runs independent thunks at the same time, on the same pool: two such
factorizations started at once occupy both threads of a 2-core machine's pool,
each waiting for pieces only a free pool thread could run. With the scheduler
off, thunks run one after another, one pool thread waits and the other works
(the same script then ran at B=128 and 256; under jax 0.9.2 it never hung).
The setting changes the order in which the CPU backend runs independent
thunks (results were not compared against the scheduler on); GPU backends
ignore it.

:func:`apply` adds the flag to ``XLA_FLAGS`` unless the user set it either way.
It takes effect only if no JAX backend has started yet, so ``mjx_hand`` calls
it on import (this module applies it when first imported); if a backend is
already up it warns instead.
"""

from __future__ import annotations

import os
import warnings

FLAG = "--xla_cpu_enable_concurrency_optimized_scheduler"


def apply() -> bool:
    """Turn the CPU concurrency-optimized scheduler off; True if the setting will hold."""
    flags = os.environ.get("XLA_FLAGS", "")
    if FLAG in flags:
        return True  # the user decided
    os.environ["XLA_FLAGS"] = f"{flags} {FLAG}=false".strip()
    if _backend_started():
        warnings.warn(
            f"mjx_hand was imported after JAX started its backends, so {FLAG}=false does not "
            "take effect; with jax >= 0.10 MJX rollouts at batch >= 128 can deadlock on CPUs. "
            f"Import mjx_hand first, or set XLA_FLAGS='{FLAG}=false' before starting Python.",
            RuntimeWarning,
            stacklevel=3,
        )
        return False
    return True


def _backend_started() -> bool:
    try:
        from jax._src import xla_bridge
    except ImportError:  # a JAX without this module: assume not started
        return False
    return bool(getattr(xla_bridge, "_backends", {}))


apply()
