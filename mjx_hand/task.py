"""The default grasp task: from the pre-grasp pose, via an approach pose, to a grasp.

Fingertip targets lie on the object's surface, each on the horizontal ray
from the object's centre (its geom's, which may sit off the body's origin)
towards the finger's root (the finger's first body below the hand's common
base; at the start pose, the mocap bodies at keyframe 0's pose), a small
``press`` depth inside the surface along that ray (so the closed fingers push
on it): a sphere's radius minus ``press``; for a box, a cylinder or another
shape, the ray's hit on the geom in its own pose, less ``press`` (on a face
the ray meets at an angle, the depth normal to it is ``press`` times the
cosine). Where two such rays are closer than the fingertips'
width plus ``gap`` on the object (fingers side by side, as on four-finger
hands), they are spread apart around the object until they are not (or, for
many fingers, evenly). The via points come from inverse kinematics (C
MuJoCo's, :func:`mjx_hand.solve_ik`, so a task costs no compile): the
pre-grasp joint angles, an approach pose with the fingertips ``standoff``
outside their targets, and the grasp pose.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import mujoco
import numpy as np

import lspb_jax
from lspb_jax import _validate
from mjx_hand import _checks
from mjx_hand.ik import solve_ik
from mjx_hand.model import Hand, _common_root, compile_spec
from mjx_hand.objects import Objects, check_objects, edit_spec, start_qpos


class Task(NamedTuple):
    points: np.ndarray
    """(n, J) via points [rad]: pre-grasp, approach, grasp (:func:`pick_task`: then the
    lifted grasp, with the palm's rise [m] as one more coordinate)."""
    durations: np.ndarray
    """(n-1,) segment durations [s]."""
    accels: np.ndarray
    """(n, J) blend accelerations [rad/s^2] (feasible: twice the sufficient bounds, plus 1)."""
    targets: np.ndarray
    """(F, 3) fingertip targets on the object, world frame [m]."""
    residual: np.ndarray
    """(2, F) IK residuals of the approach and grasp poses [m]."""


def _check_durations(durations, count: int) -> tuple:
    """``durations`` as a tuple of ``count`` finite positive floats; a ValueError otherwise."""
    values = np.asarray(durations, np.float64)
    if values.shape != (count,):
        raise ValueError(
            f"durations = {durations}: expected {count} segment durations [s], got shape "
            f"{values.shape}"
        )
    _validate.check_finite("durations", values)
    _validate.check_positive("durations", values, "a segment duration [s]")
    return tuple(float(x) for x in values)


def default_task(
    hand: Hand,
    *,
    press: float = 0.002,
    standoff: float = 0.012,
    durations: tuple[float, float] = (0.4, 0.3),
    gap: float = 0.01,
) -> Task:
    """The default grasp of ``hand``'s object (see the module docstring)."""
    durations = _check_durations(durations, 2)
    press = _checks.real("press", press, unit="m")
    standoff = _checks.real("standoff", standoff, unit="m")
    gap = _checks.real("gap", gap, at_least=0.0, unit="m")
    if hand.object_body_id is None:
        raise ValueError("default_task needs a model with a free object body")
    m = hand.mj_model
    geoms = np.flatnonzero(m.geom_bodyid == hand.object_body_id)
    if not len(geoms):
        raise ValueError("default_task needs an object body with a geom (its shape to grasp)")
    # The object's geom: its body's only one (mjx_hand.objects.object_geom, as the cost's
    # reach term), else its first.
    geom = int(geoms[0])
    d = mujoco.MjData(m)
    d.qpos[:] = hand.qpos0
    # The start pose of the mocap bodies (keyframe 0's, as rollouts and solve_ik use).
    d.mocap_pos[:], d.mocap_quat[:] = hand.mocap_pos0, hand.mocap_quat0
    mujoco.mj_forward(m, d)
    centre = d.geom_xpos[geom].copy()  # the geom's centre, which may sit off its body's origin
    radius = float(m.geom_size[geom, 0])  # sphere/cylinder radius, box half-size in x
    start_q = hand.qpos0[hand.qpos_ids]
    direction = _finger_roots(m, d, hand) - centre
    direction[:, 2] = 0.0
    length = np.linalg.norm(direction, axis=1, keepdims=True)
    if np.any(length < 1e-9):
        f = int(np.flatnonzero(length[:, 0] < 1e-9)[0])
        raise ValueError(
            f"fingertip {hand.fingertip_names[f]!r}: its finger's root is straight above or below "
            "the object's centre, so there is no side to grasp it from"
        )
    direction /= length
    widths = np.array([_fingertip_width(m, hand, f) for f in range(hand.num_fingertips)])
    direction = _spread(direction, (widths + gap) / max(radius - press, 1e-6))
    surface = _surface_distance(m, d, geom, centre, direction)[:, None]  # (F, 1)
    if not press < surface.min():
        raise ValueError(
            f"press = {press} m must be less than the object's depth {surface.min()} m along "
            "a finger's direction (the target would pass through its centre)"
        )
    grasp = centre + (surface - press) * direction
    approach = centre + (surface + standoff) * direction
    solved = solve_ik(
        hand, np.stack([approach, grasp]), q_init=np.stack([start_q, start_q]), iterations=100,
        backend="mujoco",
    )  # fmt: skip
    points = np.concatenate([start_q[None], np.asarray(solved.q)]).astype(np.float32)
    durations = np.asarray(durations, np.float32)
    accels = 2.0 * np.asarray(lspb_jax.accel_bounds(points, durations)) + 1.0
    return Task(points, durations, accels.astype(np.float32), grasp, np.asarray(solved.residual))


def _surface_distance(m, d, geom: int, centre: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """(F,) how far the geom's surface is from ``centre`` along each unit ``direction``: a
    sphere's radius, or (a box, a cylinder, any other shape, in its own pose) a ray cast back
    towards the centre from outside."""
    if m.geom_type[geom] == int(mujoco.mjtGeom.mjGEOM_SPHERE):
        return np.full(len(direction), float(m.geom_size[geom, 0]))
    far = 1.0 + 2.0 * float(m.geom_rbound[geom])  # outside the geom
    pos, mat, size = d.geom_xpos[geom], d.geom_xmat[geom], m.geom_size[geom]
    hits = [
        mujoco.mju_rayGeom(pos, mat, size, centre + far * u, -u, int(m.geom_type[geom]))
        for u in direction
    ]
    if min(hits) < 0:
        raise ValueError("default_task: a ray from a finger's side misses the object's geom")
    return far - np.array(hits)


def _finger_roots(m: mujoco.MjModel, d: mujoco.MjData, hand: Hand) -> np.ndarray:
    """(F, 3) where each finger starts: the fingertip's ancestor just below the fingertips'
    common root body, or the fingertip site itself where it is on that body (one fingertip,
    or one on the palm)."""
    base = _common_root(m, [int(b) for b in hand.fingertip_body_ids])
    roots = []
    for body, site in zip(hand.fingertip_body_ids, hand.fingertip_site_ids, strict=True):
        body = int(body)
        if body == base:
            roots.append(d.site_xpos[int(site)])
            continue
        while int(m.body_parentid[body]) != base:
            body = int(m.body_parentid[body])
        roots.append(d.xpos[body])
    return np.array(roots)


def _fingertip_width(m: mujoco.MjModel, hand: Hand, index: int) -> float:
    """Width [m] of the collision geom of fingertip ``index``'s body nearest its site."""
    body, site = int(hand.fingertip_body_ids[index]), int(hand.fingertip_site_ids[index])
    geoms = [
        g
        for g in range(m.ngeom)
        if m.geom_bodyid[g] == body and (m.geom_contype[g] or m.geom_conaffinity[g])
    ]
    if not geoms:
        return 0.0
    nearest = min(geoms, key=lambda g: np.linalg.norm(m.geom_pos[g] - m.site_pos[site]))
    size = m.geom_size[nearest]
    kind = int(m.geom_type[nearest])
    if kind in (int(mujoco.mjtGeom.mjGEOM_BOX), int(mujoco.mjtGeom.mjGEOM_ELLIPSOID)):
        return 2.0 * float(np.min(size))
    if kind == int(mujoco.mjtGeom.mjGEOM_MESH):  # its thinnest extent (in its own frame)
        return 2.0 * float(np.min(m.geom_aabb[nearest, 3:]))
    return 2.0 * float(size[0])  # a sphere's, capsule's or cylinder's radius


def _spread(direction: np.ndarray, min_angle: np.ndarray, iterations: int = 200) -> np.ndarray:
    """(F, 3) horizontal unit directions, pushed apart to ``min_angle (F,)`` [rad] of each other.

    Neighbours around the circle that are closer than the mean of their two
    minimum angles are each moved away from the other by half the shortfall;
    directions far enough apart are left as they are. If the minima cannot fit
    around the circle they are scaled down to fit.
    """
    count = len(direction)
    if count < 2:
        return direction
    angle = np.arctan2(direction[:, 1], direction[:, 0])
    need = np.asarray(min_angle, float)
    total = float(np.sum(need))
    if total > 2.0 * np.pi:
        need = need * (2.0 * np.pi / total)
    spread = False
    for _ in range(iterations):
        order = np.argsort(angle)
        moved = False
        for i in range(count):
            a, b = order[i], order[(i + 1) % count]
            gap = (angle[b] - angle[a]) % (2.0 * np.pi)
            if count == 2 and i == 1:
                break
            wanted = 0.5 * (need[a] + need[b])
            if gap < wanted - 1e-9:
                push = 0.5 * (wanted - gap)
                angle[a] -= push
                angle[b] += push
                moved = True
        if not moved:
            break
        spread = True
    if not spread:
        return direction  # far enough apart already: exactly as given
    return np.stack([np.cos(angle), np.sin(angle), np.zeros(count)], axis=1)


def pick_task(
    hand: Hand,
    *,
    lift_height: float = 0.06,
    durations: tuple[float, float, float] = (0.4, 0.3, 0.4),
    press: float = 0.008,
    standoff: float = 0.012,
    gap: float = 0.01,
) -> Task:
    """Pick and lift in one plan: :func:`default_task`'s three poses, then a lift segment.

    The plan has ``J + 1`` coordinates (for ``Objective(planned_lift=True)``):
    the hand's joints, and the palm's rise [m] above its start. Its four via
    points are pre-grasp, approach and grasp at rise 0, then the grasp pose
    at rise ``lift_height``; so the lift is an LSPB segment like the others,
    and its blend accelerations set how hard the held object is accelerated.
    ``press`` (deeper than :func:`default_task`'s, so that smaller objects of a
    randomized set are still squeezed) and the rest as in :func:`default_task`.
    """
    if hand.palm_mocap_id is None:
        raise ValueError(
            "pick_task lifts the palm, which must be a mocap body (mjx_hand.scene adds one)"
        )
    lift_height = _checks.real("lift_height", lift_height, above=0.0, unit="m")
    durations = _check_durations(durations, 3)
    grasp = default_task(
        hand, press=press, standoff=standoff, durations=tuple(durations[:2]), gap=gap
    )
    J = hand.num_joints
    points = np.zeros((4, J + 1), np.float32)
    points[:3, :J] = grasp.points
    points[3, :J] = grasp.points[2]
    points[3, J] = lift_height
    durations = np.asarray(durations, np.float32)
    accels = 2.0 * np.asarray(lspb_jax.accel_bounds(points, durations)) + 1.0
    return Task(points, durations, accels.astype(np.float32), grasp.targets, grasp.residual)


class Grasps(NamedTuple):
    """Each object variant's own grasp: a task solved for it as the hand perceives it
    (:func:`object_grasps`), for ``Objective(grasps=...)``.

    Dimensions: ``M`` variants, ``n`` via points, ``J`` planned coordinates, ``F``
    fingertips.
    """

    objects: Objects
    """The ``M`` variants as the hand meets them: with ``centre``, each one's offset is its
    offset minus the measured one, 0 when measured exactly (the palm is over the object
    where it was measured to lie, see :func:`object_grasps`)."""
    points: np.ndarray
    """(M, n, J) each variant's via points [rad] (and the palm's rise, as the task's)."""
    targets: np.ndarray
    """(M, F, 3) each variant's fingertip targets, world frame [m]."""
    residual: np.ndarray
    """(M, 2, F) the IK residuals of each variant's approach and grasp poses [m]."""


def object_grasps(
    hand: Hand,
    objects: Objects,
    *,
    perceived: Objects | None = None,
    task=None,
    centre: bool = True,
    **task_options,
) -> Grasps:
    """Each variant's grasp, planned for its object as perceived (its size and place).

    A real grasp is planned from a measured object; the hand's one task
    (:func:`pick_task`) is planned for the nominal object and misses most
    variants (BENCHMARKS.md section 12). Here ``task`` (default :func:`pick_task`,
    with ``task_options``) is solved again on each variant's model, at the start
    a rollout on it has (:func:`mjx_hand.objects.start_qpos`: the object resized
    about its lowest point, so it rests where it lay). What the hand does not
    perceive, the object's mass and friction, stays unknown to it.

    With ``centre`` (the default) the palm is over each object wherever it lies.
    That is computed as the object at offset 0 relative to the hand, which is the
    same physics only where the world is the same under a horizontal shift: the
    hand's world must hold horizontal planes only (a floor), else a ValueError.
    With ``centre=False`` each grasp reaches for its object from the palm's own
    place (the offsets stay).

    With ``perceived`` (``M`` variants: the same objects as measured, e.g. by
    :func:`mjx_hand.perceive`) each grasp is planned for the object's measured size
    and place, and met by the object as it is: with ``centre`` the palm is over
    the measured place, so the object lies at its offset minus the measured one.
    Only the measured sizes and offsets are used.

    Args:
      hand: the hand (with its spec: :meth:`Hand.load`).
      objects: ``M`` variants (:func:`mjx_hand.sample_objects`, held-out ones, ...).
      perceived: the variants as measured (default: ``objects``, measured exactly).
      task: ``(hand, **task_options) -> Task``, default :func:`pick_task`.
      centre: see above.

    Returns:
      :class:`Grasps`: the variants as met (offset 0 with ``centre`` and exact
      measurement), and their via points, targets and IK residuals (the residuals
      against the measured object; the first task's durations and accelerations are
      the caller's to choose: ``Objective(grasps=...)`` shares one setting).
    """
    check_objects(objects)
    if perceived is None:
        perceived = objects
    else:
        check_objects(perceived)
        if perceived.count != objects.count:
            raise ValueError(
                f"perceived has {perceived.count} variants and objects {objects.count}: "
                "perceived measures each of the objects, one for one"
            )
        # What the grasp does not see (mass, friction) is the object's own.
        perceived = objects._replace(radius_scale=perceived.radius_scale, offset=perceived.offset)
    if hand.spec is None:
        raise ValueError(
            "object_grasps compiles each variant from the hand's MjSpec, and this hand has "
            "none (made by Hand.from_model without spec=): load it with Hand.load(...)"
        )
    task = pick_task if task is None else task
    if centre:
        _check_shift_invariant(hand)
        measured = np.asarray(perceived.offset, np.float64)
        objects = objects._replace(offset=np.asarray(objects.offset, np.float64) - measured)
        perceived = perceived._replace(offset=np.zeros_like(measured))
    tasks = []
    for i in range(objects.count):
        spec = edit_spec(hand.spec.copy(), hand, perceived.take(slice(i, i + 1)))
        model = compile_spec(spec)
        if model.nkey:  # the hand's start is keyframe 0: move the object there as a rollout does
            model.key_qpos[0] = start_qpos(hand, model)
        # The same spec but the object's geom and body: every index of the hand holds.
        variant = dataclasses.replace(
            hand, mj_model=model, model=None, spec=spec, mjx_refusal="an object_grasps variant"
        )
        tasks.append(task(variant, **task_options))
    return Grasps(
        objects,
        np.stack([t.points for t in tasks]).astype(np.float32),
        np.stack([t.targets for t in tasks]).astype(np.float32),
        np.stack([t.residual for t in tasks]),
    )


def _check_shift_invariant(hand: Hand) -> None:
    """A ValueError unless every geom that can collide and is fixed to the world (or to a
    mocap body), the hand's own apart (they move with the palm), is a horizontal plane."""
    m = hand.mj_model
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)

    def in_hand(body: int) -> bool:
        while body > 0:
            if body == hand.palm_body_id:
                return True
            body = int(m.body_parentid[body])
        return False

    # Fixed: welded to the world, or to a mocap body other than the hand's (mocap bodies
    # are their own weld roots and do not move unless driven).
    weld = m.body_weldid[m.geom_bodyid]
    fixed = (weld == 0) | (m.body_mocapid[weld] >= 0)
    collides = (m.geom_contype != 0) | (m.geom_conaffinity != 0)
    for g in np.flatnonzero(fixed & collides):
        if in_hand(int(m.geom_bodyid[g])):
            continue
        normal = d.geom_xmat[g].reshape(3, 3)[:, 2]
        plane = m.geom_type[g] == int(mujoco.mjtGeom.mjGEOM_PLANE)
        if not (plane and abs(normal[2]) > 1.0 - 1e-9):
            name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, int(g)) or f"#{g}"
            raise ValueError(
                f"object_grasps(centre=True) puts the palm over each object by leaving it at "
                f"offset 0, the same physics only in a world of horizontal planes; geom "
                f"{name!r} ({mujoco.mjtGeom(int(m.geom_type[g])).name}) is fixed to the world: "
                "pass centre=False (grasp each object where it lies, from the palm's place)"
            )
