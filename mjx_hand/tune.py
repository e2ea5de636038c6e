"""Gradient tuning of blend accelerations, segment durations and via points.

:func:`tune` minimizes an :class:`~mjx_hand.objective.Objective`'s total cost
over a batch of ``B`` independent problems (tasks or starts) at once, with
optax (Adam by default). The optimizer works on unconstrained parameters that
map to valid plans for *any* value, so every iterate is feasible:

- durations: ``lo + (hi - lo) sigmoid(phi)`` per segment, with ``lo, hi`` the
  start durations times ``duration_range``;
- accelerations: :func:`lspb_jax.accels_from_params` (above a sufficient
  bound computed from the current points and durations);
- via points (``tune_points``): ``points + point_range tanh(psi)`` for the
  coordinates ``objective.movable_points()`` allows (an ``Objective``: the
  interior points but the grasp, never a planned lift's rise; an objective
  without the method: the interior points); the start and the grasp stay put.
  Each coordinate's reach is cut at its joint's range (``Hand.joint_ranges``):
  a point at a bound moves only inward.

With ``perturbations=K`` each step's gradient is the mean of the autodiff
gradients at ``K`` antithetic perturbations ``params + sigma eps`` of each
element's tuned parameters (the slope of the cost smoothed over the
neighbourhood, where contact makes it jagged; a perturbation whose gradient is
not finite is left out of the mean); the step then records the lowest of its
``K`` evaluated settings, not the unevaluated iterate. Without perturbations an
element whose gradient is not finite (in any parameter) steps with a zero
gradient, so its parameters and optimizer state stay finite.

Each element's gradient is clipped to norm ``clip_norm`` on its own, so one
element's large gradient does not shrink another's step. The cost of every
term at every step is kept (``history``); the best iterate of each element is
returned. Early stopping ends the run once no element has improved for
``patience`` steps. With ``checkpoint=`` the parameters, optimizer state,
best iterate and history are saved (npz, atomically) every
``checkpoint_every`` steps, and a later call with the same configuration
resumes from there and gives the same iterates as an uninterrupted run.
"""

from __future__ import annotations

import json
import os
import weakref
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

import lspb_jax
from lspb_jax.io import atomic_write
from mjx_hand import _checks, _sharding
from mjx_hand.cost import TERMS
from mjx_hand.objective import Objective, array_digest, mismatch

NAMES = ("accel", "duration", "points")


class TuneResult(NamedTuple):
    """The best iterate of each element and the run's history."""

    durations: np.ndarray
    """(B, n-1) best segment durations [s]."""
    accels: np.ndarray
    """(B, n, J) best blend accelerations [rad/s^2]."""
    points: np.ndarray
    """(B, n, J) best via points [rad]."""
    total: np.ndarray
    """(B,) best total cost."""
    best_step: np.ndarray
    """(B,) step at which each element's best was reached."""
    history: dict
    """name -> (steps, B): ``total``, every term of :data:`mjx_hand.TERMS`,
    ``grad_norm`` (before clipping), ``feasible`` and ``diverged``, at each
    step's iterate (before its update; with ``perturbations``, every column but
    ``grad_norm``, the averaged gradient's, at the lowest of the step's evaluated
    settings around it)."""
    steps: int
    """Steps run (including those before a resume)."""
    stopped_early: bool
    rollouts: int
    """Rollouts run: ``steps * B`` times the objective's object variants and the
    perturbations (each a forward and a backward pass)."""
    params: dict
    """The final unconstrained parameters (name -> (B, ...)) ..."""
    opt_state: object
    """... and optimizer state (pass both back to continue by hand)."""


