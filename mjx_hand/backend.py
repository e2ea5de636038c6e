"""Which simulator runs forward evaluations: MJX (``"mjx"``) or C MuJoCo threads (``"mujoco"``).

Gradients always need MJX. A forward evaluation (a sweep, random search,
CEM) does not, and on a CPU C MuJoCo's ``mujoco.rollout`` is several times
faster than MJX and compiles nothing (BENCHMARKS.md). ``"auto"`` picks MJX
when JAX sees a GPU and C MuJoCo otherwise.
"""

from __future__ import annotations

import functools

BACKENDS = ("mjx", "mujoco")


@functools.cache
def default_backend() -> str:
    """``"mjx"`` when JAX's default backend is a GPU, else ``"mujoco"``."""
    import jax

    return "mjx" if jax.default_backend() in ("gpu", "cuda", "rocm") else "mujoco"


def resolve_backend(backend: str, hand=None) -> str:
    """``backend``, with ``"auto"`` replaced by :func:`default_backend`, or by ``"mujoco"``
    for a ``hand`` MJX cannot simulate (``Hand.mjx_refusal``).

    Raises:
      ValueError: an unknown name.
    """
    if backend == "auto":
        return "mujoco" if hand is not None and hand.model is None else default_backend()
    if backend not in BACKENDS:
        raise ValueError(f"backend = {backend!r}; expected 'auto' or one of {list(BACKENDS)}")
    return backend
