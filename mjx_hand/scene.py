"""A grasping scene around a bare hand: table, object, a mocap mount, placed palm-down.

:func:`scene` takes a hand model as its authors ship it (no object, no table,
a fixed or floating base) and builds, with ``mujoco.MjSpec``, the scene the
rest of the package needs. The hand's own spec is the parent, so its
options (integrator, cone, timestep...), compiler settings, defaults and mesh
folders stay as authored; the hand's root body is put in a *frame* that turns
and places it.

- **Placement.** The hand turns so that its *grasp axis* points down (world
  ``-z``) and its palm sits on the vertical line through the object's centre.
  The grasp axis, in the palm frame (the fingertip bodies' common root), is
  ``palm_normal`` if given, else the normal of the least-squares plane through
  the fingertips at rest, on the side the fingers close to (the fingertips'
  centroid with every joint at the middle of its range); with fewer than three
  fingertips or fingertips on a line, the direction from the palm's origin to
  that centroid. The palm's collision geoms end ``clearance`` above the
  object's top. ``hand_pos`` / ``hand_quat`` place the hand model's world
  frame instead.
- **Object.** A free body ``object`` (geom ``object_geom``): sphere, cylinder
  or box, resting on the table under the palm. The object and table have the
  embedded hand's contact parameters (solref 0.005, solimp 0.985/0.997).
- **Table.** A plane ``table`` at ``z = 0``. Contact filtering by collision
  bits: the table gets a bit no hand geom uses, the object every hand bit and
  the table's, so the hand touches the object but never the table.
- **Self-collision** off by default (``self_collision=False``), as on the
  embedded hand: each colliding hand geom's ``contype`` bits move to its
  ``conaffinity``, so hand geoms never collide with each other and still
  collide with the object. MJX allocates constraint rows for every geom pair
  that may collide, so a hand's self-collision pairs cost compile and run
  time in every rollout.
- **Mount.** ``mount="mocap"``: a mocap body ``mount`` at the hand root's pose
  and a weld ``hand_to_mount`` (the root gets a free joint ``hand_free`` if it
  has none), so moving the mocap body lifts the hand with real velocities (the
  palm can be lifted: ``rollout(..., lift_height=...)``). ``"fixed"``: the root
  is fixed to the world (a free joint it has is removed). ``None``: as authored.

Keyframes of the hand are kept: their joints and mocap bodies are carried to the
new layout by name.
"""

from __future__ import annotations

import mujoco
import numpy as np

from lspb_jax import _validate
from mjx_hand import _checks
from mjx_hand import fingertips as _fingertips
from mjx_hand.model import OBJECT_SHAPES, _common_root, compile_spec, read_spec

DEFAULT_OBJECT_SIZES = {"sphere": (0.04,), "cylinder": (0.035, 0.045), "box": (0.035, 0.035, 0.035)}
MOUNTS = ("mocap", "fixed", None)
# The table's and object's contact parameters: the embedded hand's (stiff, high
# impedance; see the comment in mjx_hand/assets/three_finger_hand.xml). MuJoCo
# mixes them with the hand geom's in each contact.
_SOLREF, _SOLIMP = [0.005, 1.0], [0.985, 0.997, 0.001, 0.5, 2.0]
_NAMES = {
    "body": ("object", "mount"),
    "geom": ("table", "object_geom"),
    "joint": ("object_free", "hand_free"),
    "equality": ("hand_to_mount",),
}


