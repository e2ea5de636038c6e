"""Batched rollouts of LSPB plans in MJX: a control loop over physics substeps.

Every control tick (period ``ctrl_dt``) takes the reference ``q_ref`` (and
``qd_ref``) from the plan through the real-time generator
(:func:`lspb_jax.realtime_step`), writes it to the position actuators, and runs
``ctrl_dt / timestep`` physics substeps; ``lax.scan`` over ticks outside,
``vmap`` over the batch inside (``scan(vmap(step))``), one jit. Outputs are
recorded every ``stride`` ticks, so memory is ``O(ticks / stride)``.

A batch element whose state turns non-finite or whose joint speeds run away is
*diverged*: from then on its state is frozen at the last good one (the other
elements never see it), and its gradient is cut (zero), never NaN.

Dimensions: ``...`` the plan's batch, ``K`` recorded frames, ``J`` actuated
joints, ``F`` fingertips.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from jax.typing import ArrayLike

import lspb_jax
from lspb_jax.realtime import advance
from mjx_hand import control
from mjx_hand import differentiable as _differentiable
from mjx_hand.model import Hand, mjx
from mjx_hand.objects import Objects, batched_model, check_variants, model_axes


class Rollout(NamedTuple):
    """Recorded rollout signals, every ``stride`` control ticks."""

    time: jax.Array
    """(K,) time of each frame [s] (end of the recorded tick)."""
    q: jax.Array
    """(..., K, J) actuated joint positions [rad]."""
    qd: jax.Array
    """(..., K, J) actuated joint velocities [rad/s]."""
    q_ref: jax.Array
    """(..., K, J) the plan's reference at the tick [rad]."""
    fingertips: jax.Array
    """(..., K, F, 3) fingertip site positions [m]."""
    object_pos: jax.Array
    """(..., K, 3) object position [m] (zeros without an object)."""
    object_quat: jax.Array
    """(..., K, 4) object orientation, (w, x, y, z)."""
    palm_pos: jax.Array
    """(..., K, 3) palm body position [m]."""
    contact_force: jax.Array
    """(..., K, F) normal force between each fingertip and the object [N]."""
    tracking_error: jax.Array
    """(..., K) max over joints of |q - q_ref| [rad]."""
    effort: jax.Array
    """(..., K) sum of squared actuator forces [N^2 m^2]."""
    diverged: jax.Array
    """(...,) bool: the element's state became non-finite or ran away."""


