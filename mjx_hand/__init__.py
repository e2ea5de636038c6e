"""mjx_hand: LSPB plans on a dexterous hand in MuJoCo MJX.

The embedded three-finger hand (or any MJCF hand), batched inverse
kinematics, batched rollouts of :mod:`lspb_jax` plans, and a grasp cost.
"""

from mjx_hand.cost import DEFAULT_WEIGHTS, TERMS, Cost, grasp_cost
from mjx_hand.ik import IKResult, fingertip_positions, solve_ik
from mjx_hand.model import DEFAULT_MODEL, Hand
from mjx_hand.rollout import Rollout, rollout
from mjx_hand.task import Task, default_task

__all__ = [
    "DEFAULT_MODEL",
    "DEFAULT_WEIGHTS",
    "TERMS",
    "Cost",
    "Hand",
    "IKResult",
    "Rollout",
    "Task",
    "default_task",
    "fingertip_positions",
    "grasp_cost",
    "rollout",
    "solve_ik",
]
