"""Eager checks of scalar options: a ValueError naming the argument, its value and the bound.

Array inputs (durations, accelerations, via points) are checked as
``lspb_jax`` checks them (``lspb_jax._validate``), naming the first bad
element's index.
"""

from __future__ import annotations

import math
import numbers


def real(name: str, value, *, above=None, at_least=None, unit: str = "", infinite=False) -> float:
    """``value`` as a float: finite (or +inf where ``infinite``), > ``above``, >= ``at_least``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        try:
            value = float(value)  # 0-d arrays
        except (TypeError, ValueError):
            raise ValueError(f"{name} must be a number, got {type(value).__name__}") from None
    value = float(value)
    suffix = f" [{unit}]" if unit else ""
    if math.isnan(value) or (math.isinf(value) and not (infinite and value > 0)):
        raise ValueError(f"{name} = {value} must be finite{suffix}")
    if above is not None and not value > above:
        raise ValueError(f"{name} = {value} must be > {above}{suffix}")
    if at_least is not None and not value >= at_least:
        raise ValueError(f"{name} = {value} must be >= {at_least}{suffix}")
    return value


def integer(name: str, value, *, at_least: int = 1) -> int:
    """``value`` as an int >= ``at_least`` (integral floats such as 4.0 are accepted)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name} must be an integer, got {type(value).__name__}")
    if isinstance(value, numbers.Integral):
        value = int(value)
    elif math.isfinite(value) and float(value).is_integer():
        value = int(value)
    else:
        raise ValueError(f"{name} = {value} must be an integer")
    if value < at_least:
        raise ValueError(f"{name} = {value} must be >= {at_least}")
    return value
