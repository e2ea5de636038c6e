"""Batched inverse kinematics: fingertip targets -> joint angles (damped least squares).

"The desired joint angles are first obtained through inverse kinematics"
(the seed). Given fingertip target positions, find the actuated joint angles
``q (..., J)`` that put each fingertip site on its target, within the joint
ranges. Each iteration runs MJX forward kinematics (with the mocap bodies at
the hand's start pose, keyframe 0's where the model has one, as rollouts
start: :attr:`Hand.mocap_pos0`, :attr:`Hand.mocap_quat0`), takes the fingertip
Jacobian from the joints' world axes and anchors (as ``mj_jacSite``), and
makes a damped least-squares (Levenberg-Marquardt) step::

    dq = (J^T J + lambda^2 I)^-1 J^T e,   q <- clip(q + dq, ranges)

with the damping raised where a step would not reduce the error. A fixed
number of iterations, so the solve is one jit-compiled program that
``vmap``s over any batch of targets.

``backend="mujoco"`` runs the same iterations in C MuJoCo (float64,
``mj_kinematics`` and ``mj_jacSite``): nothing to compile, so a one-off
solve (a task's via points, :func:`mjx_hand.default_task`) takes
milliseconds instead of the MJX program's tracing and compiling (about 13 s
for the default hand on a 2-core CPU at XLA -O0). The two agree to solver
tolerance (tests/test_default_hand.py).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from jax.typing import ArrayLike

from lspb_jax import _validate
from mjx_hand import _checks
from mjx_hand.model import Hand, mjx


class IKResult(NamedTuple):
    q: jax.Array
    """(..., J) joint angles [rad], within the joint ranges."""
    residual: jax.Array
    """(..., F) distance from each fingertip to its target [m]."""
    fingertips: jax.Array
    """(..., F, 3) fingertip positions reached, in the world frame [m]."""


def fingertip_positions(hand: Hand, q: jax.Array, qpos: jax.Array | None = None) -> jax.Array:
    """(F, 3) world fingertip positions at actuated joint angles ``q (J,)`` (unbatched), the
    mocap bodies at the hand's start pose (keyframe 0's, as rollouts start)."""
    with jax.numpy_rank_promotion("allow"):  # MJX relies on implicit rank promotion
        data = _start_kinematics(hand, hand.mjx_model(), hand.full_qpos(q, qpos))
        return data.site_xpos[hand.fingertip_site_ids]


def _start_kinematics(hand: Hand, model, qpos):
    """``mjx.kinematics`` at ``qpos`` with the mocap bodies at the hand's start pose
    (:attr:`Hand.mocap_pos0`, ``mocap_quat0``: keyframe 0's where the model has one, as
    rollouts and C MuJoCo start; ``mjx.make_data`` puts them at ``body_pos``/``body_quat``).

    Where that pose differs from the bodies' own, it is set on the data and on the model's
    ``body_pos``/``body_quat`` of the mocap bodies: MJX's kinematics puts a mocap body at
    ``mocap_pos``/``mocap_quat`` only after its pass down the tree, so the bodies hanging
    from it (the fingers on a mocap palm) would stay at the model's pose, where C MuJoCo
    moves them. A mocap body is a jointless child of the world, so its model pose is its
    world pose. Where the poses are equal, nothing is changed: the same program as
    before, bit for bit."""
    data = mjx.make_data(model)
    m = hand.mj_model
    bodies = np.flatnonzero(m.body_mocapid >= 0)
    pos = hand.mocap_pos0[m.body_mocapid[bodies]]
    quat = hand.mocap_quat0[m.body_mocapid[bodies]]
    if m.nmocap and not (
        np.array_equal(pos, m.body_pos[bodies]) and np.array_equal(quat, m.body_quat[bodies])
    ):
        quat = quat / np.linalg.norm(quat, axis=-1, keepdims=True)  # as mj_kinematics does
        body_pos, body_quat = jnp.asarray(model.body_pos), jnp.asarray(model.body_quat)
        model = model.replace(
            body_pos=body_pos.at[bodies].set(jnp.asarray(pos, body_pos.dtype)),
            body_quat=body_quat.at[bodies].set(jnp.asarray(quat, body_quat.dtype)),
        )
        data = data.replace(
            mocap_pos=jnp.asarray(hand.mocap_pos0, data.mocap_pos.dtype),
            mocap_quat=jnp.asarray(hand.mocap_quat0, data.mocap_quat.dtype),
        )
    return mjx.kinematics(model, data.replace(qpos=qpos))


def _start_mjdata(hand: Hand) -> mujoco.MjData:
    """C MuJoCo data with the mocap bodies at the hand's start pose (as
    :func:`_start_kinematics`; C MuJoCo moves their children with them)."""
    d = mujoco.MjData(hand.mj_model)
    d.mocap_pos[:] = hand.mocap_pos0
    d.mocap_quat[:] = hand.mocap_quat0
    return d


def to_world(
    hand: Hand, targets: ArrayLike, frame: str, qpos: ArrayLike | None = None
) -> jax.Array:
    """Targets (..., F, 3) given in ``frame`` ("world", "palm" or "object") as world positions
    (the frame's pose at ``qpos``, with the mocap bodies at the hand's start pose)."""
    targets = jnp.asarray(targets)
    if frame == "world":
        return targets
    body = _frame_body(hand, frame)
    with jax.numpy_rank_promotion("allow"):  # MJX relies on implicit rank promotion
        position, rotation = _body_pose(hand, body)(
            hand.mjx_model(), jnp.asarray(hand.qpos0 if qpos is None else qpos)
        )
    rotated = jnp.einsum("ij,...fj->...fi", rotation, targets)
    return position.reshape((1,) * (rotated.ndim - 1) + (3,)) + rotated


def _model_device(hand: Hand):
    """The device the hand's MJX model lives on (JAX's default if none is placed)."""
    for leaf in jax.tree.leaves(hand.mjx_model()):
        if isinstance(leaf, jax.Array) and not isinstance(leaf, jax.core.Tracer):
            return next(iter(leaf.devices()))
    return jax.devices()[0]


@functools.lru_cache(maxsize=32)
def _body_pose(hand: Hand, body: int):
    """Jitted (model, qpos) -> the body's world position (3,) and rotation (3, 3). Jitted:
    MJX's kinematics run op by op took 22 s on the default hand (2-core CPU); this compiles
    in about 4 s once."""

    def pose(model, qpos):
        data = _start_kinematics(hand, model, qpos)
        return data.xpos[body], data.xmat[body]

    return jax.jit(pose)


def _frame_body(hand: Hand, frame: str) -> int:
    """The body whose frame ``frame`` ("palm" or "object") names; a ValueError otherwise."""
    if frame not in ("palm", "object"):
        raise ValueError(f"frame {frame!r} must be 'world', 'palm' or 'object'")
    body = hand.palm_body_id if frame == "palm" else hand.object_body_id
    if body is None:
        what = "palm" if frame == "palm" else "free object"
        raise ValueError(f"frame={frame!r} needs a model with a {what} body")
    return body


def solve_ik(
    hand: Hand,
    targets: ArrayLike,
    *,
    frame: str = "world",
    q_init: ArrayLike | None = None,
    iterations: int = 60,
    damping: float = 1e-2,
    qpos: ArrayLike | None = None,
    backend: str = "mjx",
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
      backend: ``"mjx"`` (one jitted program, JAX arrays) or ``"mujoco"`` (C
        MuJoCo, float64 NumPy arrays; see the module doc).

    Returns:
      :class:`IKResult` with the residual distance per target; reachable
      targets are reached to well under 1 mm.
    """
    if backend not in ("mjx", "mujoco"):
        raise ValueError(f"backend = {backend!r} must be 'mjx' or 'mujoco'")
    iterations = _checks.integer("iterations", iterations)
    if _validate.is_concrete(damping):
        _checks.real("damping", damping, above=0.0, unit="m")
    if _validate.is_concrete(targets, q_init):
        _validate.check_finite("targets", np.asarray(targets))
        if q_init is not None:
            _validate.check_finite("q_init", np.asarray(q_init))
    if q_init is not None and np.shape(q_init)[-1:] != (hand.num_joints,):
        raise ValueError(
            f"q_init has shape {np.shape(q_init)}; expected (..., {hand.num_joints}), one angle "
            "per actuated joint"
        )
    if qpos is not None:
        nq = hand.mj_model.nq
        if np.shape(qpos) != (nq,):
            raise ValueError(f"qpos has shape {np.shape(qpos)}; expected ({nq},), the model's nq")
        if _validate.is_concrete(qpos):
            _validate.check_finite("qpos", np.asarray(qpos))
    if backend == "mujoco":
        return _solve_mujoco(hand, targets, frame, q_init, iterations, damping, qpos)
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
    # All on the model's device, committed: jit compiles again for arguments that are
    # committed (as to_world's result is) where the last call's were not.
    device = _model_device(hand)
    with jax.numpy_rank_promotion("allow"):  # MJX relies on implicit rank promotion
        flat = solve(
            hand.mjx_model(),
            *jax.device_put(
                (
                    targets.reshape(-1, *targets.shape[-2:]),
                    q_init.reshape(-1, hand.num_joints),
                    base,
                    jnp.asarray(damping, targets.dtype),
                ),
                device,
            ),
        )
    batch = targets.shape[:-2]
    return IKResult(*(x.reshape(*batch, *x.shape[1:]) for x in flat))


