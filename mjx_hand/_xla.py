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


SMALL_PROGRAM_OPTIONS = {"xla_backend_optimization_level": 1}
"""XLA compiler options for programs that run for milliseconds but compile for seconds.

The C MuJoCo backend's two jitted programs (plans with their tick references, and
the grasp cost) run once per batch: at B=64 on a 2-core CPU, 1-2 ms and under 1 ms,
while XLA's default LLVM optimization took 2.0 s and 0.5-0.6 s to compile them
(most of a cold 64-setting sweep's 3.5 s). At backend optimization level 1 they
compiled in 0.94-1.15 s and about 0.48 s, ran as fast, and gave the same bits on
the default task (three fresh processes each, 2026-12-17; BENCHMARKS.md section 10).
Level 0 compiled the plans in 0.53 s but ran them 10x slower and rounded differently.
"""


def small_program_options() -> dict | None:
    """:data:`SMALL_PROGRAM_OPTIONS` when JAX's default backend is the CPU, else None
    (GPU compilers keep their defaults)."""
    import jax

    return dict(SMALL_PROGRAM_OPTIONS) if jax.default_backend() == "cpu" else None


apply()
