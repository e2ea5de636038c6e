"""The grasp cost: a documented weighted sum of differentiable terms.

Terms, each a non-negative scalar per batch element (``...``):

- ``arrival``: mean squared distance [m^2] from each fingertip to its target
  at the end of the plan. It sees the object before any contact is made, so
  it gives a useful gradient from the first iterate.
- ``disturbance``: mean over the approach (until the plan ends) of the
  object's squared displacement [m^2] plus its squared rotation angle
  [rad^2] times ``rotation_scale^2`` [m^2/rad^2], from its pose at the first
  recorded frame (``stride`` control ticks in, once it has settled on its
  support; a plan that touches the object sooner than that goes unseen). With
  ``disturbance_scale`` each frame's value is bounded as ``hold`` is.
- ``contact``: per fingertip, a smooth penalty for a normal force outside
  ``[force_low, force_high]`` [N] at the end of the plan,
  ``softplus((force_low - f) / force_scale) + softplus((f - force_high) / force_scale)``
  (times ``force_scale``), averaged over fingertips: 0 when every fingertip
  presses within the band.
- ``hold``: squared drift [m^2] of the object relative to the palm between the
  end of the plan and the end of the rollout (after the lift), beyond
  ``hold_tolerance``: the object stays in the hand. With ``hold_scale`` ``s``
  it is bounded: ``s^2 x / (s^2 + x)`` of the squared drift ``x``, about ``x``
  below ``s`` and at most ``s^2``, so a dropped object costs about the same
  wherever it lands (where it lands is chaotic: BENCHMARKS.md section 13).
- ``tracking``: mean over the rollout of the squared tracking error [rad^2],
  the largest joint's (``Rollout.tracking_error``). A max over joints has a
  kink wherever two joints' errors cross; a mirror-symmetric hand moved
  symmetrically sits on one, and there the gradient is the branch rounding
  picks (BENCHMARKS.md section 14).
- ``effort``: mean sum of squared actuator forces over the rollout.
- ``duration``: the plan's total duration [s].
- ``reach``: mean over fingertips of the squared gap [m^2] from the
  fingertip to the object's surface at arrival: the analytic signed distance
  ``d`` (sphere, box or cylinder, in the object's frame), smoothed as
  ``reach_scale * softplus(d / reach_scale)``. Unlike ``contact`` it has a
  gradient before anything touches. Needs ``object_shape`` and ``object_size``
  (0 without them; its default weight is 0). With ``gap_scale`` each
  fingertip's squared gap is bounded as ``hold`` is: a fingertip centimetres
  off is pulled toward the surface, one whose object was knocked away costs
  at most ``gap_scale^2``.

"Arrival" is ``arrival_time`` (default: the end of the plan). By default the
arrival frame is the recorded frame nearest it, the approach is the frames up
to it, and ``hold`` has a dead zone. With ``smooth=True`` every one of these
has a gradient wherever the optimizer stands: arrival values are a Gaussian
average over frames (width ``window``, default one frame interval) around
``arrival_time``, the approach a logistic window ending there, and ``hold``
the squared drift without a dead zone. With ``smooth`` the squared distances
of ``hold``, ``disturbance`` and ``reach`` are also bounded, at ``hold_scale``,
``disturbance_scale`` and ``gap_scale`` (2 cm each by default): an object that
is dropped or knocked away costs about the same wherever it ends up (that is
chaotic: BENCHMARKS.md section 13). Without ``smooth`` the default is
unbounded.

``total = sum(weights[name] * term)``. A diverged element costs
``diverged_penalty`` with zero gradient (20 with ``smooth``, 1e3 without).
``Cost.drift`` is the unsmoothed drift [m] between arrival and the end, to
report success beside the cost.

The cost runs in JAX when the plan's ``duration``, any rollout field,
``targets`` or ``arrival_time`` is a JAX array (under ``jit`` and ``grad``), and
otherwise in NumPy (the C MuJoCo backend's scoring: nothing to compile, no
gradient), with the same expressions; in NumPy the side inputs (``targets``,
``arrival_time``, the object's size and pose) are cast to the rollout's dtype, as
``jnp.asarray`` casts them without x64, and the plan is used as given.
"""

from __future__ import annotations

import inspect
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import scipy.special
from jax.typing import ArrayLike

