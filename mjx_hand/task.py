"""The default grasp task: from the pre-grasp pose, via an approach pose, to a grasp.

Fingertip targets lie on the object's surface, each on the horizontal ray
from the object's centre towards the finger's root (the finger's first body
below the hand's common base), at the object's horizontal radius minus a
small ``press`` depth (so the closed fingers push on it). The via points come from inverse kinematics: the
pre-grasp joint angles, an approach pose with the fingertips ``standoff``
outside their targets, and the grasp pose.
"""

from __future__ import annotations

from typing import NamedTuple

import mujoco
import numpy as np

import lspb_jax
from mjx_hand.ik import solve_ik
from mjx_hand.model import Hand, _common_root


class Task(NamedTuple):
    points: np.ndarray
    """(3, J) via points [rad]: pre-grasp, approach, grasp."""
    durations: np.ndarray
    """(2,) segment durations [s]."""
    accels: np.ndarray
    """(3, J) blend accelerations [rad/s^2] (feasible: twice the sufficient bounds)."""
    targets: np.ndarray
    """(F, 3) fingertip targets on the object, world frame [m]."""
    residual: np.ndarray
    """(2, F) IK residuals of the approach and grasp poses [m]."""


def default_task(
    hand: Hand,
    *,
    press: float = 0.002,
    standoff: float = 0.012,
    durations: tuple[float, float] = (0.4, 0.3),
) -> Task:
    """The default grasp of ``hand``'s object (see the module docstring)."""
    if hand.object_body_id is None:
        raise ValueError("default_task needs a model with a free object body")
    m = hand.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = hand.qpos0
    mujoco.mj_forward(m, d)
    centre = d.xpos[hand.object_body_id].copy()
    geom = int(m.body_geomadr[hand.object_body_id])
    radius = float(m.geom_size[geom, 0])  # sphere/cylinder radius, box half-size in x
    start_q = hand.qpos0[hand.qpos_ids]
    base = _common_root(m, [int(b) for b in hand.fingertip_body_ids])
    roots = []
    for body in hand.fingertip_body_ids:
        body = int(body)
        while int(m.body_parentid[body]) != base:
            body = int(m.body_parentid[body])
        roots.append(d.xpos[body])
    direction = np.array(roots) - centre
    direction[:, 2] = 0.0
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    grasp = centre + (radius - press) * direction
    approach = centre + (radius + standoff) * direction
    solved = solve_ik(
        hand, np.stack([approach, grasp]), q_init=np.stack([start_q, start_q]), iterations=100
    )
    points = np.concatenate([start_q[None], np.asarray(solved.q)]).astype(np.float32)
    durations = np.asarray(durations, np.float32)
    accels = 2.0 * np.asarray(lspb_jax.accel_bounds(points, durations)) + 1.0
    return Task(points, durations, accels.astype(np.float32), grasp, np.asarray(solved.residual))