def tune(
    objective: Objective,
    durations,
    accels,
    points=None,
    *,
    steps: int = 100,
    optimizer: optax.GradientTransformation | None = None,
    learning_rate: float = 0.05,
    clip_norm: float | None = 1.0,
    tune_accels: bool = True,
    tune_durations: bool = True,
    tune_points: bool = False,
    duration_range: tuple[float, float] = (0.5, 1.5),
    point_range: float = 0.05,
    init_noise: float = 0.0,
    perturbations: int = 0,
    sigma: float = 0.25,
    seed: int = 0,
    patience: int | None = None,
    min_delta: float = 1e-3,
    checkpoint: str | None = None,
    checkpoint_every: int = 10,
    resume: bool = True,
    devices=None,
    progress: bool = True,
    callback=None,
) -> TuneResult:
    """Tune a batch of plans against ``objective`` (see the module doc).

    Args:
      objective: the :class:`~mjx_hand.objective.Objective`, or any object
        with its ``points``, ``max_duration``, ``evaluate(durations, accels,
        points) -> Evaluation`` and ``fingerprint()`` (a cost of your own).
      durations: (B, n-1) start durations [s].
      accels: (B, n, J) start accelerations [rad/s^2] (start values the
        parametrization cannot reach are raised to its lowest).
      points: (B, n, J) via points [rad]; default the objective's.
      steps: total steps (a resumed run continues up to it).
      optimizer: any ``optax.GradientTransformation``; default Adam at
        ``learning_rate`` (injected as state: ``optax.inject_hyperparams``).
      clip_norm: per-element gradient norm limit (:func:`clip_per_element`,
        first in the optimizer's chain); None: no clipping.
      tune_accels, tune_durations, tune_points: what is optimized. A frozen
        parameter keeps its start value; the accelerations' parameters are
        relative to a bound that depends on the durations and points (module
        doc), so with ``tune_accels=False`` the accelerations still follow
        tuned durations or points, and are exactly the start's only when
        those are frozen too.
      duration_range: each duration stays within these factors of its start.
      point_range: largest via-point offset [rad].
      init_noise: standard deviation of Gaussian noise on the start's tuned
        parameters (random restarts; reproducible through ``seed``); frozen
        ones are not perturbed.
      perturbations: ``K`` (even, 0: off): average each step's gradient over
        ``K`` perturbations of the tuned parameters, ``eps`` and ``-eps`` in
        pairs, drawn from ``seed`` and the step (a resumed run draws the same);
        a step costs ``K`` plain ones.
      sigma: the perturbations' standard deviation, in the unconstrained
        parameters (module doc).
      patience: stop once no element improved by ``min_delta`` (relative)
        for this many steps; None: run all steps.
      checkpoint: npz path to save to and resume from. The configuration is
        checked on resume, but of a custom ``optimizer`` only its state's
        structure: resume with the same optimizer and hyperparameters.
      checkpoint_every: steps between checkpoints.
      resume: continue from ``checkpoint`` if it exists; False refuses to
        overwrite it.
      devices: devices to shard the batch over (default all visible; ``B``
        must be a multiple of their number).
      progress: a progress bar (tqdm).
      callback: called as ``callback(step, row)`` after every step, ``row``
        a dict name -> (B,) NumPy array as in ``history``.

    Raises:
      ValueError: shapes that do not fit, nothing to tune, ranges that let a
        plan outrun the objective's ``max_duration``, or a checkpoint written
        by a different configuration.
      FileExistsError: ``checkpoint`` exists and ``resume`` is False.
    """
    if getattr(objective, "backend", "mjx") == "mujoco":
        raise ValueError(
            "tune needs gradients, and the objective's backend is 'mujoco' (C MuJoCo has no "
            "derivatives through the rollout): use an Objective with backend='mjx' or 'auto' "
            "(tune always differentiates the MJX rollout, Objective.evaluate)"
        )
    hand = getattr(objective, "hand", None)
    if hasattr(hand, "mjx_model"):
        hand.mjx_model()  # a ValueError saying why, where MJX cannot simulate the hand
    durations = np.asarray(durations, np.float32)
    accels = np.asarray(accels, np.float32)
    if durations.ndim != 2:
        raise ValueError(f"durations has shape {durations.shape}; expected (B, n-1)")
    B, n = durations.shape[0], durations.shape[1] + 1
    J = objective.points.shape[1]
    if points is None:
        points = np.broadcast_to(objective.points, (B, n, J))
    points = np.asarray(points, np.float32)
    if accels.shape != (B, n, J) or points.shape != (B, n, J):
        raise ValueError(
            f"accels {accels.shape} and points {points.shape} must be (B, n, J) = ({B}, {n}, {J})"
        )
    if not (tune_accels or tune_durations or tune_points):
        raise ValueError(
            "nothing to tune: tune_accels, tune_durations and tune_points are all False"
        )
    if tune_points and n < 3:
        raise ValueError("tune_points moves interior via points; the plan has none (n = 2)")
    low, high = duration_range
    if not 0 < low <= 1 <= high < np.inf:
        raise ValueError(f"duration_range = {duration_range} must satisfy 0 < low <= 1 <= high")
    steps = _checks.integer("steps", steps)
    checkpoint_every = _checks.integer("checkpoint_every", checkpoint_every)
    if patience is not None:
        patience = _checks.integer("patience", patience)
    if optimizer is None:
        _checks.real("learning_rate", learning_rate, above=0.0)
    point_range = _checks.real("point_range", point_range, at_least=0.0, unit="rad")
    init_noise = _checks.real("init_noise", init_noise, at_least=0.0)
    K, sigma = check_perturbations(perturbations, sigma)
    _checks.real("min_delta", min_delta, at_least=0.0)
    longest = float(np.max(np.sum(durations * high, axis=-1)))
    if longest > objective.max_duration * (1 + 1e-6):
        element = int(np.argmax(np.sum(durations * high, axis=-1)))
        raise ValueError(
            f"duration_range lets element {element} run {longest:.4g} s, beyond the objective's "
            f"max_duration {objective.max_duration:.4g} s; raise max_duration or narrow the range"
        )
    lspb_jax.plan(points, durations, accels)  # eager: raises, naming the index, if infeasible
    mesh = _sharding.batch_mesh(devices)
    _sharding.check_divisible(B, mesh, "the batch B")
    # The default's learning rate is optimizer state, not a constant of the program:
    # runs that differ only in it share one compiled step.
    optimizer_key = "adam" if optimizer is None else optimizer
    if optimizer is None:
        optimizer = optax.inject_hyperparams(optax.adam)(learning_rate=float(learning_rate))
    if clip_norm is not None:
        optimizer = optax.chain(clip_per_element(clip_norm), optimizer)

    fixed = {
        "low": durations * low,
        "high": durations * high,
        "points": points,
    }
    flags = (tune_accels, tune_durations, tune_points)
    params = _initial_params(fixed, durations, accels, init_noise, seed, flags)
    active = [name for name, on in zip(NAMES, flags, strict=True) if on]

    # The via-point coordinates tune_points may move: the objective's (Objective.movable_points:
    # never the start, the grasp or a planned lift's rise), else the interior points.
    n, J = np.shape(points)[-2:]
    movable = getattr(objective, "movable_points", None)
    movable = np.asarray(movable() if movable else _interior(n, J), bool)
    if movable.shape != (n, J):
        raise ValueError(f"objective.movable_points() has shape {movable.shape}; expected {(n, J)}")
    reach = tuple(map(tuple, np.where(movable, point_range, 0.0).tolist()))
    # Each coordinate's bounds: its joint's range (Hand.joint_ranges), none for the palm's rise.
    bounds = np.full((J, 2), [-np.inf, np.inf])
    if hand is not None:
        bounds[: hand.num_joints] = hand.joint_ranges
    ranges = (reach, tuple(map(tuple, bounds.tolist())))
    step, decode = _functions(
        objective, flags, clip_norm, ranges, optimizer_key, optimizer, mesh, K, sigma
    )
    params = _sharding.shard_batch(params, mesh)
    fixed = _sharding.shard_batch(fixed, mesh)
    # Placed exactly as the step returns it, so the second step reuses the first's program.
    opt_state = _sharding.place_like_batch(optimizer.init({k: params[k] for k in active}), mesh, B)
    config = json.loads(
        json.dumps(
            {
                # The forward backend does not matter here: tune always runs MJX.
                "objective": {k: v for k, v in objective.fingerprint().items() if k != "backend"},
                "durations_sha256": array_digest(durations),
                "accels_sha256": array_digest(accels),
                "points_sha256": array_digest(points),
                "tuned": active,
                "duration_range": [float(low), float(high)],
                "point_range": float(point_range),
                "init_noise": float(init_noise),
                "seed": int(seed),
                "clip_norm": clip_norm,
                "learning_rate": float(learning_rate),
                "optimizer_state": str(jax.tree.structure(opt_state)),
                # Only when on, so checkpoints written before the option still resume.
                **({"perturbations": K, "sigma": float(sigma)} if K else {}),
            }
        )
    )
    columns = ("total", *TERMS, "grad_norm", "feasible", "diverged")
    history = {name: [] for name in columns}
    best = {k: np.asarray(v) for k, v in params.items()}
    best_total = np.full(B, np.inf)
    best_step = np.zeros(B, int)
    improved_step = np.zeros(B, int)
    start = 0
    if checkpoint is not None and os.path.exists(checkpoint):
        if not resume:
            raise FileExistsError(f"{checkpoint} exists; pass resume=True to continue from it")
        start, params, opt_state, best, best_total, best_step, improved_step, history = _load(
            checkpoint, config, params, opt_state, columns
        )
        params = _sharding.shard_batch(params, mesh)
        opt_state = _sharding.place_like_batch(opt_state, mesh, B)
    stopped_early = _stalled(improved_step, start, patience) if start else False
    from tqdm.auto import tqdm

    bar = tqdm(total=steps, initial=start, disable=not progress, unit="step", leave=False)
    k = start
    try:
        while k < steps and not stopped_early:
            noise = perturbation_noise(params, active, K, seed, k)
            params, opt_state, evaluation, evaluated, norm = step(params, opt_state, fixed, noise)
            row = {"total": np.asarray(evaluation.cost.total)}
            row.update({name: np.asarray(evaluation.cost.terms[name]) for name in TERMS})
            row["grad_norm"] = np.asarray(norm)
            row["feasible"] = np.asarray(evaluation.feasible)
            row["diverged"] = np.asarray(evaluation.diverged)
            for name in columns:
                history[name].append(row[name])
            lower = row["total"] < best_total
            for name, value in evaluated.items():
                best[name] = np.where(
                    lower.reshape((-1,) + (1,) * (value.ndim - 1)), np.asarray(value), best[name]
                )
            # Patience counts from the last improvement by more than min_delta (relative).
            finite = np.isfinite(best_total)
            margin = np.where(finite, min_delta * np.abs(np.where(finite, best_total, 0.0)), 0.0)
            significant = ~finite | (row["total"] < best_total - margin)
            best_total = np.where(lower, row["total"], best_total)
            best_step = np.where(lower, k, best_step)
            improved_step = np.where(significant, k, improved_step)
            k += 1
            stopped_early = _stalled(improved_step, k, patience)
            bar.update(1)
            bar.set_postfix(best=f"{np.min(best_total):.4g}")
            if callback is not None:
                callback(k - 1, row)
            if checkpoint is not None and (
                k % checkpoint_every == 0 or k == steps or stopped_early
            ):
                _save(
                    checkpoint,
                    config,
                    k,
                    params,
                    opt_state,
                    best,
                    best_total,
                    best_step,
                    improved_step,
                    history,
                )
    finally:
        bar.close()
    best_durations, best_accels, best_points = jax.device_get(
        decode(jax.tree.map(jnp.asarray, best), jax.device_get(fixed))
    )
    stacked = {
        name: np.stack(values) if values else np.zeros((0, B)) for name, values in history.items()
    }
    return TuneResult(
        durations=np.asarray(best_durations),
        accels=np.asarray(best_accels),
        points=np.asarray(best_points),
        total=best_total,
        best_step=best_step,
        history=stacked,
        steps=k,
        stopped_early=bool(stopped_early),
        rollouts=k * B * max(K, 1) * getattr(objective, "num_variants", 1),
        params=jax.device_get(params),
        opt_state=jax.device_get(opt_state),
    )