import lspb_jax
from lspb_jax._numerics import namespace
from mjx_hand import _checks
from mjx_hand.rollout import Rollout


class _Ops(NamedTuple):
    """The few functions the cost needs beyond an array module, for JAX and for NumPy."""

    softmax: object
    sigmoid: object
    softplus: object
    relu: object
    stop_gradient: object


_JAX_OPS = _Ops(jax.nn.softmax, jax.nn.sigmoid, jax.nn.softplus, jax.nn.relu, jax.lax.stop_gradient)
_NUMPY_OPS = _Ops(
    scipy.special.softmax,
    scipy.special.expit,
    lambda x: np.logaddexp(x, 0.0),  # as jax.nn.softplus
    lambda x: np.maximum(x, 0.0),
    lambda x: x,
)

TERMS = ("arrival", "disturbance", "contact", "hold", "tracking", "effort", "duration", "reach")
DEFAULT_WEIGHTS = {
    "arrival": 1e4,
    "disturbance": 1e4,
    "contact": 1.0,
    "hold": 1e4,
    "tracking": 10.0,
    "effort": 1e-3,
    "duration": 0.1,
    "reach": 0.0,
}
SMOOTH_HOLD_SCALE = 0.02
"""The smooth cost's default ``hold_scale`` [m]: four times the 5 mm drift that still counts
as held, so ``hold`` is nearly the squared drift for any object that stays in the hand."""
SMOOTH_DISTURBANCE_SCALE = 0.02
"""The smooth cost's default ``disturbance_scale`` [m]: an object pushed a few millimetres
costs nearly its squared displacement, one knocked across the table at most 4 cm^2."""
SMOOTH_GAP_SCALE = 0.02
"""The smooth cost's default ``gap_scale`` [m]: fingertips within a centimetre or two of
the surface get nearly the squared gap's pull (strongest at 1.15 cm, half of that at
2.8 cm, a quarter at 4 cm)."""

SMOOTH_DIVERGED_PENALTY = 20.0
"""The smooth cost's default ``diverged_penalty``: about two dropped objects on the pick task
(each bounded term costs at most ``1e4 * (2 cm)^2`` = 4 at the default weights), so one
rollout that ran away does not outweigh every other element (BENCHMARKS.md section 13;
without ``smooth``: 1e3)."""

SDF_SHAPES = (
    int(mujoco.mjtGeom.mjGEOM_SPHERE),
    int(mujoco.mjtGeom.mjGEOM_BOX),
    int(mujoco.mjtGeom.mjGEOM_CYLINDER),
)
"""Object geoms the ``reach`` term has a signed distance for."""


class Cost(NamedTuple):
    total: jax.Array
    """(...) the weighted sum (``diverged_penalty`` where diverged)."""
    terms: dict
    """name -> (...) each term, unweighted."""
    drift: jax.Array | None = None
    """(...) the object's drift relative to the palm from arrival to the end [m]."""


def check_weights(weights: dict) -> dict:
    """``weights`` as floats; a ValueError for a name not in ``TERMS`` or a weight that is
    negative or not finite."""
    unknown = sorted(set(weights) - set(TERMS))
    if unknown:
        raise ValueError(f"unknown cost terms {unknown}; the terms are {list(TERMS)}")
    return {
        name: _checks.real(f"weights[{name!r}]", w, at_least=0.0) for name, w in weights.items()
    }


def check_options(**options) -> None:
    """A ValueError for a :func:`grasp_cost` keyword option it does not have, or a value out
    of its range (the force band's ends, a scale or window that is not positive)."""
    unknown = sorted(set(options) - set(OPTIONS))
    if unknown:
        raise ValueError(f"grasp_cost has no options {unknown}; its options are {list(OPTIONS)}")
    low = options.get("force_low", OPTIONS["force_low"])
    _checks.real("force_low", low, at_least=0.0, unit="N")
    _checks.real(
        "force_high", options.get("force_high", OPTIONS["force_high"]), above=low, unit="N"
    )
    for name in ("force_scale", "rotation_scale", "hold_tolerance", "reach_scale", "window"):
        if options.get(name) is not None:
            _checks.real(name, options[name], above=0.0)
    for name in ("hold_scale", "disturbance_scale", "gap_scale"):  # inf: unbounded
        if options.get(name) is not None:
            _checks.real(name, options[name], above=0.0, unit="m", infinite=True)
    if options.get("diverged_penalty") is not None:
        _checks.real("diverged_penalty", options["diverged_penalty"], at_least=0.0)
    if "smooth" in options and not isinstance(options["smooth"], (bool, jnp.bool_)):
        raise ValueError(f"smooth = {options['smooth']!r} must be True or False")