def rollout(
    hand: Hand,
    plan: lspb_jax.Plan,
    *,
    ctrl_dt: float = 0.01,
    horizon: float | None = None,
    stride: int = 1,
    velocity_feedforward: bool = False,
    lift_height: float = 0.0,
    lift_start: float | None = None,
    lift_duration: float = 0.5,
    remat: bool | None = None,
    differentiable: bool = False,
    max_speed: float = 100.0,
    qpos: jax.Array | None = None,
    objects: Objects | None = None,
    planned_lift: bool = False,
    contact_softening: ArrayLike = 1.0,
) -> Rollout:
    """Roll out a batch of plans on the hand.

    Args:
      hand: the :class:`~mjx_hand.Hand`.
      plan: a :class:`lspb_jax.Plan` over the hand's ``J`` actuated joints,
        batch shape ``(...)``.
      ctrl_dt: control period [s], a multiple of the model's timestep.
      horizon: simulated time [s]; default the longest plan plus the lift.
      stride: record every ``stride`` ticks (static).
      velocity_feedforward: also feed ``qd_ref`` forward: position actuators
        with damping ``kv`` get ``ctrl = q_ref + (kv / kp) qd_ref``, so their
        force is ``kp (q_ref - q) + kv (qd_ref - qd)``.
      lift_height: lift the palm (a mocap body) by this much [m] ...
      lift_start: ... starting at this time [s] (default: when each element's own
        plan ends; the horizon then fits the longest) ...
      lift_duration: ... over this long [s], with a smooth (LSPB) profile.
      remat: rematerialize each recorded frame's ticks in the backward pass
        (``jax.checkpoint``): memory for gradients through long horizons.
        Default: on when ``differentiable``.
      differentiable: use the fixed-iteration, reverse-differentiable solver
        (:mod:`mjx_hand.differentiable`); needed for ``jax.grad`` through the
        rollout when the model's solver runs more than one iteration. The
        forward result is the same.
      max_speed: joint speed [rad/s or m/s] above which an element is diverged.
      qpos: (nq,) initial configuration (default the model's; the actuated
        joints start at the plan's first point).
      objects: object variants (:mod:`mjx_hand.objects`), ``M`` of them, ``M``
        dividing the batch's size: flat element ``b`` runs on the model with
        variant ``b % M``, from :func:`~mjx_hand.objects.start_qpos` (the hand's start, keyframe 0 if any, with the variant's object).
      planned_lift: the plan has ``J + 1`` coordinates, the last the palm's
        rise [m] above its initial height (the palm must be a mocap body),
        sent every tick like the joints' references; ``lift_height`` is 0.
      contact_softening: ``k >= 1`` makes every contact softer
        (:func:`soften_contacts`: time constant ``x k``); 1 is the model as
        it is. A traced value does not recompile: an optimizer can anneal it
        to 1 (:func:`mjx_hand.search.gradient_descent`'s ``softening``).

    Returns:
      :class:`Rollout`.

    Raises:
      ValueError: on a ``contact_softening`` that is not > 0.
    """
    control.check_plan(hand, plan.num_joints, planned_lift)
    if not isinstance(contact_softening, jax.core.Tracer):
        if not np.all(np.asarray(contact_softening) > 0) or np.ndim(contact_softening):
            raise ValueError(
                f"contact_softening must be a scalar > 0 (1: the model as it is); "
                f"got {contact_softening!r}"
            )
    traced = isinstance(plan.duration, jax.core.Tracer)
    if not isinstance(plan.points, jax.core.Tracer):
        control.check_points(hand, plan.points)
    config = control.make_config(
        hand,
        None if traced else float(np.max(np.asarray(plan.duration))),
        ctrl_dt=ctrl_dt,
        horizon=horizon,
        stride=stride,
        velocity_feedforward=velocity_feedforward,
        lift_height=lift_height,
        lift_start=lift_start,
        lift_duration=lift_duration,
        remat=remat,
        differentiable=differentiable,
        max_speed=max_speed,
        planned_lift=planned_lift,
    )
    _check_moved_mocap_parent(hand, config)
    batch = plan.batch_shape
    flat = jax.tree.map(lambda x: x.reshape(-1, *x.shape[len(batch) :]), plan)
    if objects is None:
        model, batched = hand.mjx_model(), None
        base = jnp.asarray(hand.qpos0 if qpos is None else qpos)
    else:
        count = int(np.prod(batch, dtype=int))
        check_variants(objects, count)
        if qpos is not None:
            raise ValueError("pass qpos or objects, not both (each variant has its own qpos0)")
        variants = batched_model(hand, objects)
        repeats = count // objects.count
        leaves = jax.tree.leaves(variants.model)
        for i in variants.batched:
            leaves[i] = jnp.tile(leaves[i], (repeats,) + (1,) * (leaves[i].ndim - 1))
        model = jax.tree.unflatten(jax.tree.structure(variants.model), leaves)
        batched = variants.batched
        base = jnp.asarray(np.tile(variants.qpos0, (repeats, 1)), flat.points.dtype)
    # MJX relies on implicit rank promotion; allow it whatever the caller's setting.
    with jax.numpy_rank_promotion("allow"):
        softening = jnp.asarray(contact_softening, flat.points.dtype)
        out = _compiled(hand, config, batched)(model, flat, base, softening)
    time, rest = out[0], out[1:]
    rest = [x.reshape(*batch, *x.shape[1:]) for x in rest]
    return Rollout(time, *rest)


