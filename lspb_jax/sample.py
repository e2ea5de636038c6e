"""The sampled state of a trajectory: position, velocity and acceleration."""

from __future__ import annotations

from typing import NamedTuple

from jax import Array


class Sample(NamedTuple):
    """Joint position, velocity and acceleration at one or many times.

    All three fields have the same shape: ``(..., J)`` for one time, or
    ``(..., T, J)`` for a grid of ``T`` times (``(...)`` for the scalar
    single-segment functions).
    """

    q: Array
    """Position [rad]."""
    qd: Array
    """Velocity [rad/s]."""
    qdd: Array
    """Acceleration [rad/s^2]."""