def grasp_cost(
    plan: lspb_jax.Plan,
    result: Rollout,
    targets: ArrayLike,
    *,
    weights: dict | None = None,
    force_low: float = 0.5,
    force_high: float = 5.0,
    force_scale: float = 0.25,
    rotation_scale: float = 0.02,
    hold_tolerance: float = 0.005,
    hold_scale: float | None = None,
    disturbance_scale: float | None = None,
    gap_scale: float | None = None,
    diverged_penalty: float | None = None,
    arrival_time: ArrayLike | None = None,
    smooth: bool = False,
    window: float | None = None,
    object_shape: int | None = None,
    object_size: ArrayLike | None = None,
    object_geom_pos: ArrayLike | None = None,
    object_geom_quat: ArrayLike | None = None,
    reach_scale: float = 0.001,
) -> Cost:
    """Grasp cost of rollouts of ``plan``.

    Args:
      plan: the rolled-out :class:`lspb_jax.Plan` (batch ``...``).
      result: its :class:`~mjx_hand.Rollout`.
      targets: (..., F, 3) fingertip targets in the world frame [m].
      weights: per-term weights (names in ``TERMS``); missing names take
        ``DEFAULT_WEIGHTS``.
      force_low, force_high, force_scale: the contact force band [N].
      rotation_scale: metres per radian of object rotation in ``disturbance``.
      hold_tolerance: object drift allowed during the hold [m].
      hold_scale: the drift [m] at which ``hold`` saturates (module doc); default
        ``SMOOTH_HOLD_SCALE`` with ``smooth``, else unbounded; ``inf``: unbounded.
      disturbance_scale: the same for each frame of ``disturbance`` (default
        ``SMOOTH_DISTURBANCE_SCALE`` with ``smooth``).
      gap_scale: the same for each fingertip's gap in ``reach`` (default
        ``SMOOTH_GAP_SCALE`` with ``smooth``).
      diverged_penalty: the cost of a diverged element (default
        ``SMOOTH_DIVERGED_PENALTY`` with ``smooth``, else 1e3).
      arrival_time: (...) when the fingertips should be at their targets [s]
        (default ``plan.duration``).
      smooth: soft windows and a hold term without dead zone (module doc).
      window: the soft windows' width [s] (default one frame interval).
      object_shape: the object geom's ``mjtGeom`` (sphere, box or cylinder)
        and ...
      object_size: ... (..., 3) its ``geom_size`` [m], for ``reach``.
      object_geom_pos, object_geom_quat: (..., 3) and (..., 4) the geom's pose in
        the object body's frame (MuJoCo's ``geom_pos``, ``geom_quat``; default the
        body's origin and axes), for ``reach``.
      reach_scale: the smoothing length of ``reach`` [m].

    Raises:
      ValueError: on unknown term names in ``weights``, or a scale that is not > 0.
    """
    if diverged_penalty is None:
        diverged_penalty = SMOOTH_DIVERGED_PENALTY if smooth else 1e3
    if smooth:
        hold_scale = SMOOTH_HOLD_SCALE if hold_scale is None else hold_scale
        disturbance_scale = (
            SMOOTH_DISTURBANCE_SCALE if disturbance_scale is None else disturbance_scale
        )
        gap_scale = SMOOTH_GAP_SCALE if gap_scale is None else gap_scale
    check_options(
        force_low=force_low, force_high=force_high, force_scale=force_scale,
        rotation_scale=rotation_scale, hold_tolerance=hold_tolerance, reach_scale=reach_scale,
        window=window, diverged_penalty=diverged_penalty, hold_scale=hold_scale,
        disturbance_scale=disturbance_scale, gap_scale=gap_scale,
    )  # fmt: skip
    weights = check_weights(dict(DEFAULT_WEIGHTS, **(weights or {})))
    xp = namespace(plan.duration, *result, targets, arrival_time)
    ops = _JAX_OPS if xp is jnp else _NUMPY_OPS

    def side(x):  # a side input; in NumPy in the rollout's dtype, as jnp.asarray gives it
        return xp.asarray(x) if xp is jnp else np.asarray(x, result.fingertips.dtype)

    targets = side(targets)
    end = plan.duration if arrival_time is None else side(arrival_time)
    end = xp.broadcast_to(end, plan.duration.shape)[..., None]  # (..., 1)
    time = result.time.reshape((1,) * (end.ndim - 1) + result.time.shape)  # (1.., K)
    if smooth:
        if window is not None:
            width = float(window)
        elif result.time.shape[0] > 1:
            width = ops.stop_gradient(result.time[1] - result.time[0])
        else:
            width = 1.0
        # Gaussian weights around the arrival time and a logistic approach window:
        # both move smoothly with the plan's timing (no argmin, no hard mask).
        weight = ops.softmax(-0.5 * xp.square((time - end) / width), axis=-1)  # (..., K)
        approach = ops.sigmoid((end - time) / width)

        def at_arrival(x):  # (..., K, ...) -> (..., ...)
            w = weight.reshape(weight.shape + (1,) * (x.ndim - weight.ndim))
            return xp.sum(w * x, axis=weight.ndim - 1)

    else:
        approach = (time <= end).astype(time.dtype)  # (..., K)
        # The recorded frame closest to the end of the plan, per element.
        arrival_frame = xp.argmin(xp.abs(time - end), axis=-1)  # (...)

        def at_arrival(x):  # (..., K, ...) -> (..., ...)
            return _take(x, arrival_frame)

    tips = at_arrival(result.fingertips)  # (..., F, 3)
    arrival = xp.mean(xp.sum(xp.square(tips - targets), axis=-1), axis=-1)

    start_pos = result.object_pos[..., :1, :]
    displacement = xp.sum(xp.square(result.object_pos - start_pos), axis=-1)  # (..., K)
    angle = _rotation_angle(result.object_quat[..., :1, :], result.object_quat)
    moved = saturate(displacement + xp.square(rotation_scale * angle), disturbance_scale)
    disturbance = xp.sum(moved * approach, axis=-1) / xp.maximum(xp.sum(approach, axis=-1), 1.0)

    force = at_arrival(result.contact_force)  # (..., F)
    low = ops.softplus((force_low - force) / force_scale)
    high = ops.softplus((force - force_high) / force_scale)
    contact = force_scale * xp.mean(low + high, axis=-1)

    relative = result.object_pos - result.palm_pos  # (..., K, 3)
    change = relative[..., -1, :] - at_arrival(relative)
    squared = xp.sum(xp.square(change), axis=-1)
    drift = xp.sqrt(squared + 1e-12)  # finite gradient at 0
    hold = squared if smooth else xp.square(ops.relu(drift - hold_tolerance))
    hold = saturate(hold, hold_scale)

    if object_shape is None or object_size is None:
        reach = xp.zeros_like(plan.duration)
    else:
        centre = at_arrival(result.object_pos)[..., None, :]  # (..., 1, 3)
        quat = at_arrival(result.object_quat)[..., None, :]
        local = _rotate_inverse(quat, tips - centre)  # (..., F, 3) in the object body's frame
        batch = plan.duration.shape
        if object_geom_pos is not None:  # then in the geom's frame
            local = local - xp.broadcast_to(side(object_geom_pos), (*batch, 3))[..., None, :]
        if object_geom_quat is not None:
            geom_quat = xp.broadcast_to(side(object_geom_quat), (*batch, 4))
            local = _rotate_inverse(geom_quat[..., None, :], local)
        size = xp.broadcast_to(side(object_size), (*batch, 3))
        gap = signed_distance(local, size[..., None, :], object_shape)
        gap = reach_scale * ops.softplus(gap / reach_scale)
        reach = xp.mean(saturate(xp.square(gap), gap_scale), axis=-1)

    tracking = xp.mean(xp.square(result.tracking_error), axis=-1)
    effort = xp.mean(result.effort, axis=-1)
    terms = {
        "arrival": arrival,
        "disturbance": disturbance,
        "contact": contact,
        "hold": hold,
        "tracking": tracking,
        "effort": effort,
        "duration": plan.duration,
        "reach": reach,
    }
    total = sum(weights[name] * terms[name] for name in TERMS)
    total = xp.where(
        result.diverged, ops.stop_gradient(xp.full_like(total, diverged_penalty)), total
    )
    if xp is np:  # arrays, not NumPy scalars, for an unbatched rollout too
        total, drift = np.asarray(total), np.asarray(drift)
        terms = {name: np.asarray(value) for name, value in terms.items()}
    return Cost(total, terms, drift)


