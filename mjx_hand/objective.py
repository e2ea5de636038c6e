"""A grasp task as a batched, jittable function of timing and accelerations.

An :class:`Objective` fixes everything but what is tuned or swept: the hand,
the via points, the fingertip targets, the rollout (control period, lift and
hold) and the cost weights. Called on ``(durations, accels[, points])`` with a
batch ``B`` it plans, rolls out and scores every element (in one jit on MJX; on C
MuJoCo in NumPy around ``mujoco.rollout``, with nothing to compile), and
returns the :class:`~mjx_hand.Cost` together with per-element flags.

Forward calls (``objective(durations, accels)``) run on ``backend``:
``"mjx"``, ``"mujoco"`` (C MuJoCo threads, :func:`mjx_hand.cpu_rollout`) or
``"auto"`` (MJX with a GPU, C MuJoCo without; :mod:`mjx_hand.backend`).
:meth:`Objective.evaluate`, what gradients go through, is always MJX.

The rollout has a static length: plans may end at any time up to
``max_duration``; the palm starts lifting ``settle`` after that and the
rollout ends ``hold`` after the lift. With ``planned_lift`` the lift is the
plan's own last coordinate (the palm's rise [m], see :func:`mjx_hand.pick_task`):
it starts when the plan says, arrival is the via point before the last, and
the rollout ends ``hold`` after ``max_duration``.

With ``objects`` (``M`` variants, :mod:`mjx_hand.objects`) every setting is
rolled out on every variant: its cost terms are the means over the variants,
and ``Evaluation.success`` the fraction of variants still held at the end
(drift relative to the palm at most ``success_drift``; without a lift also
every fingertip touching the object at the end), and with a lift
``Evaluation.lifted`` the fraction that came up with the palm, held or
not. A batch of ``B``
settings is ``B * M`` rollouts. A plan longer than ``max_duration`` is
flagged (``feasible`` False), as is one with an infeasible joint; their cost
is ``infeasible_penalty`` with zero gradient, and other elements are
unaffected.

With ``grasps`` (:func:`mjx_hand.object_grasps`) each variant has its own grasp,
planned for its object as perceived: variant ``m`` of a setting runs that
setting's durations on ``points + (grasps.points[m] - Objective.points)``, its
fingertip targets are ``grasps.targets[m]``, and each acceleration keeps its
margin over its sufficient bound (:func:`lspb_jax.accel_bounds`; the interior
ones at the plan's own end accelerations, as :func:`lspb_jax.accels_from_params`)
on the plan it is on: ``a - bound + bound_m`` (below the bound
``a * bound_m / bound``, and ``a`` where ``bound_m`` is 0: that blend changes no
velocity). So a setting at or above the bounds is feasible on every variant, and
:class:`mjx_hand.search.Space`'s settings are. A setting is feasible when every
variant's plan is. The margin is absolute: where a variant's bound is far above
the task's (a joint that hardly moves in the task's plan and does in the
variant's), its blend sits close to its bound (on the embedded hand's held-out
objects, down to 1.0003 times it at the 2-D space's lowest blend factor); the
plan stays feasible.

Dimensions: ``B`` batch, ``n`` via points, ``J`` actuated joints, ``F``
fingertips.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

import lspb_jax
from lspb_jax import _validate
from lspb_jax._numerics import namespace
from mjx_hand import _checks
from mjx_hand.backend import resolve_backend
from mjx_hand.control import check_points, make_config, tick_times
from mjx_hand.cost import (
    DEFAULT_WEIGHTS,
    OPTIONS,
    SDF_SHAPES,
    TERMS,
    Cost,
    check_options,
    check_weights,
    grasp_cost,
)
from mjx_hand.cpu_rollout import cpu_rollout, cpu_values_per_step
from mjx_hand.model import Hand, mjx
from mjx_hand.objects import Objects, check_objects, object_geom, object_sizes
from mjx_hand.rollout import rollout
from mjx_hand.task import Grasps, Task


class Evaluation(NamedTuple):
    """The cost of a batch of settings, with the flags that explain it."""

    cost: Cost
    """:class:`~mjx_hand.Cost`, each array (B,)."""
    feasible: jax.Array
    """(B,) the plan is feasible and ends within ``max_duration``."""
    diverged: jax.Array
    """(B,) the rollout diverged (see :func:`mjx_hand.rollout`), on any object variant."""
    success: jax.Array | None = None
    """(B,) fraction of the object variants held at the end (a diverged rollout's variant is not
    held; without a lift, one not touched by every fingertip at the end is not held either);
    0 where infeasible."""
    lifted: jax.Array | None = None
    """(B,) with a lift, the fraction of the object variants lifted: risen from the first
    recorded frame to the last by at least half the palm's rise, held within
    ``success_drift`` or not (one that slid in the grasp but came up counts; a diverged
    rollout's does not); 0 where infeasible; None without a lift."""


@dataclasses.dataclass(frozen=True, eq=False)
class Objective:
    """The grasp cost of a task as a function of timing and accelerations (see the module doc)."""

    hand: Hand
    points: np.ndarray
    """(n, J) via points [rad] (the default when none are passed)."""
    targets: np.ndarray
    """(F, 3) fingertip targets, world frame [m]."""
    max_duration: float
    """Longest plan the rollout has room for [s]."""
    weights: dict
    """Cost weights, every name in :data:`mjx_hand.TERMS`."""
    ctrl_dt: float = 0.01
    stride: int = 5
    settle: float = 0.1
    lift_height: float = 0.0
    lift_duration: float = 0.4
    hold: float = 0.2
    differentiable: bool = True
    remat: bool | None = None
    """Rematerialize the rollout's ticks in the backward pass (default: on when differentiable)."""
    infeasible_penalty: float = 1e3
    cost_options: tuple = ()
    """Extra keyword arguments of :func:`mjx_hand.grasp_cost`, as ``(name, value)`` pairs."""
    backend: str = "auto"
    """What runs forward calls: ``"mjx"``, ``"mujoco"`` or ``"auto"`` (see the module doc)."""
    planned_lift: bool = False
    """The plans' last coordinate is the palm's rise [m] (see the module doc)."""
    objects: Objects | None = None
    """Object variants every setting is rolled out on (see the module doc)."""
    success_drift: float = 0.005
    """Largest drift [m] of a held object, for ``Evaluation.success``."""
    grasps: Grasps | None = None
    """Each object variant's own grasp (see the module doc); its ``objects`` are ``objects``."""

    def __post_init__(self):
        # Bad fields fail here, naming the field and its bound, not at the first call.
        resolve_backend(self.backend)
        real = _checks.real
        real("max_duration", self.max_duration, above=0.0, unit="s")
        real("settle", self.settle, at_least=0.0, unit="s")
        real("hold", self.hold, at_least=0.0, unit="s")
        self._config()  # the schedule: ctrl_dt, stride, the lift (control.make_config checks)
        real("infeasible_penalty", self.infeasible_penalty, at_least=0.0)
        real("success_drift", self.success_drift, above=0.0, unit="m")
        check_weights(self.weights)
        missing = [name for name in TERMS if name not in self.weights]
        if missing:
            raise ValueError(
                f"weights lacks the terms {missing}: give every term of mjx_hand.TERMS "
                "(Objective.create fills in the defaults)"
            )
        n, J = np.shape(self.points)
        if J != self.hand.num_joints + int(bool(self.planned_lift)):
            raise ValueError(
                f"points has {J} coordinates per via point; the hand plans "
                f"{self.hand.num_joints}" + (" and the palm's rise" if self.planned_lift else "")
            )
        if np.shape(self.targets) != (self.hand.num_fingertips, 3):
            raise ValueError(
                f"targets has shape {np.shape(self.targets)}; expected "
                f"({self.hand.num_fingertips}, 3), one world position per fingertip"
            )
        _validate.check_finite("points", np.asarray(self.points))
        _validate.check_finite("targets", np.asarray(self.targets))
        options = dict(self.cost_options)
        owned = {
            "arrival_time",
            "object_shape",
            "object_size",
            "object_geom_pos",
            "object_geom_quat",
        }
        owned = sorted(set(options) & owned)
        if owned:
            raise ValueError(f"cost_options {owned} are set by the objective itself")
        check_options(**options)
        if self.objects is not None:
            check_objects(self.objects)
        if self.grasps is not None:
            self._check_grasps()

    def _check_grasps(self) -> None:
        g = self.grasps
        if self.objects is None or self.objects.digest() != g.objects.digest():
            raise ValueError(
                "grasps are for grasps.objects, which must be the objective's objects "
                "(Objective.create(..., grasps=g) sets them; with_grasps(g) changes both)"
            )
        M, (n, J), F = g.objects.count, np.shape(self.points), self.hand.num_fingertips
        for name, value, shape in (
            ("points", g.points, (M, n, J)),
            ("targets", g.targets, (M, F, 3)),
        ):
            if np.shape(value) != shape:
                raise ValueError(
                    f"grasps.{name} has shape {np.shape(value)}; expected {shape} ({M} variants, "
                    "as the objective's " + ("via points)" if name == "points" else "fingertips)")
                )
            _validate.check_finite(f"grasps.{name}", np.asarray(value))
        check_points(self.hand, np.asarray(g.points), "grasps.points")

    @classmethod
    def create(
        cls,
        hand: Hand,
        task: Task | None = None,
        *,
        points=None,
        targets=None,
        max_duration: float | None = None,
        weights: dict | None = None,
        **options,
    ) -> Objective:
        """An objective for ``task`` (default :func:`mjx_hand.default_task`).

        Args:
          hand: the hand.
          task: gives the via points and targets (``points``/``targets``
            override it).
          max_duration: the longest plan [s]; default 1.5 times the task's.
          weights: cost weights by term name (the rest default).
          **options: the dataclass's other fields (``ctrl_dt``, ``stride``,
            ``lift_height``, ...); unknown names of :func:`mjx_hand.grasp_cost`
            options go to ``cost_options``.

        Raises:
          ValueError: on unknown cost-term names or shapes that do not fit the hand.
        """
        if task is None and (points is None or targets is None):
            from mjx_hand.task import default_task

            task = default_task(hand)
        points = np.asarray(task.points if points is None else points, np.float32)
        targets = np.asarray(task.targets if targets is None else targets, np.float32)
        J = hand.num_joints + int(bool(options.get("planned_lift", False)))
        if points.ndim != 2 or points.shape[1] != J or points.shape[0] < 2:
            raise ValueError(
                f"points has shape {points.shape}; expected (n >= 2, {J}) for the hand's joints"
                + (" and the palm's rise (planned_lift)" if J > hand.num_joints else "")
            )
        if targets.shape != (hand.num_fingertips, 3):
            raise ValueError(
                f"targets has shape {targets.shape}; expected ({hand.num_fingertips}, 3), one per fingertip"
            )
        check_points(hand, points, "points")
        weights = dict(weights or {})
        unknown = sorted(set(weights) - set(TERMS))
        if unknown:
            raise ValueError(
                f"unknown cost terms {unknown} in weights; the terms are {list(TERMS)}"
            )
        weights = {name: float(weights.get(name, DEFAULT_WEIGHTS[name])) for name in TERMS}
        if max_duration is None:
            if task is None:
                raise ValueError("max_duration is needed without a task")
            max_duration = 1.5 * float(np.sum(task.durations))
        fields = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(options) - fields - set(OPTIONS))
        if unknown:
            raise ValueError(
                f"unknown options {unknown}: neither Objective fields ({sorted(fields)}) "
                f"nor grasp_cost options ({list(OPTIONS)})"
            )
        cost_options = tuple(sorted((k, v) for k, v in options.items() if k not in fields))
        known = {k: v for k, v in options.items() if k in fields}
        if known.get("grasps") is not None and known.get("objects") is None:
            known["objects"] = known["grasps"].objects
        return cls(
            hand=hand,
            points=points,
            targets=targets,
            max_duration=float(max_duration),
            weights=weights,
            cost_options=cost_options + tuple(known.pop("cost_options", ())),
            **known,
        )

    def with_objects(self, objects: Objects | None) -> Objective:
        """This objective on other object variants (held-out ones, say)."""
        if self.grasps is not None:
            raise ValueError(
                "this objective plans each variant's own grasp: give the new variants theirs, "
                "with_grasps(mjx_hand.object_grasps(hand, objects))"
            )
        return dataclasses.replace(self, objects=objects)

    def with_grasps(self, grasps: Grasps) -> Objective:
        """This objective on ``grasps.objects``, each variant with its own grasp."""
        return dataclasses.replace(self, objects=grasps.objects, grasps=grasps)

    @property
    def num_variants(self) -> int:
        """Rollouts per setting: the object variants (1 without)."""
        return 1 if self.objects is None else self.objects.count

    def with_backend(self, backend: str) -> Objective:
        """This objective with forward calls on ``backend`` (itself if unchanged)."""
        if backend == self.backend:
            return self
        return dataclasses.replace(self, backend=backend)

    @property
    def forward_backend(self) -> str:
        """The backend forward calls run on (``"auto"`` resolved)."""
        return resolve_backend(self.backend, self.hand)

    @property
    def lift_start(self) -> float:
        """When the palm starts lifting [s]."""
        return self.max_duration + self.settle

    @property
    def horizon(self) -> float:
        """Simulated time of every rollout [s]."""
        if self.planned_lift:
            return self.max_duration + self.hold
        lift = self.lift_duration + self.hold if self.lift_height else self.hold
        return self.lift_start + lift

    @property
    def num_steps(self) -> int:
        """Physics steps per rollout."""
        ticks = int(np.ceil(self.horizon / self.ctrl_dt / self.stride)) * self.stride
        return ticks * int(round(self.ctrl_dt / self.hand.timestep))

    def __call__(self, durations, accels, points=None) -> Evaluation:
        """Plan, roll out and score a batch: durations (B, n-1), accels (B, n, J), points (B, n, J).

        Concrete inputs are checked first: a ValueError names the first non-finite or
        non-positive duration or acceleration (or non-finite via point) by its index.
        Feasibility is not an error: an infeasible setting is flagged (``feasible``) and
        costs ``infeasible_penalty``, so a sweep over a range that crosses it keeps going.
        """
        batch = self._check_inputs(durations, accels, points)
        if not batch and (self.objects is not None or self.forward_backend == "mujoco"):
            # One setting: as a batch of one (objects and C MuJoCo take one batch axis).
            points = self.points if points is None else points
            lift = lambda x: x[None] if hasattr(x, "shape") else np.asarray(x)[None]  # noqa: E731
            one = self(*(lift(x) for x in (durations, accels, points)))
            return jax.tree.map(lambda x: x[0, ...], one)  # 0-d arrays, NumPy's too
        if self.forward_backend == "mujoco":
            points = self.points if points is None else points
            return self._evaluate_cpu(*self._broadcast(durations, accels, points, np))
        durations = jnp.asarray(durations)
        if points is None:
            points = jnp.broadcast_to(
                jnp.asarray(self.points), (*durations.shape[:-1], *self.points.shape)
            )
        return self._jit("evaluate", self.evaluate)(
            durations, jnp.asarray(accels), jnp.asarray(points)
        )

    def _broadcast(self, durations, accels, points, xp):
        """``durations (..., n-1)``, ``accels`` and ``points (..., n, J)`` broadcast to
        their common batch shape, as ``xp`` (``jax.numpy`` or NumPy) arrays."""
        n, J = self.points.shape
        durations, accels, points = (xp.asarray(x) for x in (durations, accels, points))
        batch = np.broadcast_shapes(durations.shape[:-1], accels.shape[:-2], points.shape[:-2])
        return (
            xp.broadcast_to(durations, (*batch, n - 1)),
            xp.broadcast_to(accels, (*batch, n, J)),
            xp.broadcast_to(points, (*batch, n, J)),
        )

    def _check_inputs(self, durations, accels, points) -> tuple:
        """The batch shape of a call's inputs; a ValueError for shapes or values that do not fit."""
        n, J = self.points.shape
        shapes = [np.shape(durations), np.shape(accels)]
        expected = f"durations (..., {n - 1}), accels (..., {n}, {J})"
        if points is not None:
            shapes.append(np.shape(points))
            expected += f", points (..., {n}, {J})"
        fits = shapes[0][-1:] == (n - 1,) and all(s[-2:] == (n, J) for s in shapes[1:])
        try:
            batch = np.broadcast_shapes(shapes[0][:-1], *(s[:-2] for s in shapes[1:]))
        except ValueError:
            fits = False
        if not fits:
            raise ValueError(
                f"shapes {', '.join(map(str, shapes))} do not fit the objective's {n} via points "
                f"and {J} joints: expected {expected}, batch shapes that broadcast together"
            )
        if not _validate.is_concrete(durations, accels, points):
            return batch  # traced: values are flagged (feasible), not raised
        for name, value in (("durations", durations), ("accels", accels), ("points", points)):
            if value is not None:
                _validate.check_finite(name, value)
        if points is not None:
            check_points(self.hand, points, "points")
        _validate.check_positive("durations", durations, "a segment duration")
        _validate.check_positive("accels", accels, "an acceleration magnitude")
        return batch

    def _jit(self, key: str, fn):
        # One jitted function per objective and use (the objective is static: hashed by identity).
        key = "_fn_" + key
        if key not in self.__dict__:
            object.__setattr__(self, key, jax.jit(fn))
        return self.__dict__[key]

    def _rollout_options(self) -> dict:
        return dict(
            ctrl_dt=self.ctrl_dt,
            stride=self.stride,
            horizon=self.horizon,
            lift_height=0.0 if self.planned_lift else self.lift_height,
            lift_start=self.lift_start,
            lift_duration=self.lift_duration,
            planned_lift=self.planned_lift,
        )

    def _config(self):
        """The rollouts' schedule (:func:`mjx_hand.control.make_config`, which checks it)."""
        return make_config(
            self.hand, self.max_duration, velocity_feedforward=False, remat=False,
            differentiable=False, max_speed=100.0, **self._rollout_options(),
        )  # fmt: skip

    def _tiled(self, tree):
        """Each batch element ``num_variants`` times in a row (element ``b * M + m``: variant m)."""
        M = self.num_variants
        if M == 1:
            return tree
        return jax.tree.map(lambda x: namespace(x).repeat(x, M, axis=0), tree)

    def _variants_for(self, batch_shape) -> Objects | None:
        if self.objects is None:
            return None
        if len(batch_shape) != 1:
            raise ValueError(
                f"an objective with objects takes one batch dimension; got batch {batch_shape}"
            )
        return self.objects

    def _evaluate_cpu(self, durations, accels, points) -> Evaluation:
        """A forward batch on C MuJoCo: plan, reference and score in NumPy (the same
        arithmetic as on MJX, with nothing to compile), simulate in ``mujoco.rollout``."""
        objects = self._variants_for(durations.shape[:-1])
        dtype = _validate.float_dtype(durations, accels, points)  # as a jitted call would
        durations, accels, points = (np.asarray(x, dtype) for x in (durations, accels, points))
        planned, feasible = self._plan(durations, accels, points, np)
        sample = lspb_jax.evaluate_numpy(planned, tick_times(self._config(), dtype))
        if self.grasps is None:  # one plan per setting, the same on every variant
            reference = tuple(
                np.repeat(r, self.num_variants, axis=0) for r in (sample.q, sample.qd)
            )
            planned = self._tiled(planned)
        else:
            reference = (sample.q, sample.qd)
        out = cpu_rollout(
            self.hand, planned, reference=reference, objects=objects, **self._rollout_options()
        )
        out = out._replace(
            **{f: np.asarray(getattr(out, f), dtype) for f in out._fields if f != "diverged"}
        )
        return self._score(planned, feasible, out)

    def _plan(self, durations, accels, points, xp=jnp):
        """``(plans, (B,) feasible)``: a plan per setting, or with ``grasps`` one per
        rollout (``B * M``, variant-major within a setting); in ``xp`` (``jax.numpy``, or NumPy
        for C MuJoCo)."""
        plan = lspb_jax.plan if xp is jnp else lspb_jax.plan_numpy
        if self.grasps is not None:
            durations, accels, points = self._grasp_settings(durations, accels, points, xp)
        planned = plan(points, durations, accels)
        feasible = xp.all(planned.feasible, axis=-1) & (planned.duration <= self.max_duration)
        if self.grasps is not None:
            feasible = xp.all(feasible.reshape(-1, self.num_variants), axis=-1)
        return planned, feasible

    def _grasp_settings(self, durations, accels, points, xp):
        """Each setting on each variant's grasp (see the module doc): ``(B * M, ...)``."""
        M = self.num_variants
        durations, accels, points = (xp.repeat(x, M, axis=0) for x in (durations, accels, points))
        shift = np.asarray(self.grasps.points, np.float64) - np.asarray(self.points, np.float64)
        shift = xp.asarray(np.tile(shift, (points.shape[0] // M, 1, 1)), points.dtype)
        moved = points + shift
        return durations, grasp_accels(points, moved, durations, accels, xp), moved

    def movable_points(self) -> np.ndarray:
        """(n, J) which via-point coordinates ``tune(tune_points=True)`` may move: the
        interior points, except the grasp (with ``planned_lift`` the point before the last,
        where the lift starts) and the palm's rise (``planned_lift``'s last coordinate)."""
        n, J = self.points.shape
        movable = np.zeros((n, J), bool)
        movable[1 : n - 2 if self.planned_lift else n - 1] = True
        if self.planned_lift:
            movable[:, -1] = False
        return movable

    def arrival_time(self, planned: lspb_jax.Plan) -> jax.Array:
        """(...) when the fingertips should be at their targets [s]: the plan's end, or with
        ``planned_lift`` the via point before the last (where the lift segment starts)."""
        if self.planned_lift:
            return namespace(planned.durations).sum(planned.durations[..., :-1], axis=-1)
        return planned.duration

    def _object_geometry(self, batch: tuple, xp=jnp) -> dict:
        """``object_shape`` and ``object_size (*batch, 3)`` for the cost's reach term; empty when
        the term is off (weight 0) or the object is not a sphere, box or cylinder; arrays of
        ``xp`` (``jax.numpy`` or NumPy)."""
        if not self.weights["reach"] or self.hand.object_body_id is None:
            return {}
        geom = object_geom(self.hand)
        shape = int(self.hand.mj_model.geom_type[geom])
        if shape not in SDF_SHAPES:
            raise ValueError(
                f"the reach term needs a sphere, box or cylinder object; the object's geom "
                f"type is {mujoco.mjtGeom(shape).name}: set its weight to 0"
            )
        m = self.hand.mj_model
        if self.objects is None:
            size = xp.broadcast_to(xp.asarray(m.geom_size[geom]), (*batch, 3))
            pos = xp.broadcast_to(xp.asarray(m.geom_pos[geom]), (*batch, 3))
        else:  # element b * M + m is variant m; a variant scales the geom's offset too
            scale = np.asarray(self.objects.radius_scale)[:, None]
            size = xp.tile(
                xp.asarray(object_sizes(self.hand, self.objects)),
                (batch[0] // self.num_variants, 1),
            )
            pos = xp.tile(xp.asarray(scale * m.geom_pos[geom]), (batch[0] // self.num_variants, 1))
        geometry = {"object_shape": shape, "object_size": size.astype(np.float32)}
        if np.any(m.geom_pos[geom] != 0):
            geometry["object_geom_pos"] = pos.astype(np.float32)
        if np.any(m.geom_quat[geom] != [1.0, 0.0, 0.0, 0.0]):
            geometry["object_geom_quat"] = xp.asarray(m.geom_quat[geom], np.float32)
        return geometry

    def _score(self, tiled, feasible, out) -> Evaluation:
        """Score rollouts (``B * M`` of them, variant-major within each setting) of their
        ``B * M`` plans, in JAX (under jit, on MJX) or in NumPy (C MuJoCo), as the arrays are."""
        xp = namespace(tiled.duration, feasible, *out)
        M = self.num_variants
        batch = tiled.duration.shape
        if self.grasps is None:
            targets = xp.broadcast_to(xp.asarray(self.targets), (*batch, *self.targets.shape))
        else:
            targets = xp.tile(xp.asarray(self.grasps.targets), (batch[0] // M, 1, 1))
        options = dict(self.cost_options)
        geometry = self._object_geometry(batch, xp)
        cost = grasp_cost(
            tiled,
            out,
            targets,
            weights=self.weights,
            arrival_time=self.arrival_time(tiled),
            **geometry,
            **options,
        )
        held = (~out.diverged) & (cost.drift <= self.success_drift)
        lifts = bool(self.planned_lift or self.lift_height)
        if not lifts:
            # No lift: an untouched object does not drift either, so held also means every
            # fingertip touches it at the end.
            held = held & xp.all(out.contact_force[..., -1, :] > 0.0, axis=-1)

        def mean(x):  # (B * M,) -> (B,)
            return x if M == 1 else xp.mean(x.reshape(-1, M), axis=-1)

        total = mean(cost.total)
        terms = {name: mean(value) for name, value in cost.terms.items()}
        diverged = out.diverged if M == 1 else xp.any(out.diverged.reshape(-1, M), axis=-1)
        success = xp.where(feasible, mean(held.astype(total.dtype)), 0.0)
        lifted = None
        if lifts:
            rise = out.object_pos[..., -1, 2] - out.object_pos[..., 0, 2]
            palm_rise = out.palm_pos[..., -1, 2] - out.palm_pos[..., 0, 2]
            up = (~out.diverged) & (rise >= 0.5 * palm_rise)
            lifted = xp.where(feasible, mean(up.astype(total.dtype)), 0.0)
        penalty = xp.full_like(total, self.infeasible_penalty)
        if xp is jnp:
            penalty = jax.lax.stop_gradient(penalty)
        total = xp.where(feasible, total, penalty)
        cost = Cost(total, terms, mean(cost.drift))
        return Evaluation(cost, feasible, diverged, success, lifted)

    def evaluate(self, durations, accels, points, contact_softening=1.0) -> Evaluation:
        """The unjitted batch evaluation on MJX (to compose under your own jit/grad/vmap).

        ``contact_softening``: every contact that many times softer
        (:func:`mjx_hand.rollout`; may be traced), to smooth the landscape while
        optimizing. Score results on the model as it is (1, the default)."""
        durations, accels, points = self._broadcast(durations, accels, points, jnp)
        objects = self._variants_for(durations.shape[:-1])
        planned, feasible = self._plan(durations, accels, points)
        if self.grasps is None:
            planned = self._tiled(planned)
        out = rollout(
            self.hand,
            planned,
            remat=self.remat,
            differentiable=self.differentiable,
            objects=objects,
            contact_softening=contact_softening,
            **self._rollout_options(),
        )
        return self._score(planned, feasible, out)

    def bytes_per_element(self) -> int:
        """Estimated memory of one batch element's forward rollout [bytes].

        On MJX: the MJX state (``mjx.Data``) times 16, for the scan carries and
        the solver's temporaries, plus the recorded frames; compare
        ``jax.jit(...).lower(...).compile().memory_analysis()``. On C MuJoCo:
        every step's state, sensors and controls (float64). An estimate: it
        sizes sweep chunks.
        """
        if self.forward_backend == "mujoco":
            return int(8 * self.num_steps * cpu_values_per_step(self.hand) * self.num_variants)
        with jax.numpy_rank_promotion("allow"):
            data = jax.eval_shape(mjx.make_data, self.hand.mjx_model())
        state = sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(data))
        frames = self.num_steps // int(round(self.ctrl_dt / self.hand.timestep)) // self.stride
        J, F = self.hand.num_joints, self.hand.num_fingertips
        record = frames * (3 * J + 3 * F + 3 + 4 + 3 + F + 2) * 4
        return int((16 * state + record) * self.num_variants)

    def fingerprint(self) -> dict:
        """A JSON-able description of everything that determines the objective's values."""
        m = self.hand.mj_model
        buffer = np.zeros(mujoco.mj_sizeModel(m), np.uint8)
        mujoco.mj_saveModel(m, None, buffer)
        return {
            "model_sha256": hashlib.sha256(buffer.tobytes()).hexdigest(),
            "joints": list(self.hand.joint_names),
            "points_sha256": array_digest(self.points),
            "targets_sha256": array_digest(self.targets),
            "max_duration": self.max_duration,
            "weights": self.weights,
            "ctrl_dt": self.ctrl_dt,
            "stride": self.stride,
            "settle": self.settle,
            "lift_height": self.lift_height,
            "lift_duration": self.lift_duration,
            "hold": self.hold,
            "differentiable": self.differentiable,
            "infeasible_penalty": self.infeasible_penalty,
            "cost_options": json.loads(json.dumps(dict(self.cost_options))),
            "backend": self.forward_backend,
            "planned_lift": self.planned_lift,
            "objects": None if self.objects is None else self.objects.digest(),
            "success_drift": self.success_drift,
            "grasps": None
            if self.grasps is None
            else {
                "points_sha256": array_digest(self.grasps.points),
                "targets_sha256": array_digest(self.grasps.targets),
            },
        }


def grasp_accels(points, moved, durations, accels, xp=jnp):
    """``(..., n, J)`` accelerations for via points ``moved`` that keep ``accels``' margins
    over their sufficient bounds on ``points`` (the module doc's rule; ``xp``: ``jax.numpy``
    or NumPy): ``(a - bound) + bound_m``, ``a * bound_m / bound`` below the bound, ``a`` where
    ``bound_m`` is 0. The interior bounds are taken at each plan's own end accelerations, so
    accelerations at or above ``points``' bounds give accelerations at or above ``moved``'s."""

    def bounds(p, end_accels=None):
        if xp is jnp:
            return lspb_jax.accel_bounds(p, durations, end_accels)
        return lspb_jax.accel_bounds_numpy(p, durations, end_accels).astype(accels.dtype)

    def keep_margin(a, bound, bound_m):
        below = a < bound  # then bound > a > 0
        safe = xp.where(below, bound, 1.0)
        # (a - bound) first: exact near the bound, so the sum is never below bound_m.
        kept = xp.where(below, a * (bound_m / safe), (a - bound) + bound_m)
        return xp.where(bound_m > 0, kept, a)

    if points.shape[-2] == 2:
        return keep_margin(accels, bounds(points), bounds(moved))
    ends = lambda x: xp.concatenate([x[..., :1, :], x[..., -1:, :]], axis=-2)  # noqa: E731
    end_accels = ends(accels)
    bound = bounds(points, end_accels)  # the ends' own bounds, the interior's at these ends
    moved_ends = keep_margin(end_accels, ends(bound), ends(bounds(moved)))
    interior = keep_margin(
        accels[..., 1:-1, :], bound[..., 1:-1, :], bounds(moved, moved_ends)[..., 1:-1, :]
    )
    return xp.concatenate([moved_ends[..., :1, :], interior, moved_ends[..., 1:, :]], axis=-2)


def array_digest(x) -> str:
    x = np.ascontiguousarray(x)
    return hashlib.sha256(str(x.dtype).encode() + str(x.shape).encode() + x.tobytes()).hexdigest()


def mismatch(expected: dict, found: dict, prefix: str = "") -> list[str]:
    """The keys (dotted) where two fingerprints differ."""
    keys = []
    for key in sorted(set(expected) | set(found)):
        a, b = expected.get(key), found.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            keys += mismatch(a, b, f"{prefix}{key}.")
        elif a != b:
            keys.append(f"{prefix}{key}")
    return keys
