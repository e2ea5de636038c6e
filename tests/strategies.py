"""Hypothesis strategies for random plans (drawn as seeds: fast, shrinkable enough)."""

from __future__ import annotations

import os

import numpy as np
import reference
from hypothesis import strategies as st

BATCH_SHAPES = [(), (1,), (2,), (3, 1, 2)]
# Under CI (tests/conftest.py's "ci" profile), (points, joints) come from a fixed set
# spanning the range, so jitted programs are shared across examples instead of being
# compiled anew for nearly every one; the values stay random.
FIXED_SHAPES = os.environ.get("HYPOTHESIS_PROFILE", "ci" if os.environ.get("CI") else "") == "ci"


def shape_set(max_points: int, max_joints: int) -> list[tuple[int, int]]:
    """The fixed (n, J) pairs: the smallest, two in between, and the largest allowed."""
    pairs = {(2, 1), (3, min(4, max_joints)), (min(5, max_points), min(12, max_joints))}
    return sorted(pairs | {(max_points, max_joints)})


@st.composite
def plan_inputs(draw, max_points=8, max_joints=16, batch_shapes=BATCH_SHAPES, feasible=True):
    """(points, durations, accels) as float64 NumPy arrays.

    With ``feasible=True`` the accelerations are 1.05x-20x sufficient bounds
    (so every joint is feasible); otherwise 0.2x-5x (a mix).
    Some displacements are exactly zero, and some neighbouring velocities equal.
    """
    if FIXED_SHAPES:
        n, joints = draw(st.sampled_from(shape_set(max_points, max_joints)))
    else:
        n = draw(st.integers(2, max_points))
        joints = draw(st.integers(1, max_joints))
    batch = draw(st.sampled_from(batch_shapes))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    points = rng.uniform(-1.5, 1.5, (*batch, n, joints))
    repeat = rng.random((*batch, n - 1, joints)) < 0.15
    for k in range(1, n):
        points[..., k, :] = np.where(
            repeat[..., k - 1, :], points[..., k - 1, :], points[..., k, :]
        )
    durations = rng.uniform(0.3, 2.0, (*batch, n - 1))
    low, high = (1.05, 20.0) if feasible else (0.2, 5.0)
    factors = np.exp(rng.uniform(np.log(low), np.log(high), (*batch, n, joints)))
    accels = reference.feasible_accels(points, durations, factors)
    return points, durations, accels
