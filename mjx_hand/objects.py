"""Randomized objects: the hand's object scaled, weighed, roughened and moved, per batch element.

An :class:`Objects` holds ``M`` variants of the hand's free object as factors
of the nominal one:

- ``radius_scale``: the object's size (every dimension of its geom) times
  this, about its lowest point, so a resting object still rests on its support;
- ``mass_scale``: its mass times this (inertia from the scaled geom);
- ``friction``: its sliding friction coefficient. The object's geom gets the
  model's highest geom priority, so this is the friction of every contact
  it makes (MuJoCo otherwise takes the larger of the two geoms' values).
  Where the priority would change more (another geom's larger condim or
  torsional friction, another solref or solimp), that geom and the object
  get an explicit contact pair with MuJoCo's own mixing of the two and the
  variant's sliding friction;
- ``offset``: a horizontal displacement of its initial position [m].

:func:`sample_objects` draws them, seeded and reproducible;
:func:`held_out_objects` draws from a separate stream, for evaluation only;
:func:`perceive` measures variants with noise, for grasps planned from a sensor.
:func:`object_models` compiles one ``mujoco.MjModel`` per variant from the
hand's spec (MuJoCo's compiler derives everything else: inertia, invweights,
bounding volumes, ``qpos0``); :func:`batched_model` stacks their MJX models,
batching only the fields that differ.

Dimensions: ``M`` object variants.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from lspb_jax import _validate
from mjx_hand import _checks
from mjx_hand.model import Hand, compile_spec, lowest_offset, mjx, without_sensors

RANGES = {"radius": (0.8, 1.2), "mass": (0.5, 2.0), "friction": (0.4, 1.0), "placement": 0.01}
"""The default randomization: radius +-20%, mass x0.5-2, friction 0.4-1.0, placement +-1 cm."""
_TRAIN_STREAM, _HELD_OUT_STREAM, _PERCEPTION_STREAM = 0, 1, 2


class Objects(NamedTuple):
    """``M`` variants of the hand's object (see the module doc)."""

    radius_scale: np.ndarray
    """(M,) size factor."""
    mass_scale: np.ndarray
    """(M,) mass factor."""
    friction: np.ndarray
    """(M,) sliding friction coefficient."""
    offset: np.ndarray
    """(M, 2) horizontal displacement of the initial position [m]."""

    @property
    def count(self) -> int:
        return int(np.shape(self.radius_scale)[0])

    def take(self, index) -> Objects:
        """The variants at ``index`` (an int array or slice)."""
        return Objects(*(np.asarray(x)[index] for x in self))

    def key(self) -> tuple:
        """A hashable key of the variants (the arrays' bytes; :meth:`from_key` inverts it)."""
        return tuple(np.asarray(x, np.float64).tobytes() for x in self)

    @staticmethod
    def from_key(key: tuple) -> Objects:
        radius, mass, friction, offset = (np.frombuffer(k, np.float64) for k in key)
        return Objects(radius, mass, friction, offset.reshape(-1, 2))

    def digest(self) -> list:
        """A JSON-able record of the variants (for fingerprints)."""
        return [np.asarray(x, np.float64).round(12).tolist() for x in self]


def nominal_objects(friction: float, count: int = 1) -> Objects:
    """``count`` copies of the nominal object with sliding friction ``friction``."""
    friction = _checks.real("friction", friction, above=0.0)
    ones = np.ones(_checks.integer("count", count))
    return Objects(ones, ones.copy(), np.full(count, float(friction)), np.zeros((count, 2)))


def sample_objects(
    count: int,
    seed: int = 0,
    *,
    radius: tuple[float, float] = RANGES["radius"],
    mass: tuple[float, float] = RANGES["mass"],
    friction: tuple[float, float] = RANGES["friction"],
    placement: float = RANGES["placement"],
    held_out: bool = False,
) -> Objects:
    """``count`` random object variants (a training set; ``held_out`` for evaluation).

    ``radius_scale`` and ``friction`` are uniform in their ranges, ``mass_scale``
    log-uniform, ``offset`` uniform in the square ``[-placement, placement]^2``.
    The same ``(count, seed, held_out)`` gives the same variants; training and
    held-out sets come from separate streams, so they never coincide.
    """
    count = _checks.integer("count", count)
    seed = _checks.integer("seed", seed, at_least=0)
    for name, (low, high) in (("radius", radius), ("mass", mass), ("friction", friction)):
        if not (np.isfinite(low) and np.isfinite(high) and 0 < low <= high):
            raise ValueError(f"{name} = ({low}, {high}) must satisfy 0 < low <= high, both finite")
    placement = _checks.real("placement", placement, at_least=0.0, unit="m")
    stream = _HELD_OUT_STREAM if held_out else _TRAIN_STREAM
    rng = np.random.default_rng([seed, stream])
    return Objects(
        radius_scale=rng.uniform(*radius, count),
        mass_scale=np.exp(rng.uniform(np.log(mass[0]), np.log(mass[1]), count)),
        friction=rng.uniform(*friction, count),
        offset=rng.uniform(-placement, placement, (count, 2)),
    )


