"""The control law every rollout of a plan runs, whatever simulates it.

One place for what :func:`mjx_hand.rollout` (MJX), :func:`mjx_hand.cpu_rollout`
(C MuJoCo threads) and ``experiments/render_grasp.py`` (a CPU replay) share:

- every control tick (period ``ctrl_dt``, ``substeps`` physics steps) the
  position actuators get the plan's reference ``q_ref`` at the tick's start,
  plus ``(kv / kp) qd_ref`` with velocity feed-forward;
- the palm (a mocap body) rises by ``lift_height`` over ``lift_duration``
  from ``lift_start``, with the smooth profile :func:`smooth_fraction`;
- the schedule (:class:`Config`): how many ticks, which are recorded.

The functions take NumPy or JAX arrays alike.
"""

from __future__ import annotations

from typing import NamedTuple

import mujoco
import numpy as np

from mjx_hand import _checks
from mjx_hand.model import Hand


class Config(NamedTuple):
    """Static rollout options (hashable)."""

    ctrl_dt: float
    substeps: int
    num_ticks: int
    stride: int
    velocity_feedforward: bool
    lift_start: float
    lift_height: float
    lift_duration: float
    remat: bool
    max_speed: float
    differentiable: bool
    planned_lift: bool = False
    """The plan's last coordinate is the palm's rise [m] (the lift is part of the plan)."""
    lift_at_plan_end: bool = False
    """No ``lift_start`` was given: each element's lift starts when its own plan ends
    (``lift_start`` is then the longest plan's end, which sets the horizon)."""

    @property
    def num_frames(self) -> int:
        return self.num_ticks // self.stride

    def frame_times(self) -> np.ndarray:
        """(K,) time of each recorded frame [s]: the end of its last tick."""
        return (np.arange(self.num_frames) + 1) * self.stride * self.ctrl_dt


def tick_times(config: Config, dtype) -> np.ndarray:
    """(ticks,) each control tick's start [s], in ``dtype`` (as the MJX rollout computes them)."""
    dtype = np.dtype(dtype)
    return np.arange(config.num_ticks, dtype=dtype) * dtype.type(config.ctrl_dt)


def substeps_for(hand: Hand, ctrl_dt: float, what: str = "ctrl_dt") -> int:
    """Physics steps per control tick; a ValueError unless ``ctrl_dt`` is a multiple of the timestep."""
    substeps = int(round(ctrl_dt / hand.timestep))
    if substeps < 1 or abs(substeps * hand.timestep - ctrl_dt) > 1e-9:
        raise ValueError(
            f"{what} = {ctrl_dt} must be a positive multiple of the timestep {hand.timestep}"
        )
    return substeps


def make_config(
    hand: Hand,
    plan_end: float | None,
    *,
    ctrl_dt: float,
    horizon: float | None,
    stride: int,
    velocity_feedforward: bool,
    lift_height: float,
    lift_start: float | None,
    lift_duration: float,
    remat: bool | None,
    differentiable: bool,
    max_speed: float,
    planned_lift: bool = False,
) -> Config:
    """The schedule of a rollout (see :func:`mjx_hand.rollout` for the arguments).

    ``plan_end`` is the longest plan's duration [s], or None when it is traced
    (then ``horizon``, and ``lift_start`` when lifting, must be given).
    """
    if hand.mj_model.opt.integrator == int(mujoco.mjtIntegrator.mjINT_RK4):
        # MJX's data after a step holds RK4's last stage, C MuJoCo's sensors its first: the
        # two backends would record different contact forces, effort and fingertips.
        raise ValueError(
            "the hand's model uses the RK4 integrator, which the rollouts do not support "
            'the same way on MJX and C MuJoCo: use integrator="Euler" or "implicitfast"'
        )
    substeps = substeps_for(hand, _checks.real("ctrl_dt", ctrl_dt, unit="s"))
    if horizon is not None:
        horizon = _checks.real("horizon", horizon, above=0.0, unit="s")
    stride = _checks.integer("stride", stride)
    lift_height = _checks.real("lift_height", lift_height, at_least=0.0, unit="m")
    lift_duration = _checks.real("lift_duration", lift_duration, above=0.0, unit="s")
    if lift_start is not None:
        lift_start = _checks.real("lift_start", lift_start, at_least=0.0, unit="s")
    max_speed = _checks.real("max_speed", max_speed, above=0.0, unit="rad/s or m/s", infinite=True)
    if (lift_height or planned_lift) and hand.palm_mocap_id is None:
        raise ValueError(
            f"{'planned_lift' if planned_lift else 'lift_height'} needs a hand whose palm is a mocap body"
        )
    if planned_lift and lift_height:
        raise ValueError(
            f"planned_lift plans the palm's rise; lift_height = {lift_height} must be 0 with it"
        )
    if plan_end is None and (horizon is None or (lift_height and lift_start is None)):
        raise ValueError(
            "rollout inside jit/grad needs a static horizon (and lift_start when lifting): "
            "pass horizon=... [s]"
        )
    lift_at_plan_end = lift_start is None and plan_end is not None
    if lift_start is None:
        lift_start = horizon if plan_end is None else plan_end
    if horizon is None:
        horizon = lift_start + (lift_duration + 0.2 if lift_height else 0.1)
    num_ticks = int(np.ceil(horizon / ctrl_dt / stride)) * stride
    return Config(
        ctrl_dt=float(ctrl_dt),
        substeps=substeps,
        num_ticks=num_ticks,
        stride=int(stride),
        velocity_feedforward=bool(velocity_feedforward),
        lift_start=float(lift_start),
        lift_height=float(lift_height),
        lift_duration=float(lift_duration),
        remat=bool(differentiable if remat is None else remat),
        max_speed=float(max_speed),
        differentiable=bool(differentiable),
        planned_lift=bool(planned_lift),
        lift_at_plan_end=bool(lift_at_plan_end),
    )