def _joint_chain(hand: Hand) -> tuple[np.ndarray, np.ndarray]:
    """The one-dof joints (hinge, slide) the actuated joints move, directly or as coupled
    followers, and ``d qpos / d q`` of their coordinates: ``(joints (n,), chain (n, J))``."""
    m = hand.mj_model
    J = hand.num_joints
    chain = np.zeros((m.nq, J))
    chain[hand.qpos_ids, np.arange(J)] = 1.0
    for target, source, gain in hand.coupled:
        chain[target] = gain * chain[source]
    moved = np.flatnonzero(np.any(chain, axis=1))
    joint_of = {int(m.jnt_qposadr[j]): j for j in range(m.njnt)}
    joints = np.array([joint_of[int(a)] for a in moved], dtype=int)
    return joints, chain[moved]


def fingertip_jacobian(hand: Hand):
    """``(model, q (J,), base (nq,)) -> (positions (3F,), Jacobian (3F, J))``: the
    fingertip sites at actuated angles ``q`` and their derivative, from one MJX
    kinematics pass: each hinge moves a point by ``axis x (point - anchor)``, each
    slide along its axis (as ``mj_jacSite``), coupled joints through their gains.
    Unbatched and unjitted; exact, and cheaper to trace and compile than ``jacfwd``."""
    m = hand.mj_model
    joints, chain = _joint_chain(hand)
    hinge = m.jnt_type[joints] == mujoco.mjtJoint.mjJNT_HINGE  # else slide (one-dof)
    # moves[f, k]: joint k's body is fingertip f's site's body or one of its ancestors.
    moves = np.zeros((hand.num_fingertips, len(joints)), bool)
    for f, site in enumerate(hand.fingertip_site_ids):
        body = int(m.site_bodyid[site])
        while body > 0:
            moves[f] |= m.jnt_bodyid[joints] == body
            body = int(m.body_parentid[body])

    def kinematics(model, q, base):
        data = _start_kinematics(hand, model, hand.full_qpos(q, base))
        tips = data.site_xpos[hand.fingertip_site_ids]  # (F, 3)
        axis, anchor = data.xaxis[joints], data.xanchor[joints]  # (n, 3)
        turn = jnp.cross(axis[None], tips[:, None] - anchor[None])  # (F, n, 3)
        columns = jnp.where(hinge[None, :, None], turn, axis[None])
        columns = jnp.where(moves[..., None], columns, 0.0)
        jac = jnp.einsum("fnk,nj->fkj", columns, jnp.asarray(chain, tips.dtype))
        return tips.reshape(-1), jac.reshape(-1, hand.num_joints)

    return kinematics


