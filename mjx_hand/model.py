"""The hand: an MJCF model, its actuated joints, fingertips and object, on CPU and in MJX.

Names and indices are looked up once, here, outside any jit; the rest of the
package works with the index arrays of a :class:`Hand`.

Dimensions: ``J`` actuated joints (the planned joints, one position actuator
each), ``F`` fingertips.

What the loader understands (see the README's "Your own hand"):

- fingertips: sites named ``*tip*``; else bodies named ``*tip*``; else geoms
  named ``*tip*``; or any of these by name (:mod:`mjx_hand.fingertips`). A
  body or geom fingertip gets a site at its far end, added with
  ``mujoco.MjSpec`` by :meth:`Hand.load`, so the rest of the package sees sites.
- actuators: position servos, one per planned joint: ``position`` actuators
  with or without ``kv``, and ``general`` ones with ``gaintype="fixed"``,
  ``biastype="affine"``, ``biasprm = [0, -kp, -kv]`` (``gainprm[0] = kp``),
  gear 1, no activation dynamics. Any other kind is refused, by name.
- coupled joints: an active linear joint equality (``polycoef = c0 c1 0 0 0``)
  or a fixed tendon of two joints held at a length by a tendon equality,
  between a planned joint and a joint without an actuator (the follower);
  see ``_couplings``.
- the base: fixed (a root body without joints), floating (a free joint), or a
  mocap body (then the palm can be lifted; :func:`mjx_hand.scene` adds one).
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import os
import warnings

import mujoco
import numpy as np

from mjx_hand import _checks
from mjx_hand import fingertips as _fingertips

# MJX 4.1 prints "Failed to import warp" on import where the optional MuJoCo Warp
# backend is not installed; this package runs MJX's JAX implementation only.
with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()):
    warnings.simplefilter("ignore")
    from mujoco import mjx

ASSETS = os.path.join(os.path.dirname(__file__), "assets")
DEFAULT_MODEL = os.path.join(ASSETS, "three_finger_hand.xml")
OBJECT_SHAPES = {
    "sphere": int(mujoco.mjtGeom.mjGEOM_SPHERE),
    "cylinder": int(mujoco.mjtGeom.mjGEOM_CYLINDER),
    "box": int(mujoco.mjtGeom.mjGEOM_BOX),
}


@dataclasses.dataclass(frozen=True, eq=False)
class Hand:
    """A hand model with its names resolved to indices (static: not a pytree)."""

    mj_model: mujoco.MjModel
    """The CPU model."""
    model: mjx.Model | None
    """The same model in MJX (a pytree: pass it to jitted functions); None where MJX cannot
    simulate it (``mjx_refusal`` says why): then only C MuJoCo runs it (:meth:`mjx_model`)."""
    joint_names: tuple[str, ...]
    """(J,) actuated joints, in actuator order: the joints a plan drives."""
    actuator_ids: np.ndarray
    """(J,) the position actuator of each actuated joint."""
    qpos_ids: np.ndarray
    """(J,) qpos address of each actuated joint."""
    dof_ids: np.ndarray
    """(J,) dof address of each actuated joint."""
    joint_ranges: np.ndarray
    """(J, 2) where each planned joint can be commanded [rad]: its limits (``-inf, inf``
    where unlimited) narrowed to its position actuator's ``ctrlrange`` where that is
    limited. The IK keeps within them."""
    fingertip_names: tuple[str, ...]
    """(F,) fingertip sites."""
    fingertip_site_ids: np.ndarray
    """(F,) site ids of the fingertips."""
    fingertip_body_ids: np.ndarray
    """(F,) the body each fingertip site is on (its geoms make the fingertip's contacts)."""
    object_body_id: int | None
    """The free object's body, or None if the model has none."""
    object_qpos_address: int | None
    """qpos address of the object's free joint (3 position + 4 quaternion)."""
    palm_body_id: int
    """The hand's base body (a mocap body when the model has one)."""
    palm_mocap_id: int | None
    """Mocap index of the palm, if it is a mocap body (then it can be lifted)."""
    coupled: tuple[tuple[int, int, float], ...]
    """(qpos address, qpos address driving it, gain) of joints coupled to others: the
    follower is ``offset + gain * driver`` (``coupling_offsets``)."""
    tendon: bool
    """True for the tendon-driven variant."""
    spec: mujoco.MjSpec | None = None
    """The spec ``mj_model`` was compiled from (None when made with :meth:`from_model`);
    :func:`mjx_hand.cpu_rollout` adds its recording sensors to a copy."""
    coupling_offsets: tuple[float, ...] = ()
    """The offset of each of ``coupled`` [rad or m] (zeros where empty): the equality's
    constant term and the joints' reference positions (``qpos0``)."""
    mjx_refusal: str | None = None
    """Why MJX cannot simulate the model (MJX's own message, such as a flex or a pair of
    geom types it has no collision for), or None where it can."""

    def mjx_model(self) -> mjx.Model:
        """:attr:`model`, or a ValueError saying why MJX cannot simulate this hand."""
        if self.model is None:
            raise ValueError(
                f"MJX cannot simulate this hand ({self.mjx_refusal}): run its forward "
                "evaluations on C MuJoCo (backend='mujoco'); MJX rollouts, the MJX IK and "
                "gradients (tune) need MJX"
            )
        return self.model

    @property
    def num_joints(self) -> int:
        return len(self.joint_names)

    @property
    def num_fingertips(self) -> int:
        return len(self.fingertip_names)

    @property
    def timestep(self) -> float:
        return float(self.mj_model.opt.timestep)

    @property
    def qpos0(self) -> np.ndarray:
        """(nq,) the initial configuration (keyframe 0 if the model has one)."""
        if self.mj_model.nkey:
            return self.mj_model.key_qpos[0].copy()
        return self.mj_model.qpos0.copy()

    @property
    def ctrl0(self) -> np.ndarray:
        """(nu,) the controls at the start (keyframe 0's if the model has one, else zeros):
        what actuators the plan does not drive hold."""
        m = self.mj_model
        return m.key_ctrl[0].copy() if m.nkey else np.zeros(m.nu)

    @property
    def mocap_pos0(self) -> np.ndarray:
        """(nmocap, 3) mocap positions at the start (keyframe 0's, else the bodies' own)."""
        return _mocap_start(self.mj_model, "pos")

    @property
    def mocap_quat0(self) -> np.ndarray:
        """(nmocap, 4) mocap orientations at the start (keyframe 0's, else the bodies' own)."""
        return _mocap_start(self.mj_model, "quat")

    def full_qpos(self, q, qpos=None):
        """(..., nq) qpos with actuated joints ``q (..., J)`` and coupled joints following them."""
        import jax.numpy as jnp

        qpos = jnp.asarray(self.qpos0 if qpos is None else qpos)
        q = jnp.asarray(q)
        qpos = jnp.broadcast_to(qpos, (*q.shape[:-1], qpos.shape[-1]))
        qpos = qpos.at[..., self.qpos_ids].set(q)
        for (target, source, gain), offset in self._couplings():
            qpos = qpos.at[..., target].set(offset + gain * qpos[..., source])
        return qpos

    def follow_couplings(self, qpos: np.ndarray) -> np.ndarray:
        """NumPy, in place: set the coupled joints of ``qpos (..., nq)`` from their drivers."""
        for (target, source, gain), offset in self._couplings():
            qpos[..., target] = offset + gain * qpos[..., source]
        return qpos

    def _couplings(self):
        offsets = self.coupling_offsets or (0.0,) * len(self.coupled)
        return zip(self.coupled, offsets, strict=True)

    @classmethod
    def load(
        cls,
        source: str | mujoco.MjSpec | None = None,
        *,
        tendon: bool = False,
        object_shape: str | None = None,
        object_size: float | tuple[float, ...] | None = None,
        object_mass: float | None = None,
        object_friction: float | None = None,
        actuated_joints: tuple[str, ...] | None = None,
        fingertips: tuple[str, ...] | None = None,
        object_body: str | None = None,
        palm_body: str | None = None,
    ) -> Hand:
        """Load a hand from the embedded default or any MJCF file (or XML string).

        Args:
          source: path to an MJCF file, an MJCF string, a ``mujoco.MjSpec``
            (e.g. from :func:`mjx_hand.scene`; it is copied, not changed), or
            None for the embedded three-finger hand. Mesh files are looked up
            beside the MJCF file (or in its ``meshdir``).
          tendon: the tendon-driven variant: each finger's distal joint is
            coupled to its middle joint by a fixed tendon held at zero length
            (``<finger>_dist = <finger>_mid``) and loses its own actuator.
            Works on any model with joints named ``*_mid`` / ``*_dist``.
          object_shape, object_size, object_mass, object_friction: replace the
            object's geom: "sphere" (radius [m]), "cylinder" (radius, half
            height), "box" (half sizes); mass [kg]; sliding friction.
          actuated_joints: the planned joints, by name; default: the joint of
            every actuator, in actuator order.
          fingertips: fingertip names, each a site, body or geom; default:
            the sites whose name contains "tip", else such bodies, else such
            geoms (a body or geom fingertip gets a site of its name at its far
            end; see :mod:`mjx_hand.fingertips`).
          object_body: the object's body; default: the only body with a free joint.
          palm_body: the hand's base; default: the mocap body, else the common
            root of the actuated joints' bodies.

        Raises:
          ValueError: naming what is missing or ambiguous (no actuators, an
            actuator that drives a tendon or is not a position servo, no
            fingertips (with the candidates seen), several free bodies, a
            missing mesh file...). A model MJX cannot simulate (a flex, a pair of
            geom types MJX has no collision for...) still loads, for C MuJoCo:
            its ``model`` is None and ``mjx_refusal`` says why.
        """
        spec = read_spec(source)
        if any(x is not None for x in (object_shape, object_size, object_mass, object_friction)):
            before = compile_spec(spec) if (object_shape, object_size) != (None, None) else None
            body, geom = _edit_object(
                spec, object_body, object_shape, object_size, object_mass, object_friction
            )
            if before is not None:
                _keep_resting(spec, before, body, geom)
        if tendon:
            _couple_distal_joints(spec)
        mj_model = compile_spec(spec)
        tips = _fingertips.find(mj_model, fingertips)
        if any(tip.kind != "site" for tip in tips):
            names = _fingertips.add_sites(spec, mj_model, tips)
            mj_model = compile_spec(spec)
        else:
            names = tuple(tip.name for tip in tips)
        return cls.from_model(
            mj_model,
            spec=spec,
            tendon=tendon,
            actuated_joints=actuated_joints,
            fingertips=names,
            object_body=object_body,
            palm_body=palm_body,
        )

    @classmethod
    def from_model(
        cls,
        mj_model: mujoco.MjModel,
        *,
        tendon: bool = False,
        actuated_joints=None,
        fingertips=None,
        object_body=None,
        palm_body=None,
        spec: mujoco.MjSpec | None = None,
    ) -> Hand:
        """Resolve names and indices of a compiled ``mujoco.MjModel`` (see :meth:`load`);
        ``spec``, if given, is the one it was compiled from.

        Fingertips must be sites here (a compiled model cannot gain sites):
        for body or geom fingertips use :meth:`load`.
        """
        m = mj_model
        name = lambda kind, i: mujoco.mj_id2name(m, kind, i)  # noqa: E731
        joint_of_actuator, more_actuators = {}, {}
        for a in range(m.nu):
            if m.actuator_trntype[a] != int(mujoco.mjtTrn.mjTRN_JOINT):
                if actuated_joints is None:
                    raise ValueError(
                        f"actuator {name(mujoco.mjtObj.mjOBJ_ACTUATOR, a)!r} does not drive a joint "
                        "directly (tendon or other transmission), and a plan drives joints "
                        "through joint actuators only: pass actuated_joints=(...) naming the "
                        "joints that have one (the others' actuators hold keyframe 0's ctrl)"
                    )
                continue
            j = int(m.actuator_trnid[a, 0])
            if j in joint_of_actuator:
                more_actuators.setdefault(j, [joint_of_actuator[j]]).append(a)
            joint_of_actuator[j] = a
        if actuated_joints is None:
            joints = list(joint_of_actuator)
            if not joints:
                raise ValueError(
                    "the model has no actuators: pass a model with one position actuator per planned joint"
                )
        else:
            joints = _lookup(m, mujoco.mjtObj.mjOBJ_JOINT, actuated_joints, "actuated joint")
            for joint, j in zip(actuated_joints, joints, strict=True):
                if j not in joint_of_actuator:
                    raise ValueError(
                        f"actuated joint {joint!r} has no position actuator on the joint itself "
                        "(an actuator on a tendon or other transmission cannot follow a joint plan)"
                    )
        for j in joints:
            if m.jnt_type[j] not in (
                int(mujoco.mjtJoint.mjJNT_HINGE),
                int(mujoco.mjtJoint.mjJNT_SLIDE),
            ):
                raise ValueError(
                    f"actuated joint {name(mujoco.mjtObj.mjOBJ_JOINT, j)!r} is not a hinge or slide joint"
                )
        ranges = np.where(m.jnt_limited[joints, None] > 0, m.jnt_range[joints], [-np.inf, np.inf])

        for j in joints:
            if j in more_actuators:  # the plan would drive one; the others would hold ctrl0
                names = [name(mujoco.mjtObj.mjOBJ_ACTUATOR, a) for a in more_actuators[j]]
                raise ValueError(
                    f"planned joint {name(mujoco.mjtObj.mjOBJ_JOINT, j)!r} has {len(names)} "
                    f"actuators ({names}); a planned joint needs exactly one position servo"
                )
            _check_position_servo(m, joint_of_actuator[j], j)
        # A position servo (gear 1) cannot command past its ctrlrange: narrow the range to it.
        for k, j in enumerate(joints):
            a = joint_of_actuator[j]
            if m.actuator_ctrllimited[a]:
                low = max(ranges[k, 0], m.actuator_ctrlrange[a, 0])
                high = min(ranges[k, 1], m.actuator_ctrlrange[a, 1])
                if not low <= high:
                    raise ValueError(
                        f"actuator {name(mujoco.mjtObj.mjOBJ_ACTUATOR, a)!r}'s ctrlrange "
                        f"{m.actuator_ctrlrange[a].tolist()} does not overlap joint "
                        f"{name(mujoco.mjtObj.mjOBJ_JOINT, j)!r}'s range {ranges[k].tolist()}"
                    )
                ranges[k] = low, high

        tips = _fingertips.find(m, fingertips)
        not_sites = [tip.name for tip in tips if tip.kind != "site"]
        if not_sites:
            raise ValueError(
                f"fingertips {not_sites} are bodies or geoms, not sites: load the model with "
                "Hand.load, which adds a site at each"
            )
        sites = [tip.site for tip in tips]

        # Free bodies that carry actuated joints below them belong to the hand (a
        # floating base welded to a mocap body); the others are objects.
        hand_bodies = set()
        for j in joints:
            b = int(m.jnt_bodyid[j])
            while b != 0:
                hand_bodies.add(b)
                b = int(m.body_parentid[b])
        free_bodies = [
            int(m.jnt_bodyid[j])
            for j in range(m.njnt)
            if m.jnt_type[j] == int(mujoco.mjtJoint.mjJNT_FREE)
            and int(m.jnt_bodyid[j]) not in hand_bodies
        ]
        if object_body is not None:
            (body,) = _lookup(m, mujoco.mjtObj.mjOBJ_BODY, (object_body,), "object body")
            if body not in free_bodies:
                raise ValueError(f"object body {object_body!r} has no free joint")
        elif len(free_bodies) > 1:
            names = [name(mujoco.mjtObj.mjOBJ_BODY, b) for b in free_bodies]
            raise ValueError(f"several bodies have free joints ({names}): pass object_body=...")
        else:
            body = free_bodies[0] if free_bodies else None
        object_qpos = None
        if body is not None:
            free = [
                j
                for j in range(m.njnt)
                if m.jnt_bodyid[j] == body and m.jnt_type[j] == int(mujoco.mjtJoint.mjJNT_FREE)
            ]
            object_qpos = int(m.jnt_qposadr[free[0]])

        if palm_body is not None:
            (palm,) = _lookup(m, mujoco.mjtObj.mjOBJ_BODY, (palm_body,), "palm body")
        else:
            # The hand's mocap body: one the fingers hang from, or one welded to such a body
            # (other mocap bodies, such as markers or targets, are not the hand's).
            mocap = [b for b in _hand_mocap_bodies(m, hand_bodies)]
            if len(mocap) > 1:
                names = [name(mujoco.mjtObj.mjOBJ_BODY, b) for b in mocap]
                raise ValueError(
                    f"several mocap bodies carry the hand ({names}): pass palm_body=..."
                )
            palm = mocap[0] if mocap else _common_root(m, [int(m.jnt_bodyid[j]) for j in joints])
        mocap_id = int(m.body_mocapid[palm]) if m.body_mocapid[palm] >= 0 else None

        couplings = _couplings(m, joints)
        try:
            device_model, refusal = put_model(m, spec), None
        except NotImplementedError as error:  # C MuJoCo still runs it
            device_model, refusal = None, str(error) or type(error).__name__
        return cls(
            mj_model=m,
            model=device_model,
            joint_names=tuple(name(mujoco.mjtObj.mjOBJ_JOINT, j) for j in joints),
            actuator_ids=np.array([joint_of_actuator[j] for j in joints], np.int32),
            qpos_ids=np.array([m.jnt_qposadr[j] for j in joints], np.int32),
            dof_ids=np.array([m.jnt_dofadr[j] for j in joints], np.int32),
            joint_ranges=ranges,
            fingertip_names=tuple(name(mujoco.mjtObj.mjOBJ_SITE, s) for s in sites),
            fingertip_site_ids=np.array(sites, np.int32),
            fingertip_body_ids=np.array([m.site_bodyid[s] for s in sites], np.int32),
            object_body_id=body,
            object_qpos_address=object_qpos,
            palm_body_id=int(palm),
            palm_mocap_id=mocap_id,
            coupled=tuple(c[:3] for c in couplings),
            coupling_offsets=tuple(c[3] for c in couplings),
            tendon=tendon,
            spec=spec,
            mjx_refusal=refusal,
        )


def without_sensors(spec: mujoco.MjSpec) -> mujoco.MjSpec:
    """A copy of ``spec`` with no sensors (everything else, and every id, the same)."""
    bare = spec.copy()
    for sensor in list(bare.sensors):
        bare.delete(sensor)
    return bare


def put_model(m: mujoco.MjModel, spec: mujoco.MjSpec | None = None) -> mjx.Model:
    """``mjx.put_model`` of ``m``; where MJX refuses one of its sensors (``touch``, ``contact``
    matching bodies, which made such a hand impossible to load) and ``spec`` (the spec ``m``
    was compiled from) is given, of ``m`` without its sensors: no rollout reads them (the
    recording is its own)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            return mjx.put_model(m)
        except NotImplementedError:
            if not m.nsensor or spec is None:
                raise
            return mjx.put_model(without_sensors(spec).compile())


def _hand_mocap_bodies(m: mujoco.MjModel, hand_bodies: set) -> list[int]:
    """Mocap bodies that are among ``hand_bodies`` (the actuated joints' bodies and their
    ancestors) or welded to one of them by an active weld equality."""
    welded = set()
    for e in range(m.neq):
        if m.eq_type[e] != int(mujoco.mjtEq.mjEQ_WELD) or not m.eq_active0[e]:
            continue
        ends = []
        for obj in (int(m.eq_obj1id[e]), int(m.eq_obj2id[e])):
            if m.eq_objtype[e] == int(mujoco.mjtObj.mjOBJ_SITE) and obj >= 0:
                obj = int(m.site_bodyid[obj])
            ends.append(max(obj, 0))  # -1: the world
        for here, there in (ends, ends[::-1]):
            if there in hand_bodies:
                welded.add(here)
    return [
        b for b in range(m.nbody) if m.body_mocapid[b] >= 0 and (b in hand_bodies or b in welded)
    ]


def _mocap_start(m: mujoco.MjModel, kind: str) -> np.ndarray:
    """(nmocap, 3 or 4) the mocap bodies' start ``pos`` or ``quat``, in mocap order:
    keyframe 0's (``key_mpos``, ``key_mquat``) if the model has one, else the bodies' own."""
    width = 3 if kind == "pos" else 4
    if m.nkey:
        return getattr(m, f"key_m{kind}")[0].reshape(m.nmocap, width).copy()
    out = np.zeros((m.nmocap, width))
    bodies = np.flatnonzero(m.body_mocapid >= 0)
    out[m.body_mocapid[bodies]] = getattr(m, f"body_{kind}")[bodies]
    return out


def read_spec(source: str | os.PathLike | mujoco.MjSpec | None) -> mujoco.MjSpec:
    """A fresh ``mujoco.MjSpec`` of a path (``str`` or ``os.PathLike``), an MJCF string, a spec
    (copied) or None (the default)."""
    if source is None:
        return mujoco.MjSpec.from_file(DEFAULT_MODEL)
    if isinstance(source, mujoco.MjSpec):
        return source.copy()
    if isinstance(source, os.PathLike):
        source = os.fspath(source)
    if not isinstance(source, str):
        raise ValueError(
            f"source must be a path, an MJCF string or a mujoco.MjSpec; got {type(source).__name__}"
        )
    if os.path.exists(source):
        return mujoco.MjSpec.from_file(source)
    if source.lstrip().startswith("<"):
        return mujoco.MjSpec.from_string(source)
    raise ValueError(f"source {source!r} is neither an existing MJCF file nor an MJCF string")


def compile_spec(spec: mujoco.MjSpec) -> mujoco.MjModel:
    """``spec.compile()``, with a missing mesh file named with the path looked at."""
    try:
        return spec.compile()
    except ValueError as error:
        for mesh in spec.meshes:
            path = _asset_path(spec, mesh.file)
            if mesh.file and path is not None and not os.path.exists(path):
                raise ValueError(
                    f"mesh {mesh.name!r}: file {mesh.file!r} not found (looked for {path}); "
                    "put the mesh files beside the MJCF file, or where its meshdir says"
                ) from error
        raise


def _asset_path(spec: mujoco.MjSpec, file: str) -> str | None:
    """Where MuJoCo looks for a mesh file of ``spec``; None when the spec has no folder."""
    if os.path.isabs(file):
        return file
    folder = os.path.join(spec.modelfiledir or "", spec.meshdir or "")
    return os.path.join(folder, file) if folder else os.path.abspath(file)


_POSITION_SERVO = (
    "mjx_hand drives each planned joint by position: a <position> actuator (with or "
    "without kv), or a <general> one with gaintype fixed, biastype affine, "
    "biasprm = [0, -kp, -kv] and gainprm[0] = kp"
)


def _check_position_servo(m: mujoco.MjModel, actuator: int, joint: int) -> None:
    """Refuse, by name, an actuator of a planned joint that is not a position servo."""
    kp = float(m.actuator_gainprm[actuator, 0])
    bias = m.actuator_biasprm[actuator, :3]
    problems = []
    if m.actuator_dyntype[actuator] != int(mujoco.mjtDyn.mjDYN_NONE):
        problems.append(
            f"it has activation dynamics ({mujoco.mjtDyn(m.actuator_dyntype[actuator]).name})"
        )
    if m.actuator_gaintype[actuator] != int(mujoco.mjtGain.mjGAIN_FIXED):
        problems.append(f"gaintype is {mujoco.mjtGain(m.actuator_gaintype[actuator]).name}")
    if m.actuator_biastype[actuator] != int(mujoco.mjtBias.mjBIAS_AFFINE):
        problems.append(
            f"biastype is {mujoco.mjtBias(m.actuator_biastype[actuator]).name} (a motor?)"
        )
    elif kp <= 0 or bias[0] != 0 or abs(bias[1] + kp) > 1e-9 * max(1.0, kp) or bias[2] > 0:
        problems.append(
            f"gainprm[0] = {kp:g} and biasprm[:3] = {[float(x) for x in np.round(bias, 12)]} are not kp and [0, -kp, -kv]"
        )
    gear = m.actuator_gear[actuator]
    if gear[0] != 1.0:
        problems.append(f"gear is {gear[0]:g}, not 1 (ctrl would not be the joint angle)")
    if problems:
        actuator_name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_ACTUATOR, actuator)
        joint_name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, joint)
        raise ValueError(
            f"actuator {actuator_name!r} of joint {joint_name!r} is not a position servo: "
            f"{'; '.join(problems)}. {_POSITION_SERVO}"
        )


def _lookup(m: mujoco.MjModel, kind, names, what: str) -> list[int]:
    """Ids of named model elements; a ValueError naming the first missing one."""
    ids = []
    for element in names:
        index = mujoco.mj_name2id(m, kind, element)
        if index < 0:
            raise ValueError(f"{what} {element!r} is not in the model")
        ids.append(index)
    return ids


def _common_root(m: mujoco.MjModel, bodies: list[int]) -> int:
    """The deepest body that is an ancestor of (or equal to) every given body's root chain."""

    def chain(b):
        out = [b]
        while b != 0:
            b = int(m.body_parentid[b])
            out.append(b)
        return out[::-1]

    chains = [chain(b) for b in bodies]
    root = 0
    for level in zip(*chains, strict=False):
        if len(set(level)) != 1:
            break
        root = level[0]
    return root


def _edit_object(spec, object_body, shape, size, mass, friction) -> None:
    # The object: a free body with no bodies below it (a floating hand base has fingers).
    bodies = [
        b
        for b in spec.bodies
        if any(j.type == mujoco.mjtJoint.mjJNT_FREE for j in b.joints) and not list(b.bodies)
    ]
    if object_body is not None:
        bodies = [b for b in bodies if b.name == object_body]
    if len(bodies) != 1:
        raise ValueError(
            f"cannot edit the object: expected one free body{'' if object_body is None else f' named {object_body!r}'}, "
            f"found {[b.name for b in bodies]}"
        )
    geoms = list(bodies[0].geoms)
    if len(geoms) != 1:
        raise ValueError(
            f"cannot edit the object: body {bodies[0].name!r} has {len(geoms)} geoms, expected 1"
        )
    geom = geoms[0]
    if shape is not None:
        if shape not in OBJECT_SHAPES:
            raise ValueError(f"object_shape {shape!r} must be one of {sorted(OBJECT_SHAPES)}")
        if size is None and OBJECT_SHAPES[shape] != geom.type and shape != "sphere":
            raise ValueError(
                f"object_shape {shape!r} replaces the object's "
                f"{mujoco.mjtGeom(int(geom.type)).name[7:].lower()}: give its object_size too "
                "(cylinder: radius and half height; box: half sizes) [m]"
            )
        geom.type = OBJECT_SHAPES[shape]
    if size is not None:
        values = np.atleast_1d(np.asarray(size, float))
        kind = geom.type
        G = mujoco.mjtGeom
        counts = {
            int(G.mjGEOM_SPHERE): (1,), int(G.mjGEOM_CAPSULE): (1, 2),
            int(G.mjGEOM_CYLINDER): (1, 2), int(G.mjGEOM_BOX): (1, 3),
            int(G.mjGEOM_ELLIPSOID): (3,),
        }.get(int(kind), (1, 2, 3))  # fmt: skip
        if (
            values.ndim != 1
            or len(values) not in counts
            or not np.all(np.isfinite(values) & (values > 0))
        ):
            raise ValueError(
                f"object_size {size} must be {' or '.join(map(str, counts))} finite positive "
                f"number(s) [m] for the object's {mujoco.mjtGeom(int(kind)).name[7:].lower()}"
            )
        full = np.zeros(3)
        full[: len(values)] = values
        if kind == int(mujoco.mjtGeom.mjGEOM_BOX) and len(values) == 1:
            full[:] = values[0]
        if kind == int(mujoco.mjtGeom.mjGEOM_CYLINDER) and len(values) == 1:
            full[1] = values[0]
        geom.size = full
    if mass is not None:
        geom.mass = _checks.real("object_mass", mass, above=0.0, unit="kg")
        bodies[0].explicitinertial = False
    if friction is not None:
        friction = _checks.real("object_friction", friction, above=0.0)
        geom.friction = [friction, geom.friction[1], geom.friction[2]]
    return bodies[0], geom


def lowest_offset(m: mujoco.MjModel, geom_id: int, qpos=None) -> float:
    """How far [m] the geom reaches below its body's origin, in the world's z, at ``qpos``
    (default ``qpos0``): exact for primitives (their support in -z) and meshes (their
    lowest vertex); the geom's bounding box for other kinds."""
    d = mujoco.MjData(m)
    if qpos is not None:
        d.qpos[:] = qpos
    mujoco.mj_kinematics(m, d)
    body = int(m.geom_bodyid[geom_id])
    return float(d.xpos[body][2] - _lowest_z(m, d, geom_id))


def _lowest_z(m: mujoco.MjModel, d: mujoco.MjData, geom_id: int) -> float:
    """The world z of the geom's lowest point, from ``d``'s kinematics."""
    kind = mujoco.mjtGeom(int(m.geom_type[geom_id]))
    size = m.geom_size[geom_id]
    rotation = d.geom_xmat[geom_id].reshape(3, 3)
    up = rotation[2]  # the world z of each geom axis
    z = float(d.geom_xpos[geom_id][2])
    if kind == mujoco.mjtGeom.mjGEOM_SPHERE:
        return z - size[0]
    if kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
        return z - size[0] - size[1] * abs(up[2])
    if kind == mujoco.mjtGeom.mjGEOM_CYLINDER:
        return z - size[1] * abs(up[2]) - size[0] * np.sqrt(max(0.0, 1.0 - up[2] ** 2))
    if kind == mujoco.mjtGeom.mjGEOM_ELLIPSOID:
        return z - float(np.linalg.norm(up * size))
    if kind == mujoco.mjtGeom.mjGEOM_BOX:
        return z - float(np.abs(up) @ size)
    if kind == mujoco.mjtGeom.mjGEOM_MESH:
        mesh = int(m.geom_dataid[geom_id])
        start, count = int(m.mesh_vertadr[mesh]), int(m.mesh_vertnum[mesh])
        return z + float(np.min(m.mesh_vert[start : start + count] @ up))
    half = m.geom_aabb[geom_id, 3:]  # the box around the geom, in its frame
    centre = d.geom_xpos[geom_id] + rotation @ m.geom_aabb[geom_id, :3]
    return float(centre[2] - np.abs(up) @ half)


def _keep_resting(spec, before: mujoco.MjModel, body, geom) -> None:
    """Move the edited object's body (and its keyframe positions) up or down so that its
    lowest point stays where the original geom's was: a resting object keeps resting."""
    after = compile_spec(spec)  # the same elements as ``before``: their compiled ids hold
    ids = [int(geom.id)] * 2  # (by id, not name: the geom or its body may be unnamed)
    rise = lowest_offset(after, ids[1]) - lowest_offset(before, ids[0])
    pos = np.asarray(body.pos, float).copy()
    pos[2] += rise
    body.pos = pos
    body_id = int(body.id)
    free = [j for j in range(after.njnt) if after.jnt_bodyid[j] == body_id]
    z = int(after.jnt_qposadr[free[0]]) + 2
    for key in spec.keys:  # each keyframe at its own orientation of the object
        qpos = np.asarray(key.qpos, float)
        if qpos.size == after.nq:
            qpos = qpos.copy()
            qpos[z] += lowest_offset(after, ids[1], qpos) - lowest_offset(before, ids[0], qpos)
            key.qpos = qpos


def _couple_distal_joints(spec) -> None:
    """Tendon variant: a fixed tendon mid - dist held at zero length, distal actuators removed."""
    joints = {j.name: j for j in spec.joints}
    fingers = sorted(
        n[: -len("_dist")]
        for n in joints
        if n.endswith("_dist") and n[: -len("_dist")] + "_mid" in joints
    )
    if not fingers:
        raise ValueError(
            "tendon=True needs joints named <finger>_mid and <finger>_dist; found none"
        )
    for finger in fingers:
        tendon = spec.add_tendon(name=f"{finger}_tendon")
        tendon.wrap_joint(f"{finger}_mid", 1.0)
        tendon.wrap_joint(f"{finger}_dist", -1.0)
        spec.add_equality(
            type=int(mujoco.mjtEq.mjEQ_TENDON), name1=f"{finger}_tendon", name=f"{finger}_coupling"
        )
        for actuator in list(spec.actuators):
            if actuator.target == f"{finger}_dist":
                spec.delete(actuator)


def _couplings(m: mujoco.MjModel, actuated: list[int]) -> list[tuple[int, int, float, float]]:
    """(follower qpos address, driver qpos address, gain, offset) of each active linear
    equality between an actuated joint and a joint without an actuator of its own:

    - a joint equality ``y - y0 = c0 + c1 (x - x0)`` (``polycoef``; ``x0, y0`` the joints'
      ``qpos0``), whichever of the two joints is the actuated one;
    - a fixed tendon of two joints ``L = c_a q_a + c_b q_b`` held at ``L0 + a0`` by a tendon
      equality (``L0`` its length at ``qpos0``).

    Equalities between two actuated joints, or two unactuated ones, are left to the
    physics. A coupling of higher degree (``polycoef`` past ``c1``) is refused, by name.
    """
    driven = set(actuated)
    jname = lambda j: mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j)  # noqa: E731
    out = []
    for e in range(m.neq):
        if not m.eq_active0[e]:
            continue
        pair = None
        if m.eq_type[e] == int(mujoco.mjtEq.mjEQ_JOINT) and m.eq_obj2id[e] >= 0:
            y, x = int(m.eq_obj1id[e]), int(m.eq_obj2id[e])
            c = np.asarray(m.eq_data[e, :5], np.float64)
            if (y in driven) == (x in driven):
                continue
            if np.any(c[2:] != 0):
                label = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_EQUALITY, e) or f"#{e}"
                raise ValueError(
                    f"equality {label!r} couples joint {jname(y)!r} to {jname(x)!r} by the "
                    f"polynomial polycoef = {c.tolist()}: only linear couplings (polycoef "
                    "c0 c1 0 0 0) are supported"
                )
            y0, x0 = (float(m.qpos0[m.jnt_qposadr[j]]) for j in (y, x))
            # The line y = (y0 + c0 - c1 x0) + c1 x, or x from y where y is the actuated one.
            pair = (y, x, c[1], y0 + c[0] - c[1] * x0)
        elif m.eq_type[e] == int(mujoco.mjtEq.mjEQ_TENDON) and m.eq_obj2id[e] < 0:
            t = int(m.eq_obj1id[e])
            start, count = int(m.tendon_adr[t]), int(m.tendon_num[t])
            if count != 2 or any(
                m.wrap_type[start + i] != int(mujoco.mjtWrap.mjWRAP_JOINT) for i in range(2)
            ):
                continue
            (a, ca), (b, cb) = [
                (int(m.wrap_objid[start + i]), float(m.wrap_prm[start + i])) for i in range(2)
            ]
            if (a in driven) == (b in driven):
                continue
            length = float(m.tendon_length0[t]) + float(m.eq_data[e, 0])
            if b in driven:  # the follower is the unactuated one
                (a, ca), (b, cb) = (b, cb), (a, ca)
            if cb != 0:  # q_b = (length - c_a q_a) / c_b
                pair = (b, a, -ca / cb, length / cb)
        if pair is None:
            continue
        follower, driver, gain, offset = pair
        if follower in driven:  # invert: the actuated joint drives
            if gain == 0:
                continue
            follower, driver, gain, offset = driver, follower, 1.0 / gain, -offset / gain
        out.append(
            (
                int(m.jnt_qposadr[follower]),
                int(m.jnt_qposadr[driver]),
                float(gain),
                float(offset),
            )
        )
    return out
