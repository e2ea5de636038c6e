"""mjx_hand: LSPB plans on a dexterous hand in MuJoCo MJX.

The embedded three-finger hand (or any MJCF hand, with :func:`scene` around
a bare one), batched inverse kinematics, batched rollouts of :mod:`lspb_jax`
plans (MJX, or C MuJoCo threads for forward runs: :func:`cpu_rollout`), a
grasp cost, batch sweeps (:func:`sweep`) and gradient tuning (:func:`tune`)
of an :class:`Objective`.
"""

# First, before anything can start a JAX backend: the CPU XLA setting MJX needs
# (importing it applies it; see mjx_hand/_xla.py).
from mjx_hand import (
    _xla,  # noqa: F401
    control,
)
from mjx_hand.backend import BACKENDS, default_backend
from mjx_hand.cost import DEFAULT_WEIGHTS, TERMS, Cost, grasp_cost
from mjx_hand.cpu_rollout import cpu_rollout
from mjx_hand.ik import IKResult, fingertip_positions, solve_ik
from mjx_hand.model import DEFAULT_MODEL, Hand
from mjx_hand.objective import Evaluation, Objective
from mjx_hand.objects import (
    Objects,
    held_out_objects,
    nominal_objects,
    perceive,
    sample_objects,
)
from mjx_hand.rollout import Rollout, rollout
from mjx_hand.scene import scene
from mjx_hand.sweep import Axis, SweepResult, sweep
from mjx_hand.task import Grasps, Task, default_task, object_grasps, pick_task
from mjx_hand.tune import TuneResult, tune

__all__ = [
    "BACKENDS",
    "Axis",
    "DEFAULT_MODEL",
    "DEFAULT_WEIGHTS",
    "TERMS",
    "Cost",
    "Evaluation",
    "Grasps",
    "Hand",
    "IKResult",
    "Objective",
    "Objects",
    "Rollout",
    "SweepResult",
    "Task",
    "TuneResult",
    "control",
    "cpu_rollout",
    "default_backend",
    "default_task",
    "fingertip_positions",
    "grasp_cost",
    "held_out_objects",
    "nominal_objects",
    "object_grasps",
    "perceive",
    "pick_task",
    "rollout",
    "sample_objects",
    "scene",
    "solve_ik",
    "sweep",
    "tune",
]