@functools.lru_cache(maxsize=32)
def _solver(hand: Hand, iterations: int):
    """The jitted batched solver for one hand (cached: the hand is hashed by identity)."""
    lower = jnp.asarray(hand.joint_ranges[:, 0])
    upper = jnp.asarray(hand.joint_ranges[:, 1])
    kinematics = fingertip_jacobian(hand)

    def one(model, target, q, base, damping):
        target = target.reshape(-1)

        def iterate(carry, _):
            # The carry holds q's positions and Jacobian: one kinematics pass per iteration
            # (the candidate's), whose result is the next iteration's when it is accepted.
            q, lam, reached, jac = carry
            e = target - reached
            normal = jac.T @ jac + jnp.square(lam) * jnp.eye(q.shape[0], dtype=q.dtype)
            step = jnp.linalg.solve(normal, jac.T @ e)
            candidate = jnp.clip(q + step, lower, upper)
            at, jac_at = kinematics(model, candidate, base)
            better = jnp.sum(jnp.square(target - at)) < jnp.sum(jnp.square(e))
            # Accept and relax the damping, or reject and raise it (Levenberg-Marquardt).
            q, reached, jac = (
                jnp.where(better, new, old)
                for new, old in ((candidate, q), (at, reached), (jac_at, jac))
            )
            lam = jnp.where(better, lam * 0.5, lam * 4.0)
            return (q, jnp.clip(lam, 1e-6, 10.0), reached, jac), None

        q = jnp.clip(q, lower, upper)
        (q, _, reached, _), _ = jax.lax.scan(
            iterate, (q, damping, *kinematics(model, q, base)), None, length=iterations
        )
        reached = reached.reshape(-1, 3)
        return q, jnp.linalg.norm(target.reshape(-1, 3) - reached, axis=-1), reached

    return jax.jit(jax.vmap(one, in_axes=(None, 0, 0, None, None)))