def scene(
    hand: str | mujoco.MjSpec,
    *,
    object: str | None = "sphere",  # noqa: A002 (the issue's name for it)
    object_size: float | tuple[float, ...] | None = None,
    object_mass: float = 0.1,
    object_friction: float = 1.0,
    table: bool = True,
    mount: str | None = "mocap",
    fingertips: tuple[str, ...] | None = None,
    palm_normal: tuple[float, float, float] | None = None,
    hand_pos: tuple[float, float, float] | None = None,
    hand_quat: tuple[float, float, float, float] | None = None,
    clearance: float = 0.01,
    self_collision: bool = False,
) -> mujoco.MjSpec:
    """A scene around ``hand`` for :meth:`mjx_hand.Hand.load` (see the module docstring).

    Args:
      hand: path to the hand's MJCF file (its mesh files beside it), an MJCF
        string, or a ``mujoco.MjSpec`` (copied).
      object: "sphere", "cylinder", "box", or None for no object.
      object_size: sphere radius; cylinder radius and half height; box half
        sizes [m] (default :data:`DEFAULT_OBJECT_SIZES`).
      object_mass: [kg]. object_friction: sliding friction coefficient.
      table: add the table.
      mount: "mocap", "fixed" or None.
      fingertips: the fingertips, by site, body or geom name (default: found
        as :mod:`mjx_hand.fingertips` says). A body or geom fingertip gets a site.
      palm_normal: (3,) the grasp axis in the palm frame (default inferred).
      hand_pos, hand_quat: (3,) [m] and (4,) (w, x, y, z): the frame the hand
        model's world is placed in; each replaces the inferred one.
      clearance: gap between the palm and the object's top [m].
      self_collision: keep the hand's collisions with itself as authored.

    Returns:
      The scene's ``mujoco.MjSpec``: pass it to ``Hand.load``; ``spec.to_xml()``
      writes it out.

    Raises:
      ValueError: naming the bad argument, or a name the scene needs that the
        hand uses already.
    """
    if mount not in MOUNTS:
        raise ValueError(f"mount {mount!r} must be one of {MOUNTS}")
    if object is not None and object not in OBJECT_SHAPES:
        raise ValueError(f"object {object!r} must be one of {sorted(OBJECT_SHAPES)} or None")
    _checks.real("clearance", clearance, at_least=0.0, unit="m")
    _checks.real("object_mass", object_mass, above=0.0, unit="kg")
    _checks.real("object_friction", object_friction, above=0.0)
    for name, value, size in (
        ("palm_normal", palm_normal, 3), ("hand_pos", hand_pos, 3), ("hand_quat", hand_quat, 4),
    ):  # fmt: skip
        if value is not None:
            vector = np.asarray(value, np.float64)
            if vector.shape != (size,):
                raise ValueError(f"{name} = {value!r} must have {size} numbers")
            _validate.check_finite(name, vector)
            if name != "hand_pos" and not np.linalg.norm(vector) > 0:
                raise ValueError(f"{name} = {value!r} must not be zero")
    spec = read_spec(hand)
    for kind, names in _NAMES.items():
        for name in names:
            if getattr(spec, kind)(name) is not None:
                raise ValueError(f"the hand has a {kind} named {name!r}, which the scene adds")
    m = compile_spec(spec)
    tips = _fingertips.find(m, fingertips)
    if any(tip.kind != "site" for tip in tips):
        _fingertips.add_sites(spec, m, tips)
        m = compile_spec(spec)
        tips = _fingertips.find(m, tuple(tip.name for tip in tips))
    tip_bodies = [tip.body for tip in tips]
    palm = _common_root(m, tip_bodies)
    if palm == 0:
        raise ValueError("the fingertips share no body below the world: which body is the palm?")
    root = palm
    while int(m.body_parentid[root]) != 0:
        root = int(m.body_parentid[root])
    root_name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, root)
    if not root_name:
        raise ValueError("the hand's root body has no name: name it")

    size = _object_size(object, object_size)
    half_height = 0.0 if object is None else (size[0] if object == "sphere" else size[-1])
    rotation, translation = _placement(
        m,
        [tip.site for tip in tips],
        palm,
        palm_normal,
        hand_pos,
        hand_quat,
        clearance,
        half_height,
    )
    frame = spec.worldbody.add_frame(pos=translation, quat=_quat(rotation))
    root_spec = spec.body(root_name)
    root_spec.set_frame(frame)

    old = m
    keys = [(k.name, np.array(k.qpos), np.array(k.mpos), np.array(k.mquat)) for k in spec.keys]
    for key in list(spec.keys):
        spec.delete(key)

    if not self_collision:
        for geom in spec.geoms:
            if geom.contype or geom.conaffinity:
                geom.conaffinity, geom.contype = geom.conaffinity | geom.contype, 0
        m = compile_spec(spec)
    hand_bits = int(np.bitwise_or.reduce(np.concatenate([m.geom_contype, m.geom_conaffinity])))
    free_bits = [b for b in range(32) if not hand_bits >> b & 1]
    if (table or object is not None) and not free_bits:
        raise ValueError("the hand uses all 32 collision bits: no bit is left for the table")
    table_bit = 1 << free_bits[0] if free_bits else 0
    hand_contype = int(np.bitwise_or.reduce(m.geom_contype))
    hand_conaffinity = int(np.bitwise_or.reduce(m.geom_conaffinity))
    world = spec.worldbody
    world.add_light(pos=[0, 0, 1.5], dir=[0, 0, -1], type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL)
    if table:
        world.add_geom(
            name="table", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0.5, 0.5, 0.01],
            contype=table_bit, conaffinity=table_bit, rgba=[0.6, 0.5, 0.4, 1],
            solref=_SOLREF, solimp=_SOLIMP,
        )  # fmt: skip
    if object is not None:
        body = world.add_body(name="object", pos=[0.0, 0.0, half_height])
        body.add_freejoint(name="object_free")
        body.add_geom(
            name="object_geom", type=OBJECT_SHAPES[object], size=size, mass=object_mass,
            friction=[object_friction, 0.005, 0.0001], condim=3,
            contype=hand_conaffinity | table_bit, conaffinity=hand_contype | table_bit,
            rgba=[0.2, 0.6, 0.9, 1], solref=_SOLREF, solimp=_SOLIMP,
        )  # fmt: skip
    free = [j for j in root_spec.joints if j.type == mujoco.mjtJoint.mjJNT_FREE]
    if mount == "mocap":
        # The root is a child of the world: its model pose is its world pose.
        root_mat = np.zeros(9)
        mujoco.mju_quat2Mat(root_mat, old.body_quat[root])
        position = rotation @ old.body_pos[root] + translation
        quat = _quat(rotation @ root_mat.reshape(3, 3))
        target = world.add_body(name="mount", mocap=True, pos=position, quat=quat)
        target.add_geom(
            type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.005, 0, 0], contype=0, conaffinity=0,
            group=1, rgba=[0.9, 0.2, 0.2, 0.3],
        )  # fmt: skip
        if not free:
            root_spec.add_freejoint(name="hand_free")
        weld = spec.add_equality(
            type=mujoco.mjtEq.mjEQ_WELD, name="hand_to_mount", name1="mount", name2=root_name,
            objtype=mujoco.mjtObj.mjOBJ_BODY, solref=[0.005, 1.0],
        )  # fmt: skip
        # A weld's data: anchor (3), relative pose (3 + 4; a zero quaternion means "as
        # at qpos0"), torque scale. MjSpec's default data is the joint equality's
        # (0, 1, 0, ...), which as a weld would put the anchor 1 m off the mount.
        data = np.zeros(len(weld.data))
        data[10] = 1.0
        weld.data = data
    elif mount == "fixed":
        for joint in free:
            spec.delete(joint)
    new = compile_spec(spec)
    for name, qpos, mpos, mquat in keys:
        _carry_key(spec, old, new, name, qpos, mpos, mquat)
    return spec