def element_norms(tree) -> jax.Array:
    """(B,) the Euclidean norm of each batch element's part of ``tree`` (leading axis B)."""
    leaves = jax.tree.leaves(tree)
    return jnp.sqrt(sum(jnp.sum(jnp.square(g), axis=tuple(range(1, g.ndim))) for g in leaves))


def clip_per_element(max_norm: float) -> optax.GradientTransformation:
    """Scale each batch element's update (the leading axis of every leaf) to norm at most
    ``max_norm``, each on its own: one element's large gradient leaves the others' alone.
    (``optax.clip_by_global_norm`` would scale the whole batch by one factor.)"""
    if not max_norm > 0:
        raise ValueError(f"clip_norm = {max_norm} must be positive")

    def update(updates, state, params=None):
        del params
        scale = jnp.minimum(1.0, max_norm / jnp.maximum(element_norms(updates), 1e-30))
        clipped = jax.tree.map(lambda g: g * scale.reshape((-1,) + (1,) * (g.ndim - 1)), updates)
        return clipped, state

    return optax.GradientTransformation(lambda params: optax.EmptyState(), update)


_FUNCTIONS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _functions(objective, flags, clip_norm, point_range, optimizer_key, optimizer, mesh, K, sigma):
    """The jitted step and decoder, built once per objective, tuning options and mesh."""
    cache = _FUNCTIONS.setdefault(objective, {})
    devices = tuple(d.id for d in mesh.devices.flat)
    key = (flags, clip_norm, point_range, optimizer_key, devices, K, float(sigma) if K else None)
    if key in cache:
        return cache[key]
    active = [name for name, on in zip(NAMES, flags, strict=True) if on]

    def decode(params, fixed):
        return _decode(params, fixed, flags, point_range)

    def loss(params, fixed):
        evaluation = objective.evaluate(*decode(params, fixed))
        return jnp.sum(evaluation.cost.total), evaluation

    def gradients(params, fixed, noise):
        """(grads, evaluation, evaluated params): with perturbations, each element's mean
        of its finite perturbation gradients, and its lowest evaluated setting."""
        if not K:  # an element whose gradient is not finite gets a zero one (K = 1 below)
            grads, evaluation = jax.grad(loss, has_aux=True)(params, fixed)
            return finite_mean(grads, 1), evaluation, params

        # Element-major copies (b * K + k): a batch split over devices keeps its own rows.
        def tile(x, offset=0.0):
            tiled = jnp.broadcast_to(x[:, None], (x.shape[0], K, *x.shape[1:])) + offset
            return tiled.reshape(x.shape[0] * K, *x.shape[1:])

        perturbed = {k: tile(v, sigma * noise[k] if k in noise else 0.0) for k, v in params.items()}
        rows, evaluation = jax.grad(loss, has_aux=True)(perturbed, jax.tree.map(tile, fixed))
        grads = finite_mean({k: g for k, g in rows.items() if k in noise}, K)
        total = evaluation.cost.total.reshape(-1, K)  # (B, K)
        lowest = jnp.argmin(jnp.where(jnp.isfinite(total), total, jnp.inf), axis=1)

        def pick(x):  # (B * K, ...) -> (B, ...): each element's lowest evaluated setting
            x = x.reshape(-1, K, *x.shape[1:])
            index = lowest.reshape((-1, 1) + (1,) * (x.ndim - 2))
            return jnp.take_along_axis(x, index, axis=1)[:, 0]

        chosen = jax.tree.map(pick, (evaluation, perturbed))
        return grads, *chosen

    @jax.jit
    def step(params, opt_state, fixed, noise):
        grads, evaluation, evaluated = gradients(params, fixed, noise)
        grads = {k: v for k, v in grads.items() if k in active}
        norm = element_norms(grads)  # before clipping (the chain's first transformation)
        trainable = {k: params[k] for k in active}
        updates, opt_state = optimizer.update(grads, opt_state, trainable)
        trainable = optax.apply_updates(trainable, updates)
        # Outputs placed as the inputs were (see place_like_batch): one compile, not two.
        batch = norm.shape[0]
        params = _sharding.constrain_like_batch({**params, **trainable}, mesh, batch)
        opt_state = _sharding.constrain_like_batch(opt_state, mesh, batch)
        return params, opt_state, evaluation, evaluated, norm

    cache[key] = (step, jax.jit(decode))
    return cache[key]