def _solve_mujoco(hand, targets, frame, q_init, iterations, damping, qpos) -> IKResult:
    """:func:`solve_ik`'s iterations in C MuJoCo, element by element (float64)."""
    m = hand.mj_model
    d = _start_mjdata(hand)  # the mocap bodies at the start pose, as the MJX path
    base = np.array(hand.qpos0 if qpos is None else qpos, np.float64)
    targets = np.asarray(targets, np.float64)
    if frame != "world":
        body = _frame_body(hand, frame)
        d.qpos[:] = base
        mujoco.mj_kinematics(m, d)
        targets = d.xpos[body] + np.einsum("ij,...fj->...fi", d.xmat[body].reshape(3, 3), targets)
    F, J = hand.num_fingertips, hand.num_joints
    if targets.shape[-2:] != (F, 3):
        raise ValueError(
            f"targets must have shape (..., F, 3) with F = {F} fingertips "
            f"({', '.join(hand.fingertip_names)}); got {targets.shape}"
        )
    batch = targets.shape[:-2]
    start = base[hand.qpos_ids] if q_init is None else np.asarray(q_init, np.float64)
    start = np.broadcast_to(start, (*batch, J)).reshape(-1, J)
    lower, upper = np.asarray(hand.joint_ranges, np.float64).T
    sites = np.asarray(hand.fingertip_site_ids)
    # d qpos / d q: the actuated joints, and coupled joints following their sources.
    joints, chain = _joint_chain(hand)
    dofs = m.jnt_dofadr[joints]
    jacp = np.zeros((3, m.nv))

    def positions(q):
        d.qpos[:] = base
        d.qpos[hand.qpos_ids] = q
        hand.follow_couplings(d.qpos)
        mujoco.mj_kinematics(m, d)
        return d.site_xpos[sites].copy()

    def jacobian():  # (3F, J) at the configuration positions() last set
        mujoco.mj_comPos(m, d)
        rows = []
        for site in sites:
            mujoco.mj_jacSite(m, d, jacp, None, int(site))
            rows.append(jacp[:, dofs] @ chain)
        return np.concatenate(rows)

    solved, residual, reached = [], [], []
    for target, q in zip(targets.reshape(-1, F, 3), start, strict=True):
        q, lam = np.clip(q, lower, upper), float(damping)
        for _ in range(iterations):
            e = (target - positions(q)).reshape(-1)
            jac = jacobian()
            step = np.linalg.solve(jac.T @ jac + lam**2 * np.eye(J), jac.T @ e)
            candidate = np.clip(q + step, lower, upper)
            better = np.sum(np.square(target - positions(candidate))) < np.sum(np.square(e))
            q = candidate if better else q  # Levenberg-Marquardt, as solve_ik
            lam = float(np.clip(lam * 0.5 if better else lam * 4.0, 1e-6, 10.0))
        at = positions(q)
        solved.append(q)
        residual.append(np.linalg.norm(target - at, axis=-1))
        reached.append(at)
    return IKResult(
        np.reshape(solved, (*batch, J)),
        np.reshape(residual, (*batch, F)),
        np.reshape(reached, (*batch, F, 3)),
    )