def _object_size(shape, size) -> np.ndarray:
    if shape is None:
        return np.zeros(3)
    values = np.atleast_1d(np.asarray(DEFAULT_OBJECT_SIZES[shape] if size is None else size, float))
    expected = {"sphere": 1, "cylinder": 2, "box": 3}[shape]
    if values.shape != (expected,) or np.any(values <= 0):
        raise ValueError(
            f"object_size for a {shape} must be {expected} positive number(s) [m]; got {size}"
        )
    out = np.zeros(3)
    out[:expected] = values
    return out


def _placement(m, sites, palm, palm_normal, hand_pos, hand_quat, clearance, half_height):
    """(3, 3) rotation and (3,) translation of the frame the hand model's world goes in."""
    d = mujoco.MjData(m)
    d.qpos[:] = m.key_qpos[0] if m.nkey else m.qpos0
    mujoco.mj_kinematics(m, d)
    palm_pos, palm_mat = d.xpos[palm].copy(), d.xmat[palm].reshape(3, 3).copy()
    rest = d.qpos.copy()
    hinge_or_slide = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))
    for j in range(m.njnt):
        if m.jnt_type[j] in hinge_or_slide and m.jnt_limited[j]:
            d.qpos[m.jnt_qposadr[j]] = np.mean(m.jnt_range[j])
    mujoco.mj_kinematics(m, d)
    half_closed = d.site_xpos[sites].mean(axis=0)
    d.qpos[:] = rest
    mujoco.mj_kinematics(m, d)
    if palm_normal is None:
        axis = _grasp_axis(d.site_xpos[sites], half_closed, palm_pos)
    else:
        axis = palm_mat @ np.asarray(palm_normal, float)
        if axis.shape != (3,) or np.linalg.norm(axis) == 0:
            raise ValueError(f"palm_normal must be a nonzero (3,) vector; got {palm_normal}")
    axis = axis / np.linalg.norm(axis)
    if hand_quat is None:
        rotation = _rotation_between(axis, np.array([0.0, 0.0, -1.0]))
    else:
        rotation = np.zeros(9)
        mujoco.mju_quat2Mat(rotation, np.asarray(hand_quat, float) / np.linalg.norm(hand_quat))
        rotation = rotation.reshape(3, 3)
    if hand_pos is not None:
        return rotation, np.asarray(hand_pos, float)
    # Depth of the palm's collision geoms below its origin, along the axis (at rest).
    geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] == palm]
    colliding = [g for g in geoms if m.geom_contype[g] or m.geom_conaffinity[g]] or geoms
    local_axis = palm_mat.T @ axis
    depth = max(
        (float(_fingertips._support(m, g, local_axis) @ local_axis) for g in colliding),
        default=0.0,
    )
    # The palm's origin on the grasp axis through the object's centre, this far from it.
    distance = half_height + clearance + depth
    centre = np.array([0.0, 0.0, half_height])
    target = centre - distance * (rotation @ axis)
    return rotation, target - rotation @ palm_pos


