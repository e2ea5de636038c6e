"""A reverse-differentiable MJX step: the constraint solver as a fixed-length loop.

MJX 3.17 runs its constraint solver's main loop (CG/Newton) with
``jax.lax.while_loop`` (``mujoco/mjx/_src/solver.py``, ``solve``), which reverse
mode cannot differentiate; with ``iterations = 1`` there is no loop, but one
iteration is wrong physics and gives exploding gradients (the project's GPU
notes, outside this repository).
MJX offers no switch for this yet (upstream issue google-deepmind/mujoco#2259).

:func:`step` runs ``mjx.step`` while the solver module's ``jax`` global is a
thin proxy whose ``lax.while_loop`` is a scan of exactly
``model.opt.iterations`` steps, in which steps after convergence are no-ops
(the same result as the while loop capped at that many iterations: bitwise
equal in our tests). Nothing else in JAX or MJX changes, and only for the
duration of the Python call, i.e. while ``step`` is being traced: call it
inside the function you jit or differentiate (as :mod:`mjx_hand.rollout`
does), never around an already-compiled one.

tests/test_differentiable.py fails loudly if a new MJX release moves the
internals this relies on (the module global, the single while loop) or makes
the proxy unnecessary.
"""

from __future__ import annotations

import contextlib
import threading

import jax

from mjx_hand.model import mjx

with contextlib.suppress(ImportError):  # checked by the tests; a clear error at use
    from mujoco.mjx._src import solver as _solver_module


def bounded_while_loop(cond_fun, body_fun, init_val, max_iter: int):
    """``lax.while_loop(cond_fun, body_fun, init_val)`` capped at ``max_iter``, as a scan.

    Exactly ``max_iter`` scan steps; once ``cond_fun`` is False the remaining
    steps pass the value through (``lax.cond``), so the result equals the
    while loop's whenever that ends within ``max_iter`` iterations.
    """

    def advance(value):
        value = body_fun(value)
        return value, cond_fun(value)

    def one(carry, _):
        value, going = carry
        return jax.lax.cond(going, advance, lambda v: (v, False), value), None

    (value, _), _ = jax.lax.scan(one, (init_val, cond_fun(init_val)), None, length=max_iter)
    return value


class _Lax:
    def __init__(self, max_iter: int):
        self._max_iter = max_iter

    def while_loop(self, cond_fun, body_fun, init_val):
        return bounded_while_loop(cond_fun, body_fun, init_val, self._max_iter)

    def __getattr__(self, name):
        return getattr(jax.lax, name)


class _Jax:
    def __init__(self, max_iter: int):
        self.lax = _Lax(max_iter)

    def __getattr__(self, name):
        return getattr(jax, name)


_LOCK = threading.RLock()


@contextlib.contextmanager
def _fixed_iteration_solver(max_iter: int):
    if not isinstance(max_iter, int) or max_iter < 1:
        raise ValueError(f"solver iterations must be a positive int, got {max_iter!r}")
    with _LOCK:
        saved = _solver_module.jax
        _solver_module.jax = _Jax(max_iter)
        try:
            yield
        finally:
            _solver_module.jax = saved


def step(model: mjx.Model, data: mjx.Data) -> mjx.Data:
    """``mjx.step`` with a fixed-iteration, reverse-differentiable constraint solver."""
    with _fixed_iteration_solver(int(model.opt.iterations)):
        return mjx.step(model, data)


def forward(model: mjx.Model, data: mjx.Data) -> mjx.Data:
    """``mjx.forward`` with the fixed-iteration, reverse-differentiable constraint solver."""
    with _fixed_iteration_solver(int(model.opt.iterations)):
        return mjx.forward(model, data)