def position_gains(hand: Hand) -> tuple[np.ndarray, np.ndarray]:
    """(kp, kv) of each actuated joint's position actuator (biasprm = [0, -kp, -kv])."""
    m = hand.mj_model
    kp = -m.actuator_biasprm[hand.actuator_ids, 1]
    kv = -m.actuator_biasprm[hand.actuator_ids, 2]
    if np.any(kp <= 0):
        bad = [hand.joint_names[i] for i in np.flatnonzero(kp <= 0)]
        raise ValueError(
            f"actuators of joints {bad} are not position actuators (biasprm[1] = -kp < 0 expected)"
        )
    return np.asarray(kp), np.asarray(kv)


def planned_joints(hand: Hand, planned_lift: bool) -> int:
    """Coordinates a plan for ``hand`` has: its actuated joints, plus the palm's rise if planned."""
    return hand.num_joints + int(bool(planned_lift))


def check_plan(hand: Hand, num_joints: int, planned_lift: bool) -> None:
    """A ValueError unless a plan of ``num_joints`` coordinates fits the hand."""
    expected = planned_joints(hand, planned_lift)
    if num_joints != expected:
        lift = " plus the palm's rise (planned_lift)" if planned_lift else ""
        raise ValueError(
            f"the plan drives {num_joints} joints but the hand has {hand.num_joints} actuated "
            f"joints ({', '.join(hand.joint_names)}){lift}: expected {expected}"
        )


def check_points(hand: Hand, points, name: str = "plan.points") -> None:
    """A ValueError naming the first via point after the start (``points (..., n, J [+ 1])``,
    concrete) outside its joint's ``Hand.joint_ranges``: its servo could not be sent there
    (MuJoCo clamps ctrl to a limited ``ctrlrange``), and a joint limit stops the joint short
    of it. The start (point 0) is where the hand is, not a command: a model's own start
    (``qpos0``) may lie outside a ctrlrange."""
    q = np.asarray(points)[..., 1:, : hand.num_joints]
    lower, upper = hand.joint_ranges[:, 0], hand.joint_ranges[:, 1]
    slack = 1e-6 * np.maximum(1.0, np.abs(hand.joint_ranges))  # float32 rounding of a bound
    outside = (q < lower - slack[:, 0]) | (q > upper + slack[:, 1])
    if np.any(outside):
        at = np.argwhere(outside)[0]
        index = tuple(int(i) for i in at)
        j = index[-1]
        named = (*index[:-2], index[-2] + 1, j)  # counting the start
        raise ValueError(
            f"{name}[{', '.join(map(str, named))}] = {float(q[index]):.6g} is outside the range "
            f"[{lower[j]:.6g}, {upper[j]:.6g}] of joint {hand.joint_names[j]!r} (its limits, "
            "narrowed to its servo's ctrlrange, to which MuJoCo would clamp the command)"
        )


def actuator_target(q_ref, qd_ref, gains, velocity_feedforward: bool):
    """What each position actuator is sent: ``q_ref`` (+ ``(kv / kp) qd_ref``)."""
    if not velocity_feedforward:
        return q_ref
    kp, kv = gains
    return q_ref + kv / kp * qd_ref


def smooth_fraction(x):
    """0 -> 1 over x in [0, 1] with zero end velocities (a symmetric LSPB at the minimum accel)."""
    xp = _namespace(x)
    x = xp.clip(x, 0.0, 1.0)
    return xp.where(x < 0.5, 2.0 * x * x, 1.0 - 2.0 * xp.square(1.0 - x))


def lift(time, config: Config, plan_end=None):
    """The palm's rise [m] at ``time`` [s]; ``plan_end``: the element's plan's duration [s],
    where its lift starts when no ``lift_start`` was given (``config.lift_at_plan_end``)."""
    start = plan_end if config.lift_at_plan_end and plan_end is not None else config.lift_start
    return config.lift_height * smooth_fraction((time - start) / config.lift_duration)


def _namespace(x):
    if isinstance(x, (np.ndarray, np.generic, float, int)):
        return np
    import jax.numpy as jnp

    return jnp