def _grasp_axis(open_tips: np.ndarray, half_closed: np.ndarray, palm_pos: np.ndarray) -> np.ndarray:
    """(3,) unit grasp axis: normal to the open fingertips' plane, toward the closing fingers.

    The least-squares plane through the fingertips at rest; its normal is
    turned to face the half-closed fingertips' centroid. With fewer than three
    fingertips, or fingertips on a line, the direction from the palm to that
    centroid.
    """
    toward = half_closed - palm_pos
    if len(open_tips) >= 3:
        centred = open_tips - open_tips.mean(axis=0)
        _, singular, vt = np.linalg.svd(centred)
        if singular[1] > 1e-3 * max(singular[0], 1e-12):  # a plane, not a line
            normal = vt[2]
            side = float(normal @ (half_closed - open_tips.mean(axis=0)))
            if abs(side) < 1e-9:
                side = float(normal @ toward)
            return normal if side >= 0 else -normal
    if np.linalg.norm(toward) < 1e-6:
        raise ValueError(
            "cannot infer the grasp axis (the fingertips meet at the palm): pass palm_normal"
        )
    return toward / np.linalg.norm(toward)


def _rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(3, 3) the smallest rotation taking unit vector ``a`` to unit vector ``b``."""
    cross, cos = np.cross(a, b), float(a @ b)
    if cos < -1.0 + 1e-9:  # opposite: half a turn about any axis normal to a
        normal = np.cross(a, [1.0, 0.0, 0.0])
        if np.linalg.norm(normal) < 1e-6:
            normal = np.cross(a, [0.0, 1.0, 0.0])
        normal /= np.linalg.norm(normal)
        return 2.0 * np.outer(normal, normal) - np.eye(3)
    skew = np.array([[0, -cross[2], cross[1]], [cross[2], 0, -cross[0]], [-cross[1], cross[0], 0]])
    return np.eye(3) + skew + skew @ skew / (1.0 + cos)


def _quat(rotation: np.ndarray) -> np.ndarray:
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(rotation).reshape(-1))
    return quat


def _carry_key(spec, old, new, name, qpos, mpos, mquat) -> None:
    """Re-add a hand keyframe in the scene's layout: joints and mocap bodies by name."""
    key = spec.add_key(name=name)
    if len(qpos):
        out = new.qpos0.copy()
        for j in range(old.njnt):
            joint = mujoco.mj_id2name(old, mujoco.mjtObj.mjOBJ_JOINT, j)
            k = mujoco.mj_name2id(new, mujoco.mjtObj.mjOBJ_JOINT, joint) if joint else -1
            if k < 0 or new.jnt_type[k] == int(mujoco.mjtJoint.mjJNT_FREE):
                continue
            width = {0: 7, 1: 4}.get(int(old.jnt_type[j]), 1)
            start, target = int(old.jnt_qposadr[j]), int(new.jnt_qposadr[k])
            out[target : target + width] = qpos[start : start + width]
        key.qpos = out
    if len(mpos) or len(mquat):
        positions = (
            np.array(new.body_pos[new.body_mocapid >= 0]) if new.nmocap else np.zeros((0, 3))
        )
        quats = np.array(new.body_quat[new.body_mocapid >= 0]) if new.nmocap else np.zeros((0, 4))
        order = np.argsort(new.body_mocapid[new.body_mocapid >= 0])
        positions, quats = positions[order], quats[order]
        for b in range(old.nbody):
            if old.body_mocapid[b] < 0:
                continue
            body = mujoco.mj_id2name(old, mujoco.mjtObj.mjOBJ_BODY, b)
            k = mujoco.mj_name2id(new, mujoco.mjtObj.mjOBJ_BODY, body)
            if k >= 0 and len(mpos):
                positions[new.body_mocapid[k]] = mpos.reshape(-1, 3)[old.body_mocapid[b]]
            if k >= 0 and len(mquat):
                quats[new.body_mocapid[k]] = mquat.reshape(-1, 4)[old.body_mocapid[b]]
        key.mpos = positions.reshape(-1)
        key.mquat = quats.reshape(-1)