def saturate(squared: jax.Array, scale: float | None) -> jax.Array:
    """``s^2 x / (s^2 + x)`` of a squared distance ``x >= 0`` [m^2] with ``s = scale`` [m]:
    nearly ``x`` for distances well below ``s``, ``s^2 / 2`` at ``s``, below ``s^2`` always,
    with a gradient everywhere. ``None`` or ``inf``: ``x`` itself."""
    if scale is None or float(scale) == float("inf"):
        return squared
    bound = float(scale) ** 2
    return bound * squared / (bound + squared)


def signed_distance(point: jax.Array, size: jax.Array, shape: int) -> jax.Array:
    """(...) signed distance [m] from ``point (..., 3)`` (in the geom's frame) to the
    surface of a geom of ``mjtGeom`` ``shape`` (sphere, box or cylinder along z) with
    ``geom_size`` ``size (..., 3)``: negative inside."""
    xp = namespace(point, size)

    def norm(x):  # |x| with a finite gradient at 0
        return xp.sqrt(xp.sum(xp.square(x), axis=-1) + 1e-18)

    if shape == int(mujoco.mjtGeom.mjGEOM_SPHERE):
        return norm(point) - size[..., 0]
    if shape == int(mujoco.mjtGeom.mjGEOM_BOX):
        q = xp.abs(point) - size
        outside = norm(xp.maximum(q, 0.0))
        return xp.where(xp.all(q <= 0, axis=-1), xp.max(q, axis=-1), outside)
    if shape == int(mujoco.mjtGeom.mjGEOM_CYLINDER):
        radial = norm(point[..., :2]) - size[..., 0]
        axial = xp.abs(point[..., 2]) - size[..., 1]
        q = xp.stack([radial, axial], axis=-1)
        outside = norm(xp.maximum(q, 0.0))
        return xp.where(xp.all(q <= 0, axis=-1), xp.max(q, axis=-1), outside)
    raise ValueError(
        f"reach needs a sphere, box or cylinder object; the object's geom type is {shape}"
    )


