"""The one timing helper of the benchmarks: compile and run measured apart.

``timed`` times one call (blocking on every JAX array it returns), and the
others are built on it: ``best_time`` gives the best of ``repeats`` calls
after ``warmup`` untimed ones; ``first_and_best`` the first call and the best
later one; ``alternating`` times two calls in turns, for ratios on a machine
whose speed drifts; ``compiled`` lowers and compiles a jitted function ahead
of time and says how long each stage took.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import jax
import numpy as np


def timed(fn: Callable[[], Any]) -> tuple[Any, float]:
    """(result, wall time [s]) of one call of ``fn()``, blocking on every JAX array it returns."""
    start = time.perf_counter()
    result = jax.block_until_ready(fn())
    return result, time.perf_counter() - start


def best_time(fn: Callable[[], Any], repeats: int = 5, warmup: int = 1) -> float:
    """Best wall time [s] of ``repeats`` calls of ``fn()``, after ``warmup`` untimed calls."""
    for _ in range(warmup):
        jax.block_until_ready(fn())
    return min(timed(fn)[1] for _ in range(max(1, repeats)))


def first_and_best(fn: Callable[[], Any], repeats: int = 2) -> tuple[float, float]:
    """(first call [s], best of ``repeats`` later calls [s]): for programs too slow to warm up twice."""
    first = timed(fn)[1]
    return first, best_time(fn, repeats, warmup=0) if repeats > 0 else first


def alternating(
    first: Callable[[], Any], second: Callable[[], Any], rounds: int
) -> tuple[np.ndarray, np.ndarray]:
    """Wall times [s] of ``rounds`` rounds of one ``first()`` then one ``second()`` call: a
    machine whose speed drifts slows both alike within a round."""
    times = np.array([[timed(fn)[1] for fn in (first, second)] for _ in range(rounds)])
    return times[:, 0], times[:, 1]


def compiled(fn: Callable, *args, **kwargs) -> tuple[Any, float, float]:
    """(executable, trace + lower [s], compile [s]) of ``jax.jit(fn)`` at these arguments."""
    jitted = fn if hasattr(fn, "lower") else jax.jit(fn)
    lowered, lower_s = timed(lambda: jitted.lower(*args, **kwargs))
    executable, compile_s = timed(lowered.compile)
    return executable, lower_s, compile_s
