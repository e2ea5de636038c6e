"""Eager input validation: structure errors always, value errors when concrete.

Errors come in three tiers (see the README): shapes and dtypes are checked
here and raise ``ValueError`` even under ``jax.jit`` (they are static); values
are checked here only when the inputs are concrete, i.e. outside any JAX
transformation (except for :func:`lspb_jax.plan_numpy`, which flags them); under
a transformation values are reported through the ``feasible`` mask of a plan instead, and :func:`lspb_jax.plan_checked` gives
``checkify`` errors for traced code.
"""

from __future__ import annotations

import numbers
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np


def is_concrete(*values) -> bool:
    """True when no value is a JAX tracer (we are not inside jit/vmap/grad)."""
    return not any(isinstance(v, jax.core.Tracer) for v in jax.tree_util.tree_leaves(values))


def float_dtype(*values):
    """The floating dtype the computation runs in (float32 unless x64 is on)."""
    arrays = [np.asarray(v) if isinstance(v, list | tuple) else v for v in values]
    return jnp.result_type(*arrays, 0.0)


def floats(value, name: str):
    """``value`` if it holds floating-point numbers (lists and tuples as NumPy arrays);
    a ValueError naming ``name`` for integer, boolean or complex arrays and for anything
    that is not numbers.

    Python scalars and lists are accepted (``accels=2`` means 2.0; ``True`` is 1.0, as
    Python counts it; a ragged list gets NumPy's own error); a typed
    integer array is almost always a mistake (degrees truncated to ints, an
    index array passed by accident), so it is refused.
    """
    kind = getattr(getattr(value, "dtype", None), "kind", None)
    if kind is not None and kind not in "f":
        raise ValueError(
            f"{name} has dtype {value.dtype}; pass floating-point values "
            f"(for example {name}.astype(float))"
        )
    if kind is None and (
        isinstance(value, str | bytes)
        or not isinstance(value, numbers.Real | Sequence | np.ndarray)
    ):
        raise ValueError(f"{name} must be an array of floats, got {type(value).__name__}")
    if kind is None and isinstance(value, Sequence):  # its elements must be numbers too
        value = np.asarray(value)
        if value.dtype.kind not in "fiu":
            raise ValueError(f"{name} must be an array of floats, got {value.dtype} values")
        if value.dtype.kind != "f":  # Python ints in a list: numbers, as a Python int is
            value = value.astype(np.float64)
    return value


def as_float_array(value, name: str, dtype, xp=jnp) -> jax.Array:
    """:func:`floats`, converted to an array of ``xp`` (``jax.numpy`` or NumPy) in ``dtype``."""
    return xp.asarray(floats(value, name), dtype=dtype)


def numpy_float_dtype(*values):
    """The floating dtype NumPy computes ``values`` in: Python numbers do not widen arrays
    (NEP 50), integers alone give float64."""
    arrays = [v if isinstance(v, numbers.Real) else np.asarray(v) for v in values]
    dtype = np.result_type(*arrays)
    return dtype if dtype.kind == "f" else np.dtype(np.float64)


def format_index(index: Sequence[int]) -> str:
    return ", ".join(str(int(i)) for i in index)


def element(name: str, index: Sequence[int]) -> str:
    """``name[i, j]`` (or just ``name`` for a scalar)."""
    return f"{name}[{format_index(index)}]" if len(index) else name


def unbroadcast(index: Sequence[int], shape: tuple) -> tuple[int, ...]:
    """The index into an argument of ``shape`` of element ``index`` of its broadcast."""
    index = tuple(index)[len(index) - len(shape) :] if shape else ()
    return tuple(0 if size == 1 else int(i) for size, i in zip(shape, index, strict=True))


def first_index(mask: np.ndarray) -> tuple[int, ...] | None:
    """Index of the first True element of a boolean array, in C order."""
    flat = np.flatnonzero(mask)
    if flat.size == 0:
        return None
    return tuple(int(i) for i in np.unravel_index(flat[0], mask.shape))


def more(mask: np.ndarray) -> str:
    extra = int(np.count_nonzero(mask)) - 1
    return f" (and {extra} more)" if extra > 0 else ""


def check_finite(name: str, value: jax.Array) -> None:
    bad = ~np.isfinite(np.asarray(value))
    index = first_index(bad)
    if index is not None:
        raise ValueError(
            f"{element(name, index)} = {np.asarray(value)[index]} is not finite{more(bad)}"
        )


def check_positive(name: str, value: jax.Array, what: str) -> None:
    array = np.asarray(value)
    bad = ~(array > 0)
    index = first_index(bad)
    if index is not None:
        raise ValueError(
            f"{element(name, index)} = {array[index]} must be positive ({what}){more(bad)}"
        )
