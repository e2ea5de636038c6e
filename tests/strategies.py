"""Hypothesis strategies for random plans (drawn as seeds: fast, shrinkable enough)."""

from __future__ import annotations

import numpy as np
import reference
from hypothesis import strategies as st

BATCH_SHAPES = [(), (1,), (2,), (3, 1, 2)]


@st.composite
def plan_inputs(draw, max_points=8, max_joints=16, batch_shapes=BATCH_SHAPES, feasible=True):
    """(points, durations, accels) as float64 NumPy arrays.

    With ``feasible=True`` the accelerations are 1.05x-20x sufficient bounds
    (so every joint is feasible); otherwise 0.2x-5x (a mix).
    Some displacements are exactly zero, and some neighbouring velocities equal.
    """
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
