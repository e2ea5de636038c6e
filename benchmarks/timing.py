"""The one timing helper of the benchmarks: compile and run measured apart.

``best_time`` times a call (blocking on every JAX array it returns) after
``warmup`` untimed calls and gives the best of ``repeats``; ``alternating``
times two calls in turns, for ratios on a machine whose speed drifts; ``compiled``
lowers and compiles a jitted function ahead of time and says how long each
stage took.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import jax
import numpy as np


def best_time(fn: Callable[[], Any], repeats: int = 5, warmup: int = 1) -> float:
    """Best wall time [s] of ``repeats`` calls of ``fn()``, after ``warmup`` untimed calls."""
    for _ in range(warmup):
        jax.block_until_ready(fn())
    best = float("inf")
    for _ in range(max(1, repeats)):
        start = time.perf_counter()
        jax.block_until_ready(fn())
        best = min(best, time.perf_counter() - start)
    return best


def first_and_best(fn: Callable[[], Any], repeats: int = 2) -> tuple[float, float]:
    """(first call [s], best of ``repeats`` later calls [s]): for programs too slow to warm up twice."""
    start = time.perf_counter()
    jax.block_until_ready(fn())
    first = time.perf_counter() - start
    return first, best_time(fn, repeats, warmup=0) if repeats > 0 else first


def alternating(
    first: Callable[[], Any], second: Callable[[], Any], rounds: int
) -> tuple[np.ndarray, np.ndarray]:
    """Wall times [s] of ``rounds`` rounds of one ``first()`` then one ``second()`` call: a
    machine whose speed drifts slows both alike within a round."""
    times = np.zeros((2, rounds))
    for r in range(rounds):
        for k, fn in enumerate((first, second)):
            start = time.perf_counter()
            jax.block_until_ready(fn())
            times[k, r] = time.perf_counter() - start
    return times[0], times[1]


def compiled(fn: Callable, *args, **kwargs) -> tuple[Any, float, float]:
    """(executable, trace + lower [s], compile [s]) of ``jax.jit(fn)`` at these arguments."""
    jitted = fn if hasattr(fn, "lower") else jax.jit(fn)
    start = time.perf_counter()
    lowered = jitted.lower(*args, **kwargs)
    lower_s = time.perf_counter() - start
    start = time.perf_counter()
    executable = lowered.compile()
    return executable, lower_s, time.perf_counter() - start
