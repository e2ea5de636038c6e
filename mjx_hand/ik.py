"""Batched inverse kinematics: fingertip targets -> joint angles (damped least squares).

"The desired joint angles are first obtained through inverse kinematics"
(the seed). Given fingertip target positions, find the actuated joint angles
``q (..., J)`` that put each fingertip site on its target, within the joint
ranges. Each iteration runs MJX forward kinematics, takes the fingertip
Jacobian by forward-mode autodiff, and makes a damped least-squares
(Levenberg-Marquardt) step::

    dq = (J^T J + lambda^2 I)^-1 J^T e,   q <- clip(q + dq, ranges)

with the damping raised where a step would not reduce the error. A fixed
number of iterations, so the solve is one jit-compiled program that
``vmap``s over any batch of targets.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

from mjx_hand.model import Hand, mjx


class IKResult(NamedTuple):
    q: jax.Array
    """(..., J) joint angles [rad], within the joint ranges."""
    residual: jax.Array
    """(..., F) distance from each fingertip to its target [m]."""
    fingertips: jax.Array
    """(..., F, 3) fingertip positions reached, in the world frame [m]."""


def fingertip_positions(hand: Hand, q: jax.Array, qpos: jax.Array | None = None) -> jax.Array:
    """(F, 3) world fingertip positions at actuated joint angles ``q (J,)`` (unbatched)."""
    with jax.numpy_rank_promotion("allow"):  # MJX relies on implicit rank promotion
        data = mjx.make_data(hand.model).replace(qpos=hand.full_qpos(q, qpos))
        data = mjx.kinematics(hand.model, data)
        return data.site_xpos[hand.fingertip_site_ids]


def to_world(
    hand: Hand, targets: ArrayLike, frame: str, qpos: ArrayLike | None = None
) -> jax.Array:
    """Targets (..., F, 3) given in ``frame`` ("world", "palm" or "object") as world positions."""
    targets = jnp.asarray(targets)
    if frame == "world":
        return targets
    if frame not in ("palm", "object"):
        raise ValueError(f"frame {frame!r} must be 'world', 'palm' or 'object'")
    body = hand.palm_body_id if frame == "palm" else hand.object_body_id
    if body is None:
        raise ValueError("frame='object' needs a model with a free object body")
    with jax.numpy_rank_promotion("allow"):  # MJX relies on implicit rank promotion
        data = mjx.make_data(hand.model).replace(
            qpos=jnp.asarray(hand.qpos0 if qpos is None else qpos)
        )
        data = mjx.kinematics(hand.model, data)
    position, rotation = data.xpos[body], data.xmat[body]
    rotated = jnp.einsum("ij,...fj->...fi", rotation, targets)
    return position.reshape((1,) * (rotated.ndim - 1) + (3,)) + rotated


def solve_ik(
    hand: Hand,
    targets: ArrayLike,
    *,
    frame: str = "world",
    q_init: ArrayLike | None = None,
    iterations: int = 60,
    damping: float = 1e-2,
    qpos: ArrayLike | None = None,
) -> IKResult:
    """Joint angles that put the fingertips on ``targets``.

    Args:
      hand: the :class:`~mjx_hand.Hand`.
      targets: (..., F, 3) fingertip targets [m] in ``frame``.
      frame: "world", "palm" (the palm body's frame) or "object" (the object's
        frame at ``qpos``).
      q_init: (..., J) starting joint angles (default: the model's initial pose).
      iterations: damped least-squares iterations (static).
      damping: initial damping ``lambda`` [m].
      qpos: (nq,) configuration of everything else (object, coupled joints);
        default the model's initial one.

    Returns:
      :class:`IKResult` with the residual distance per target; reachable
      targets are reached to well under 1 mm.
    """
    targets = to_world(hand, targets, frame, qpos)
    if targets.shape[-2:] != (hand.num_fingertips, 3):
        raise ValueError(
            f"targets must have shape (..., F, 3) with F = {hand.num_fingertips} fingertips "
            f"({', '.join(hand.fingertip_names)}); got {targets.shape}"
        )
    base = jnp.asarray(hand.qpos0 if qpos is None else qpos)
    if q_init is None:
        q_init = base[hand.qpos_ids]
    q_init = jnp.broadcast_to(
        jnp.asarray(q_init, targets.dtype), (*targets.shape[:-2], hand.num_joints)
    )
    solve = _solver(hand, iterations)
    with jax.numpy_rank_promotion("allow"):  # MJX relies on implicit rank promotion
        flat = solve(
            hand.model,
            targets.reshape(-1, *targets.shape[-2:]),
            q_init.reshape(-1, hand.num_joints),
            base,
            jnp.asarray(damping, targets.dtype),
        )
    batch = targets.shape[:-2]
    return IKResult(*(x.reshape(*batch, *x.shape[1:]) for x in flat))


@functools.lru_cache(maxsize=32)
def _solver(hand: Hand, iterations: int):
    """The jitted batched solver for one hand (cached: the hand is hashed by identity)."""
    lower = jnp.asarray(hand.joint_ranges[:, 0])
    upper = jnp.asarray(hand.joint_ranges[:, 1])

    def positions(model, q, base):
        data = mjx.make_data(model).replace(qpos=hand.full_qpos(q, base))
        return mjx.kinematics(model, data).site_xpos[hand.fingertip_site_ids]

    def one(model, target, q, base, damping):
        def error(q):
            return (target - positions(model, q, base)).reshape(-1)

        def iterate(carry, _):
            q, lam = carry
            e = error(q)
            jac = jax.jacfwd(lambda x: positions(model, x, base).reshape(-1))(q)
            normal = jac.T @ jac + jnp.square(lam) * jnp.eye(q.shape[0], dtype=q.dtype)
            step = jnp.linalg.solve(normal, jac.T @ e)
            candidate = jnp.clip(q + step, lower, upper)
            better = jnp.sum(jnp.square(error(candidate))) < jnp.sum(jnp.square(e))
            # Accept and relax the damping, or reject and raise it (Levenberg-Marquardt).
            q = jnp.where(better, candidate, q)
            lam = jnp.where(better, lam * 0.5, lam * 4.0)
            return (q, jnp.clip(lam, 1e-6, 10.0)), None

        (q, _), _ = jax.lax.scan(
            iterate, (jnp.clip(q, lower, upper), damping), None, length=iterations
        )
        reached = positions(model, q, base)
        return q, jnp.linalg.norm(target - reached, axis=-1), reached

    return jax.jit(jax.vmap(one, in_axes=(None, 0, 0, None, None)))