def finite_mean(rows: dict, K: int) -> dict:
    """Each element's mean over its ``K`` perturbations (rows ``b * K + k`` of every leaf)
    of the gradients that are finite in every leaf; 0 where none is."""
    rows = {k: g.reshape(-1, K, *g.shape[1:]) for k, g in rows.items()}
    ok = True  # (B, K): the perturbations whose gradient is finite, in every parameter
    for g in rows.values():
        ok = ok & jnp.all(jnp.isfinite(g).reshape(*g.shape[:2], -1), axis=-1)
    count = jnp.maximum(jnp.sum(ok, axis=1), 1)

    def mean(g):
        shape = (1,) * (g.ndim - 2)
        total = jnp.sum(jnp.where(ok.reshape(ok.shape + shape), g, 0.0), axis=1)
        return total / count.reshape((-1, *shape))

    return {k: mean(g) for k, g in rows.items()}


def check_perturbations(perturbations, sigma) -> tuple[int, float]:
    """``(K, sigma)`` checked: ``K`` an even count >= 0 (antithetic pairs), ``sigma`` > 0
    when ``K`` is not 0."""
    K = _checks.integer("perturbations", perturbations, at_least=0)
    if K % 2:
        raise ValueError(
            f"perturbations = {K} must be even: they come in antithetic pairs (eps, -eps)"
        )
    return K, (_checks.real("sigma", sigma, above=0.0) if K else sigma)