def _rotate_inverse(quat: jax.Array, vec: jax.Array) -> jax.Array:
    """(..., 3) ``vec`` rotated by the inverse of unit quaternion ``quat (..., 4)`` (w, x, y, z)."""
    xp = namespace(quat, vec)
    w, axis = quat[..., :1], -quat[..., 1:]
    t = 2.0 * xp.cross(axis, vec)
    return vec + w * t + xp.cross(axis, t)


def _take(x: jax.Array, frame: jax.Array) -> jax.Array:
    """x[..., frame, ...] with one frame index per batch element (batch dims lead)."""
    xp = namespace(x, frame)
    index = frame.reshape(frame.shape + (1,) * (x.ndim - frame.ndim))
    return xp.take_along_axis(x, index, axis=frame.ndim).squeeze(frame.ndim)


def _rotation_angle(q0: jax.Array, q: jax.Array) -> jax.Array:
    """Angle [rad] of the rotation between unit quaternions q0 and q (..., 4)."""
    xp = namespace(q0, q)
    dot = xp.abs(xp.sum(q0 * q, axis=-1))
    # 2 acos(|<q0, q>|), written with atan2 so its gradient is finite at zero rotation.
    sine = xp.sqrt(xp.maximum(1.0 - xp.square(dot), 0.0) + 1e-12)
    return 2.0 * xp.arctan2(sine, dot)


OPTIONS = {
    name: parameter.default
    for name, parameter in inspect.signature(grasp_cost).parameters.items()
    if parameter.kind is inspect.Parameter.KEYWORD_ONLY and name != "weights"
}
"""The keyword options of :func:`grasp_cost` (``weights`` apart) and their defaults."""