def held_out_objects(count: int, seed: int = 0, **ranges) -> Objects:
    """``sample_objects(count, seed, held_out=True, **ranges)``: never used for tuning."""
    return sample_objects(count, seed, held_out=True, **ranges)


def perceive(
    objects: Objects, *, size_error: float = 0.05, place_error: float = 0.005, seed: int = 0
) -> Objects:
    """``objects`` as a noisy sensor measures them, for :func:`mjx_hand.object_grasps`'s
    ``perceived``: each size times ``exp(e)``, ``e ~ N(0, size_error^2)`` (a relative
    error that keeps sizes positive), each offset plus ``N(0, place_error^2)`` [m] per
    horizontal axis; mass and friction as they are (a grasp does not see them). Seeded:
    the same ``(objects, size_error, place_error, seed)`` gives the same measurement."""
    check_objects(objects)
    size_error = _checks.real("size_error", size_error, at_least=0.0)
    place_error = _checks.real("place_error", place_error, at_least=0.0, unit="m")
    seed = _checks.integer("seed", seed, at_least=0)
    rng = np.random.default_rng([seed, _PERCEPTION_STREAM])
    radius = np.asarray(objects.radius_scale, np.float64)
    offset = np.asarray(objects.offset, np.float64)
    return objects._replace(
        radius_scale=radius * np.exp(size_error * rng.standard_normal(radius.shape)),
        offset=offset + place_error * rng.standard_normal(offset.shape),
    )


def check_objects(objects: Objects) -> None:
    """A ValueError unless ``objects`` holds ``M >= 1`` variants: (M,) scales and friction,
    finite and positive, and (M, 2) finite offsets (the message names the field and index)."""
    fields = [np.asarray(x) for x in objects]
    count = fields[0].shape[0] if fields[0].ndim == 1 else None
    shapes = [(count,)] * 3 + [(count, 2)]
    if count is None or count < 1 or any(x.shape != s for x, s in zip(fields, shapes, strict=True)):
        got = ", ".join(
            f"{name} {x.shape}" for name, x in zip(Objects._fields, fields, strict=True)
        )
        raise ValueError(f"objects must have (M,) fields and an (M, 2) offset, M >= 1; got {got}")
    for name, x in zip(Objects._fields, fields, strict=True):
        _validate.check_finite(f"objects.{name}", x)
        if name != "offset":
            _validate.check_positive(f"objects.{name}", x, "a factor or coefficient")


def check_variants(objects: Objects, count: int) -> None:
    """A ValueError unless ``objects`` is valid (:func:`check_objects`) and its count divides
    a batch of ``count`` elements."""
    check_objects(objects)
    if count % objects.count:
        raise ValueError(
            f"objects has {objects.count} variants, which does not divide the batch's "
            f"{count} elements (element b runs on variant b % {objects.count})"
        )


def object_geom(hand: Hand) -> int:
    """The object's geom id (its body's only geom); a ValueError otherwise."""
    if hand.object_body_id is None:
        raise ValueError("randomized objects need a hand with a free object body")
    m = hand.mj_model
    geoms = np.flatnonzero(m.geom_bodyid == hand.object_body_id)
    if len(geoms) != 1:
        raise ValueError(
            f"randomized objects need an object body with one geom; body "
            f"{mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, hand.object_body_id)!r} has {len(geoms)}"
        )
    return int(geoms[0])