@functools.lru_cache(maxsize=16)
def _compiled(hand: Hand, config: control.Config, batched: tuple[int, ...] | None = None):
    """One jitted batched rollout per hand, configuration and object batching
    (``batched``: the model's per-element leaves, None: one model and qpos for all)."""
    gains = control.position_gains(hand)
    physics_step = _differentiable.step if config.differentiable else mjx.step
    palm_mocap = hand.palm_mocap_id
    object_qpos = hand.object_qpos_address
    fingertip_bodies = np.asarray(hand.fingertip_body_ids)  # NumPy: _compiled may run under a trace
    object_body = -1 if hand.object_body_id is None else hand.object_body_id
    J = hand.num_joints

    # The scans run outside and vmap inside (scan(vmap(step))): every carry is batched
    # from the start, so JAX batches each scan's body once instead of once more per
    # carry that vmap finds batched only after a pass (its fixpoint, nested four
    # scans deep: frames, ticks, substeps, the solver's iterations). The gripper's
    # float64 grasp-cost value_and_grad (2-core CPU, jax 0.10.2): traced in 46 s
    # against 66 s with vmap outside, the same values and gradients bitwise.
    # No forward pass at the start: a step begins with one, computed from qpos, qvel,
    # ctrl, mocap and the warm start alone, so it would not change a bit of the result
    # (checked bitwise on the gripper and the default hand, values and float64
    # gradients). It saves one forward pass per rollout, not compile time: the default
    # hand's rollout compiled in 18.4-18.7 s with it and 19.0-20.7 s without (2-core
    # CPU, XLA -O0, alternating runs), the traced MJX functions being shared.
    def start(model, plan, base):
        data = mjx.make_data(model)
        qpos = hand.full_qpos(plan.points[0, :J], base)
        # Keyframe 0's controls (unplanned actuators hold them) and mocap pose, as in C MuJoCo.
        ctrl = (
            jnp.asarray(hand.ctrl0, data.ctrl.dtype).at[hand.actuator_ids].set(plan.points[0, :J])
        )
        if model.nmocap:
            data = data.replace(
                mocap_pos=jnp.asarray(hand.mocap_pos0, data.mocap_pos.dtype),
                mocap_quat=jnp.asarray(hand.mocap_quat0, data.mocap_quat.dtype),
            )
        data = data.replace(qpos=qpos, ctrl=ctrl)
        return data, lspb_jax.realtime_init(plan)

    def reference(plan, state, ctrl, mocap0, time):
        sample, state = advance(plan, state, time)
        q_ref, qd_ref = sample.q[:J], sample.qd[:J]
        target = control.actuator_target(q_ref, qd_ref, gains, config.velocity_feedforward)
        ctrl = ctrl.at[hand.actuator_ids].set(target)
        if config.planned_lift:
            mocap = mocap0.at[palm_mocap, 2].add(sample.q[J])
        elif palm_mocap is not None and config.lift_height:
            mocap = mocap0.at[palm_mocap, 2].add(control.lift(time, config, plan.duration))
        else:
            mocap = mocap0
        return ctrl, mocap, state, q_ref

    def record(model, data, q_ref):
        return _record(hand, model, data, q_ref, fingertip_bodies, object_body, object_qpos)

    def run(model, plan, base, softening):
        model = soften_contacts(model, softening)
        time = (jnp.arange(config.num_ticks // config.stride) + 1) * config.stride * config.ctrl_dt
        if batched is None:
            axes = (None, 0, None)
        else:
            axes = (model_axes(model, batched), 0, 0)
        model_axis = axes[0]
        data, state = jax.vmap(start, in_axes=axes)(model, plan, base)
        mocap0 = data.mocap_pos
        references = jax.vmap(reference, in_axes=(0, 0, 0, 0, None))
        physics_step_batch = jax.vmap(physics_step, in_axes=(model_axis, 0))
        records = jax.vmap(record, in_axes=(model_axis, 0, 0))

        def physics(d, _):
            return physics_step_batch(model, d), None

        def tick(carry, index):
            data, state, diverged = carry
            ctrl, mocap, state, q_ref = references(
                plan, state, data.ctrl, mocap0, index * config.ctrl_dt
            )
            # Cotangents that come back non-finite from a diverging step stop here.
            new = _finite_cotangent(data.replace(ctrl=ctrl, mocap_pos=mocap))
            new, _ = jax.lax.scan(physics, new, None, length=config.substeps)
            finite = jnp.all(jnp.isfinite(new.qpos), -1) & jnp.all(jnp.isfinite(new.qvel), -1)
            diverged = diverged | ~finite | (jnp.max(jnp.abs(new.qvel), -1) > config.max_speed)
            # Freeze a diverged element at its last good state; cut its gradient.
            data = jax.tree.map(
                lambda n, o: jnp.where(
                    diverged.reshape(-1, *(1,) * (n.ndim - 1)), jax.lax.stop_gradient(o), n
                ),
                new,
                data,
            )
            return (data, state, diverged), q_ref

        def frame(carry, indices):
            carry, q_ref = jax.lax.scan(tick, carry, indices)
            return carry, records(model, carry[0], q_ref[-1])

        if config.remat:
            frame = jax.checkpoint(frame)
        indices = jnp.arange(config.num_ticks).reshape(-1, config.stride)
        carry = (data, state, jnp.zeros(plan.duration.shape, bool))
        (data, state, diverged), out = jax.lax.scan(frame, carry, indices)
        # (K, B, ...) frames first from the scan -> (B, K, ...)
        return (time, *(jnp.swapaxes(x, 0, 1) for x in out), diverged)

    return jax.jit(run)


def soften_contacts(model: mjx.Model, factor: ArrayLike) -> mjx.Model:
    """``model`` with every contact ``factor`` times softer: each geom's and explicit pair's
    ``solref`` time constant times ``factor`` (damping ratio kept), or, for a ``solref``
    given directly as ``(-stiffness, -damping)``, the stiffness over ``factor^2`` and the
    damping over ``factor`` (the same change of a mass-spring-damper's time constant).
    ``factor`` 1 returns the same values bitwise."""
    factor = jnp.asarray(factor)

    def soften(solref):  # (..., 2)
        shape = (1,) * (solref.ndim - 1) + (2,)
        timeconst = jnp.stack([factor, jnp.ones_like(factor)]).reshape(shape)
        direct = 1.0 / jnp.stack([jnp.square(factor), factor]).reshape(shape)
        scale = jnp.where(solref[..., :1] > 0, timeconst, direct)
        return solref * scale.astype(solref.dtype)

    return model.replace(
        geom_solref=soften(model.geom_solref), pair_solref=soften(model.pair_solref)
    )


def _check_moved_mocap_parent(hand: Hand, config: control.Config) -> None:
    """A ValueError where the palm is a mocap body the fingers hang from and it moves
    from the model's pose (keyframe 0's mocap pose, or a lift): MJX places mocap bodies
    after its pass over the kinematic tree, so their children would stay behind (C
    MuJoCo moves them; weld a free-floating hand to the mocap body instead)."""
    if hand.palm_mocap_id is None:
        return
    m = hand.mj_model
    palm = int(np.flatnonzero(m.body_mocapid == hand.palm_mocap_id)[0])
    carries = any(
        _is_ancestor(m, palm, int(m.jnt_bodyid[m.actuator_trnid[a, 0]])) for a in hand.actuator_ids
    )
    moved = (
        config.lift_height > 0
        or config.planned_lift
        or not np.array_equal(hand.mocap_pos0[hand.palm_mocap_id], m.body_pos[palm])
        or not np.array_equal(hand.mocap_quat0[hand.palm_mocap_id], m.body_quat[palm])
    )
    if carries and moved:
        name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, palm)
        raise ValueError(
            f"the palm {name!r} is a mocap body that the fingers hang from, and it moves (a lift "
            "or keyframe 0's mocap pose): MJX leaves a mocap body's children at the model's "
            "pose. Give the hand a free joint welded to the mocap body (mjx_hand.scene(..., "
            'mount="mocap") does), or use backend="mujoco" for forward runs'
        )


def _is_ancestor(m, ancestor: int, body: int) -> bool:
    while body > 0:
        if body == ancestor:
            return True
        body = int(m.body_parentid[body])
    return False


def _record(hand, model, data, q_ref, fingertip_bodies, object_body, object_qpos):
    q = data.qpos[hand.qpos_ids]
    qd = data.qvel[hand.dof_ids]
    if object_qpos is None:
        object_pos, object_quat = jnp.zeros(3), jnp.array([1.0, 0.0, 0.0, 0.0])
    else:
        object_pos = data.qpos[object_qpos : object_qpos + 3]
        object_quat = data.qpos[object_qpos + 3 : object_qpos + 7]
    force = fingertip_contact_forces(hand, model, data, fingertip_bodies, object_body)
    effort = jnp.sum(jnp.square(data.actuator_force))
    return (
        q,
        qd,
        q_ref,
        data.site_xpos[hand.fingertip_site_ids],
        object_pos,
        object_quat,
        data.xpos[hand.palm_body_id],
        force,
        jnp.max(jnp.abs(q - q_ref)),
        effort,
    )


def fingertip_contact_forces(hand: Hand, model, data, fingertip_bodies, object_body) -> jax.Array:
    """(F,) normal contact force [N] between each fingertip and the object: every contact
    between a geom of the fingertip body's rigid part (the bodies welded to it, MuJoCo's
    ``body_weldid``) and one of the object's (its body and the bodies welded to it)."""
    contact = data._impl.contact
    efc_force = data._impl.efc_force
    if contact.dist.shape[0] == 0 or object_body < 0:
        return jnp.zeros(len(hand.fingertip_names))
    dim = np.asarray(contact.dim)
    address = np.asarray(contact.efc_address)
    pyramidal = hand.mj_model.opt.cone == 0
    normals = []
    for c in range(len(dim)):
        if address[c] < 0:
            normals.append(jnp.zeros(()))
            continue
        rows = 2 * (int(dim[c]) - 1) if (pyramidal and dim[c] > 1) else 1
        normals.append(jnp.sum(efc_force[address[c] : address[c] + rows]))
    normal = jnp.stack(normals)  # (ncon,)
    weld = np.asarray(hand.mj_model.body_weldid)
    bodies = jnp.asarray(weld[hand.mj_model.geom_bodyid])[contact.geom]  # (ncon, 2) rigid parts
    active = contact.dist <= contact.includemargin
    obj, tips = weld[object_body], weld[fingertip_bodies]
    touches_object = (bodies[:, 0] == obj) | (bodies[:, 1] == obj)
    on_tip = (bodies[:, :1] == tips[None, :]) | (bodies[:, 1:] == tips[None, :])  # (ncon, F)
    weight = (active & touches_object)[:, None] & on_tip
    return jnp.sum(jnp.where(weight, normal[:, None], 0.0), axis=0)


@jax.custom_vjp
def _finite_cotangent(tree):
    """Identity; in reverse mode, non-finite cotangents become zero."""
    return tree


def _finite_cotangent_fwd(tree):
    return tree, None


def _finite_cotangent_bwd(_, cotangent):
    clean = jax.tree.map(
        lambda g: jnp.where(jnp.isfinite(g), g, 0.0) if jnp.issubdtype(g.dtype, jnp.inexact) else g,
        cotangent,
    )
    return (clean,)


_finite_cotangent.defvjp(_finite_cotangent_fwd, _finite_cotangent_bwd)
