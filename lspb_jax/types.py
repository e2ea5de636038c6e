"""The package's pytrees, in one leaf module that imports no other module of it.

:class:`Plan` (what :func:`lspb_jax.plan` returns) lives here so that the
planner (:mod:`lspb_jax.via`), the evaluators and the file formats
(:mod:`lspb_jax.io`) can all use it without importing each other.

Dimensions: ``...`` batch, ``n`` via points, ``J`` joints, ``S = 2n - 1``
segments per joint.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

FORMAT = "lspb-plan"
"""The ``format`` field of saved plans (see :mod:`lspb_jax.io`)."""
VERSION = 1
"""The schema version of saved plans."""
UNITS = {"time": "s", "position": "rad", "velocity": "rad/s", "acceleration": "rad/s^2"}
"""Units of the saved fields."""


class Plan(NamedTuple):
    """A batch of planned LSPB trajectories (a pytree: jit, vmap, grad, scan).

    The per-segment polynomials are stored about an *anchor*: on segment ``s``
    ``q(t) = anchor_positions + anchor_velocities u + segment_accels u^2 / 2``
    with ``u = t - anchor_times``. Anchors sit where the trajectory is known
    exactly (the start point, the end point, the start of each linear segment
    or interior blend), which keeps the ends exact and the gradients exact at
    the minimum acceleration. :attr:`segment_start_positions` and
    :attr:`segment_start_velocities` give the classic start-of-segment table.
    """

    points: jax.Array
    """(..., n, J) via points [rad]."""
    durations: jax.Array
    """(..., n-1) durations between neighbouring via points [s]."""
    blend_accels: jax.Array
    """(..., n, J) signed blend accelerations [rad/s^2]."""
    blend_times: jax.Array
    """(..., n, J) blend durations [s]."""
    linear_times: jax.Array
    """(..., n-1, J) linear-segment durations [s] (negative: overlapping blends)."""
    linear_velocities: jax.Array
    """(..., n-1, J) linear-segment velocities [rad/s]."""
    duration: jax.Array
    """(...) total duration, the sum of ``durations`` [s]."""
    feasible: jax.Array
    """(..., J) bool: the joint's inputs are valid and its blends fit."""
    segment_start_times: jax.Array
    """(..., S, J) start time of each segment [s]. After a closed blend (zero length:
    equal velocities on its two sides, as for a joint at rest) the line starts one ulp
    later than its anchor time (the smallest normal float after 0), where the next blend
    leaves room, so that a sample exactly at the via time takes the blend: the same
    values, and the derivatives of a blend that any change opens."""
    segment_accels: jax.Array
    """(..., S, J) acceleration on each segment [rad/s^2]."""
    anchor_times: jax.Array
    """(..., S, J) anchor time of each segment's polynomial [s]."""
    anchor_positions: jax.Array
    """(..., S, J) position at the anchor time [rad]."""
    anchor_velocities: jax.Array
    """(..., S, J) velocity at the anchor time [rad/s]."""
    initial_velocity: jax.Array
    """(..., J) velocity at t = 0 [rad/s] (zero unless planned from a moving state)."""

    @property
    def num_points(self) -> int:
        return self.points.shape[-2]

    @property
    def num_joints(self) -> int:
        return self.points.shape[-1]

    @property
    def num_segments(self) -> int:
        return 2 * self.num_points - 1

    @property
    def batch_shape(self) -> tuple[int, ...]:
        return self.duration.shape

    @property
    def via_times(self) -> jax.Array:
        """(..., n) nominal time of each via point [s]."""
        zero = jnp.zeros_like(self.durations[..., :1])
        return jnp.concatenate([zero, jnp.cumsum(self.durations, axis=-1)], axis=-1)

    @property
    def segment_end_times(self) -> jax.Array:
        """(..., S, J) end time of each segment [s] (the last ends at ``duration``)."""
        end = jnp.broadcast_to(
            self.duration[..., None, None], self.segment_start_times[..., :1, :].shape
        )
        return jnp.concatenate([self.segment_start_times[..., 1:, :], end], axis=-2)

    @property
    def segment_durations(self) -> jax.Array:
        """(..., S, J) duration of each segment [s]."""
        return self.segment_end_times - self.segment_start_times

    @property
    def segment_start_velocities(self) -> jax.Array:
        """(..., S, J) velocity at the start of each segment [rad/s]."""
        u = self.segment_start_times - self.anchor_times
        return self.anchor_velocities + self.segment_accels * u

    def to_numpy(self) -> dict:
        """The plan as NumPy arrays with the file schema's metadata (see :mod:`lspb_jax.io`)."""
        arrays = {name: np.asarray(value) for name, value in self._asdict().items()}
        return {
            "format": FORMAT,
            "version": VERSION,
            "units": dict(UNITS),
            "batch_shape": list(self.batch_shape),
            "num_points": self.num_points,
            "num_joints": self.num_joints,
            "num_segments": self.num_segments,
            **arrays,
        }

    @property
    def peak_velocity(self) -> jax.Array:
        """(..., J) largest |qd| reached [rad/s].

        qd is piecewise linear and each blend joins two neighbouring linear
        velocities, so the peak is the largest |linear velocity| (or the
        initial velocity); samples agree with it up to rounding.
        """
        cruise = jnp.max(jnp.abs(self.linear_velocities), axis=-2)
        return jnp.maximum(cruise, jnp.abs(self.initial_velocity))

    @property
    def peak_accel(self) -> jax.Array:
        """(..., J) largest |qdd| applied for a positive time [rad/s^2]."""
        active = self.segment_durations > 0
        return jnp.max(jnp.where(active, jnp.abs(self.segment_accels), 0.0), axis=-2)

    @property
    def segment_start_positions(self) -> jax.Array:
        """(..., S, J) position at the start of each segment [rad]."""
        u = self.segment_start_times - self.anchor_times
        return self.anchor_positions + u * (self.anchor_velocities + 0.5 * self.segment_accels * u)