def edit_spec(spec: mujoco.MjSpec, hand: Hand, variant: Objects) -> mujoco.MjSpec:
    """Apply one variant (an :class:`Objects` of count 1) to ``spec`` (a copy of the hand's)."""
    m = hand.mj_model
    geom_id = object_geom(hand)
    body_name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, hand.object_body_id)
    geom_name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, geom_id)
    body = spec.body(body_name)
    geom = spec.geom(geom_name) if geom_name else list(body.geoms)[0]
    scale = float(variant.radius_scale[0])
    if not scale > 0 or not float(variant.mass_scale[0]) > 0 or not float(variant.friction[0]) > 0:
        raise ValueError(f"object variant {variant} must have positive scales and friction")
    kind = int(m.geom_type[geom_id])
    if kind in (int(mujoco.mjtGeom.mjGEOM_MESH), int(mujoco.mjtGeom.mjGEOM_SDF)) and scale != 1.0:
        raise ValueError(
            f"object variant radius_scale = {scale}: the object is a mesh, whose size a geom "
            "does not set; randomize a primitive object (sphere, box, cylinder), or pass "
            "radius_scale 1"
        )
    pairs = [p for p in spec.pairs if geom_name and geom_name in (p.geomname1, p.geomname2)]
    if pairs:
        raise ValueError(
            f"the object's geom {geom_name!r} is in explicit contact pairs "
            f"({[p.name or (p.geomname1, p.geomname2) for p in pairs]}), whose friction "
            "overrides the geom's: its friction cannot be randomized"
        )
    geom.size = np.asarray(geom.size) * scale
    geom.pos = np.asarray(geom.pos) * scale
    geom.mass = float(m.body_mass[hand.object_body_id]) * float(variant.mass_scale[0])
    body.explicitinertial = False
    geom.friction = [float(variant.friction[0]), geom.friction[1], geom.friction[2]]
    geom.priority = int(np.max(m.geom_priority)) + 1
    friction = float(variant.friction[0])
    for k, params in _pairs_to_keep_mixing(hand):  # from the hand's unedited geoms
        if not geom.name:
            geom.name = f"mjx_hand_object_geom_{geom_id}"
        other = next(e for e in spec.geoms if e.id == k)
        if not other.name:
            other.name = f"mjx_hand_geom_{k}"
        pair = spec.add_pair(geomname1=geom.name, geomname2=other.name)
        for field, value in params.items():
            setattr(pair, field, value)
        pair.friction = [friction, friction, *params["friction"][2:]]
    # Scale about the lowest point (in the world's z), so a resting object keeps resting.
    lowest = lowest_offset(m, geom_id)
    pos = np.asarray(body.pos, float).copy()
    pos[:2] += np.asarray(variant.offset[0], float)
    pos[2] += (scale - 1.0) * lowest
    body.pos = pos
    return spec


_CONTACT_FIELDS = ("condim", "friction", "solref", "solimp", "margin", "gap", "adhesion")


@functools.lru_cache(maxsize=8)
def _pairs_to_keep_mixing(hand: Hand) -> tuple:
    """``(geom id, MuJoCo's contact parameters with the object's geom)`` for each geom whose
    contacts with the object the variants' raised ``priority`` would change beyond the
    sliding friction. The priority makes a variant's friction rule the object's contacts
    (MuJoCo otherwise takes the larger of the two geoms'), but MuJoCo then takes the object
    geom's condim, solref, solimp and torsional and rolling friction too, where it would
    mix them, or take the other geom's. Both are read from MuJoCo itself (a contact between
    copies of the two geoms, with their own priorities and with the object's raised); where
    they differ, the variant gets an explicit pair with the nominal parameters."""
    m, spec = hand.mj_model, hand.spec
    g = object_geom(hand)
    same_body = m.body_weldid[m.geom_bodyid] == m.body_weldid[m.geom_bodyid[g]]
    touches = (m.geom_contype & m.geom_conaffinity[g]) | (m.geom_conaffinity & m.geom_contype[g])
    excluded = set(m.exclude_signature.tolist())
    top = int(np.max(m.geom_priority)) + 1  # as edit_spec gives the object
    out = []
    for k in np.flatnonzero((touches > 0) & ~same_body):
        bodies = sorted((int(m.geom_bodyid[g]), int(m.geom_bodyid[k])))
        if (bodies[0] << 16) + bodies[1] in excluded:
            continue  # they never touch
        nominal = _mixed_contact(spec, g, int(k))
        ruled = _mixed_contact(spec, g, int(k), priority=top)
        changed = [
            f for f in nominal if f != "friction" and not np.array_equal(nominal[f], ruled[f])
        ]
        if changed or not np.array_equal(nominal["friction"][2:], ruled["friction"][2:]):
            if np.any(nominal.pop("surfacevel")):
                raise ValueError(
                    "randomized objects need an explicit contact pair between the object and "
                    f"geom {k}, which has a surface velocity that a pair cannot carry"
                )
            out.append((int(k), nominal))
    return tuple(out)