def perturbation_noise(params, active, K, seed, k) -> dict:
    """Step ``k``'s ``(B, K, ...)`` antithetic noise for each tuned parameter (empty if
    ``K`` is 0); drawn from ``seed`` and ``k`` alone, so a resumed run draws the same."""
    if not K:
        return {}
    rng = np.random.default_rng([seed, 19, k])
    noise = {}
    for name in active:
        half = rng.standard_normal((K // 2, *np.shape(params[name]))).astype(np.float32)
        noise[name] = np.swapaxes(np.concatenate([half, -half]), 0, 1)
    return noise


def _initial_params(fixed, durations, accels, noise, seed, flags):
    """The start's unconstrained parameters; ``noise`` (init_noise) added to the tuned
    ones only (``flags``: tune_accels, tune_durations, tune_points), frozen ones stay put."""
    span = np.maximum(fixed["high"] - fixed["low"], 1e-12)
    fraction = np.clip((durations - fixed["low"]) / span, 1e-6, 1 - 1e-6)
    phi = np.log(fraction) - np.log1p(-fraction)
    theta = np.asarray(lspb_jax.accels_to_params(fixed["points"], durations, accels))
    params = {
        "accel": theta.astype(np.float32),
        "duration": phi.astype(np.float32),
        "points": np.zeros_like(fixed["points"]),
    }
    if noise:
        keys = jax.random.split(jax.random.key(seed), 3)
        for key, name, tuned in zip(keys, NAMES, flags, strict=True):
            if not tuned:
                continue
            params[name] = params[name] + noise * np.asarray(
                jax.random.normal(key, params[name].shape, jnp.float32)
            )
    return params


def _interior(n: int, J: int) -> np.ndarray:
    """(n, J) True at the interior via points (not the first or the last)."""
    movable = np.zeros((n, J), bool)
    movable[1:-1] = True
    return movable


def _decode(params, fixed, flags, point_range):
    """(durations, accels, points) of unconstrained ``params``; ``point_range`` the (n, J)
    largest offset of each via-point coordinate (0 where it stays) and the (J, 2) bounds of
    each coordinate: a point moves up to that offset each way, cut at its bounds
    (``points + room tanh(psi)``, ``room`` the way ``psi`` points)."""
    tune_accels, tune_durations, tune_points = flags
    phi = params["duration"] if tune_durations else jax.lax.stop_gradient(params["duration"])
    durations = fixed["low"] + (fixed["high"] - fixed["low"]) * jax.nn.sigmoid(phi)
    points = fixed["points"]
    if tune_points:
        reach, bounds = point_range
        reach = jnp.broadcast_to(jnp.asarray(reach, points.dtype), points.shape)
        lower, upper = (
            jnp.broadcast_to(b, points.shape) for b in jnp.asarray(bounds, points.dtype).T
        )
        up = jnp.maximum(jnp.minimum(reach, upper - points), 0.0)
        down = jnp.maximum(jnp.minimum(reach, points - lower), 0.0)
        psi = params["points"]
        points = points + jnp.where(psi > 0, up, down) * jnp.tanh(psi)
    theta = params["accel"] if tune_accels else jax.lax.stop_gradient(params["accel"])
    accels = lspb_jax.accels_from_params(points, durations, theta)
    return durations, accels, points


def _stalled(best_step, k, patience) -> bool:
    return patience is not None and bool(np.all(k - 1 - best_step >= patience))


def _save(
    path, config, k, params, opt_state, best, best_total, best_step, improved_step, history
) -> None:
    arrays = {"config": np.array(json.dumps(config)), "step": np.array(k)}
    for name, value in params.items():
        arrays[f"params/{name}"] = np.asarray(value)
        arrays[f"best/{name}"] = np.asarray(best[name])
    for i, leaf in enumerate(jax.tree.leaves(opt_state)):
        arrays[f"opt_state/{i:04d}"] = np.asarray(leaf)
    arrays["best_total"] = best_total
    arrays["best_step"] = best_step
    arrays["improved_step"] = improved_step
    for name, values in history.items():
        arrays[f"history/{name}"] = np.stack(values)
    atomic_write(path, lambda f: np.savez(f, **arrays), binary=True)


def _load(path, config, params, opt_state, columns):
    with np.load(path, allow_pickle=False) as f:
        saved = {key: f[key] for key in f.files}
    found = json.loads(str(saved["config"]))
    differ = mismatch(config, found)
    if differ:
        raise ValueError(
            f"{path} was written by a different tuning configuration (differs in: "
            f"{', '.join(differ)}); nothing was overwritten"
        )
    leaves, treedef = jax.tree.flatten(opt_state)
    stored = [saved[f"opt_state/{i:04d}"] for i in range(len(leaves))]
    for i, (a, b) in enumerate(zip(stored, leaves, strict=True)):
        if a.shape != b.shape:
            raise ValueError(
                f"{path}: optimizer state leaf {i} has shape {a.shape}, expected {b.shape}"
            )
    opt_state = jax.tree.unflatten(
        treedef, [jnp.asarray(a, b.dtype) for a, b in zip(stored, leaves, strict=True)]
    )
    params = {name: saved[f"params/{name}"] for name in params}
    best = {name: saved[f"best/{name}"] for name in params}
    history = {name: list(saved[f"history/{name}"]) for name in columns}
    return (
        int(saved["step"]),
        params,
        opt_state,
        best,
        saved["best_total"],
        saved["best_step"],
        saved["improved_step"],
        history,
    )
