"""A cheap objective of the plan alone (no MJX), with the members :func:`mjx_hand.tune` uses."""

import jax.numpy as jnp
import numpy as np

import lspb_jax
from mjx_hand.cost import TERMS, Cost
from mjx_hand.objective import Evaluation


class PlanCost:
    """``duration_weight * duration + effort * mean(qdd^2) + |interior points - goal|^2``."""

    points = np.array([[0.0, 0.1, 0.0], [0.5, -0.2, 0.3], [1.0, 0.4, -0.2]], np.float32)
    max_duration = 3.0

    def __init__(self, duration_weight=1.0, effort=1e-3, goal_offset=0.0):
        self.duration_weight = duration_weight
        self.effort = effort
        self.goal_offset = goal_offset

    def evaluate(self, durations, accels, points):
        plan = lspb_jax.plan(points, durations, accels)
        s = lspb_jax.evaluate(plan, jnp.linspace(0.0, 3.0, 64))
        goal = jnp.broadcast_to(
            jnp.asarray(self.points[1:-1]) + self.goal_offset, points[..., 1:-1, :].shape
        )
        miss = jnp.sum(jnp.square(points[..., 1:-1, :] - goal), axis=(-1, -2))
        total = (
            self.duration_weight * plan.duration
            + self.effort * jnp.mean(jnp.square(s.qdd), axis=(-1, -2))
            + miss
        )
        terms = {name: jnp.zeros_like(total) for name in TERMS}
        feasible = jnp.all(plan.feasible, -1)
        return Evaluation(Cost(total, terms), feasible, jnp.zeros(total.shape, bool))

    def fingerprint(self):
        return {
            "objective": "PlanCost",
            "duration_weight": self.duration_weight,
            "effort": self.effort,
            "goal_offset": self.goal_offset,
        }