def _mixed_contact(spec: mujoco.MjSpec, g: int, k: int, priority: int | None = None) -> dict:
    """MuJoCo's parameters for a contact between geoms ``g`` and ``k`` of ``spec`` (compiled
    ids; ``priority``: ``g``'s instead of its own): those of a contact between two
    overlapping spheres with their contact attributes."""
    geoms = {e.id: e for e in spec.geoms}
    probe = mujoco.MjSpec()
    for x, i in ((0.0, g), (0.15, k)):
        body = probe.worldbody.add_body(pos=[x, 0.0, 0.0])
        body.add_freejoint()
        sphere = body.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.1, 0, 0])
        for field in (*_CONTACT_FIELDS, "priority", "surfacevel"):
            setattr(sphere, field, getattr(geoms[i], field))
        if i == g and priority is not None:
            sphere.priority = priority
    model = probe.compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    contact = data.contact[0]
    return dict(
        condim=int(contact.dim), friction=np.array(contact.friction), solref=np.array(contact.solref),
        solreffriction=np.array(contact.solreffriction), solimp=np.array(contact.solimp),
        margin=max(float(geoms[g].margin), float(geoms[k].margin)),
        gap=max(float(geoms[g].gap), float(geoms[k].gap)), adhesion=float(contact.adhesion),
        surfacevel=np.array(contact.surfacevel),
    )  # fmt: skip


def object_models(hand: Hand, objects: Objects, spec: mujoco.MjSpec | None = None) -> list:
    """One compiled ``mujoco.MjModel`` per variant, from ``spec`` (default the hand's)."""
    check_objects(objects)
    base = hand.spec if spec is None else spec
    if base is None:
        raise ValueError(
            "randomized objects are compiled from the hand's MjSpec, and this hand has none "
            "(made by Hand.from_model without spec=): load it with Hand.load(...)"
        )
    return [
        compile_spec(edit_spec(base.copy(), hand, objects.take(slice(i, i + 1))))
        for i in range(objects.count)
    ]


def object_sizes(hand: Hand, objects: Objects) -> np.ndarray:
    """(M, 3) the object geom's size of each variant (MuJoCo's ``geom_size``)."""
    size = hand.mj_model.geom_size[object_geom(hand)]
    return np.asarray(objects.radius_scale)[:, None] * size[None, :]


class BatchedModel(NamedTuple):
    """MJX models of ``M`` variants: the fields that differ stacked (M, ...), the rest shared."""

    model: mjx.Model
    batched: tuple[int, ...]
    """Indices (in ``jax.tree.leaves(model)``) of the stacked leaves (static)."""
    qpos0: np.ndarray
    """(M, nq) each variant's initial configuration (:func:`start_qpos`)."""


def batched_model(hand: Hand, objects: Objects) -> BatchedModel:
    """The variants' MJX models, for a ``vmap`` with :func:`model_axes`."""
    return _batched_model(hand, objects.key())


def model_axes(model: mjx.Model, batched: tuple[int, ...]):
    """``vmap``'s ``in_axes`` for a :class:`BatchedModel`'s model: 0 on stacked leaves."""
    leaves, treedef = jax.tree.flatten(model)
    return jax.tree.unflatten(treedef, [0 if i in batched else None for i in range(len(leaves))])


@functools.lru_cache(maxsize=8)
def _batched_model(hand: Hand, key) -> BatchedModel:
    spec = hand.spec
    if hand.mjx_model().nsensor != hand.mj_model.nsensor:  # the hand's MJX model left them out
        spec = without_sensors(spec)
    models = object_models(hand, Objects.from_key(key), spec=spec)
    # Concrete arrays even when first called under a trace (the cache outlives it).
    with jax.ensure_compile_time_eval(), jax.numpy_rank_promotion("allow"):
        puts = [mjx.put_model(m) for m in models]
    leaves = [jax.tree.leaves(p) for p in puts]
    batched, stacked = [], []
    for i, first in enumerate(leaves[0]):
        values = [np.asarray(ls[i]) for ls in leaves]
        if all(v.shape == values[0].shape and np.array_equal(v, values[0]) for v in values[1:]):
            stacked.append(first)
        else:
            batched.append(i)
            with jax.ensure_compile_time_eval():
                stacked.append(jnp.stack([ls[i] for ls in leaves]))
    model = jax.tree.unflatten(jax.tree.structure(puts[0]), stacked)
    return BatchedModel(model, tuple(batched), np.stack([start_qpos(hand, m) for m in models]))


def start_qpos(hand: Hand, model: mujoco.MjModel) -> np.ndarray:
    """(nq,) where a rollout on variant ``model`` starts: the hand's start (``Hand.qpos0``,
    keyframe 0 if the model has one) with the object moved as the variant moves it (its
    offset, and its height for its size, so that its lowest point is where the nominal
    object's is at that start)."""
    if not hand.mj_model.nkey:
        return model.qpos0.copy()
    qpos = hand.qpos0 + (model.qpos0 - hand.mj_model.qpos0)
    o = hand.object_qpos_address
    if o is not None:  # the variant's height came from qpos0's orientation: redo it at the key's
        geom = object_geom(hand)
        nominal = hand.qpos0
        qpos[o + 2] = nominal[o + 2] + (
            lowest_offset(model, geom, qpos) - lowest_offset(hand.mj_model, geom, nominal)
        )
    return qpos
