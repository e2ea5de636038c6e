"""A vectorized NumPy evaluator of the same method: the CPU baseline for evaluate.

It takes a plan's segment table (start times, anchors, accelerations) as
NumPy arrays and samples it the way one would in NumPy: find each sample's
segment by counting the switch times it has passed, gather that segment's
coefficients, evaluate the quadratic. Float32 throughout, like the JAX path.
"""

from __future__ import annotations

import numpy as np


def table(plan):
    """The plan's arrays as NumPy (float32)."""
    return {
        name: np.asarray(getattr(plan, name))
        for name in (
            "segment_start_times",
            "anchor_times",
            "anchor_positions",
            "anchor_velocities",
            "segment_accels",
            "points",
            "duration",
        )
    }


def evaluate(tab, t):
    """q, qd, qdd of shape (B, T, J) for a (B, S, J) table and a (T,) grid."""
    starts = tab["segment_start_times"]  # (B, S, J)
    tt = t[None, :, None, None]  # (1, T, 1, 1)
    # Segment index: how many starts (after the first) lie at or before t.
    index = np.sum(tt >= starts[:, None, 1:, :], axis=2)  # (B, T, J)

    def gather(x):
        return np.take_along_axis(x[:, None, :, :], index[:, :, None, :], axis=2)[:, :, 0, :]

    u = t[None, :, None] - gather(tab["anchor_times"])
    v = gather(tab["anchor_velocities"])
    a = gather(tab["segment_accels"])
    q = gather(tab["anchor_positions"]) + u * (v + 0.5 * a * u)
    qd = v + a * u
    qdd = a
    before = (t < 0)[None, :, None]
    done = t[None, :, None] >= tab["duration"][:, None, None]
    q = np.where(done, tab["points"][:, -1:, :], np.where(before, tab["points"][:, :1, :], q))
    qd = np.where(done | before, 0.0, qd).astype(np.float32)
    qdd = np.where(done | before, 0.0, qdd).astype(np.float32)
    return q, qd, qdd
