"""One search space for every method: gradient descent, random search, CEM and grids.

A :class:`Space` maps unit coordinates ``u`` in ``[0, 1]^D`` to valid plan
settings ``(durations, accels)`` around a start (a task's timing), smoothly
and one to one, so that sampling methods and gradient descent search exactly
the same set:

- ``"full"``: one coordinate per segment duration, ``base * (lo + (hi - lo) u)``
  with ``duration_range = (lo, hi)``, and one per blend acceleration (via
  point and coordinate), a factor over the sufficient bound of
  :func:`lspb_jax.accels_from_params`, log-uniform in ``accel_range``;
- ``"2d"``: one time scale for every segment and one factor for every blend;
- ``"3d"``: ``"2d"`` with the last segment timed on its own (its own time
  scale: for :func:`mjx_hand.pick_task`, the lift), ``(time, blend, last time)``.

:func:`gradient_descent` runs batched multi-start Adam or L-BFGS on ``logit(u)``
(each element on its own: per-element clipping and its own step), one jitted
``value_and_grad`` program for all steps. :func:`random_search`,
:func:`cross_entropy` and :func:`grid` sample the box. Each method returns the
best-so-far curve per seed against rollouts; :func:`bootstrap_median` gives the
median over seeds with a percentile bootstrap interval.

Dimensions: ``S`` seeds (or starts), ``D`` coordinates, ``n`` via points,
``J`` planned coordinates.
"""

from __future__ import annotations

import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

import lspb_jax
from lspb_jax import _validate
from mjx_hand import _checks
from mjx_hand.tune import (
    check_perturbations,
    clip_per_element,
    finite_mean,
    perturbation_noise,
)

_MARGIN = 0.05  # accels_from_params' default margin: factor = 1 + margin + softplus(theta)


class Space(NamedTuple):
    """Unit coordinates -> plan settings (see the module doc)."""

    points: np.ndarray
    """(n, J) via points."""
    durations: np.ndarray
    """(n-1,) the start's segment durations [s] (scaled by ``duration_range``)."""
    kind: str
    """``"full"``, ``"2d"`` or ``"3d"``."""
    duration_range: tuple[float, float] = (0.5, 1.5)
    accel_range: tuple[float, float] = (1.1, 8.0)
    """Blend acceleration factors over the sufficient bound, low and high."""

    @property
    def dims(self) -> int:
        if self.kind in ("2d", "3d"):
            return int(self.kind[0])
        return len(self.durations) + self.points.size

    def decode(self, u):
        """(..., D) unit coordinates -> (durations (..., n-1), accels (..., n, J)).

        Coordinates outside [0, 1] are outside the box: a ValueError names the first one
        when ``u`` is concrete; under jit nothing is checked, and they decode by the same
        formulas to settings outside the box (NaN where a blend factor falls below its floor
        ``1 + 0.05``)."""
        if _validate.is_concrete(u):
            _check_unit("u", u)
        u = jnp.asarray(u)
        if u.shape[-1:] != (self.dims,):  # static, so checked under jit too
            raise ValueError(f"u has shape {u.shape}; its last axis must be the {self.dims} dims")
        n, J = self.points.shape
        low, high = self.duration_range
        if self.kind == "2d":
            time_u = jnp.broadcast_to(u[..., :1], (*u.shape[:-1], n - 1))
            accel_u = jnp.broadcast_to(u[..., 1:2, None], (*u.shape[:-1], n, J))
        elif self.kind == "3d":
            time_u = jnp.concatenate(
                [jnp.broadcast_to(u[..., :1], (*u.shape[:-1], n - 2)), u[..., 2:3]], axis=-1
            )
            accel_u = jnp.broadcast_to(u[..., 1:2, None], (*u.shape[:-1], n, J))
        elif self.kind == "full":
            time_u = u[..., : n - 1]
            accel_u = u[..., n - 1 :].reshape(*u.shape[:-1], n, J)
        else:
            raise ValueError(f"kind = {self.kind!r} must be 'full', '2d' or '3d'")
        base = jnp.broadcast_to(jnp.asarray(self.durations, u.dtype), time_u.shape)
        durations = base * (low + (high - low) * time_u)
        f_low, f_high = np.log(self.accel_range[0]), np.log(self.accel_range[1])
        factor = jnp.exp(f_low + (f_high - f_low) * accel_u)
        theta = _inverse_softplus(factor - 1.0 - _MARGIN)
        points = jnp.broadcast_to(jnp.asarray(self.points), (*u.shape[:-1], n, J))
        return durations, lspb_jax.accels_from_params(points, durations, theta, margin=_MARGIN)

    def encode_start(self) -> np.ndarray:
        """(D,) the coordinates of the start's durations with every blend factor at the
        geometric middle of ``accel_range``."""
        low, high = self.duration_range
        time_u = (1.0 - low) / (high - low)
        if self.kind == "2d":
            return np.array([time_u, 0.5])
        if self.kind == "3d":
            return np.array([time_u, 0.5, time_u])
        return np.concatenate(
            [np.full(len(self.durations), time_u), np.full(self.points.size, 0.5)]
        )

    def check(self) -> None:
        """A ValueError for a kind, shape or range that does not make a search box."""
        if self.kind not in ("full", "2d", "3d"):
            raise ValueError(f"kind = {self.kind!r} must be 'full', '2d' or '3d'")
        points, durations = np.asarray(self.points), np.asarray(self.durations)
        if points.ndim != 2 or points.shape[0] < 2 or durations.shape != (points.shape[0] - 1,):
            raise ValueError(
                f"points {points.shape} and durations {durations.shape} must be (n >= 2, J) "
                "and (n-1,)"
            )
        if self.kind == "3d" and points.shape[0] < 3:
            raise ValueError(
                f"kind '3d' times the last segment apart from the others: it needs n >= 3 via "
                f"points, got {points.shape[0]}"
            )
        _validate.check_finite("points", points)
        _validate.check_finite("durations", durations)
        _validate.check_positive("durations", durations, "a segment duration")
        low, high = self.duration_range
        if not 0 < low <= 1 <= high < np.inf:
            raise ValueError(
                f"duration_range = {self.duration_range} must satisfy 0 < low <= 1 <= high"
            )
        a_low, a_high = self.accel_range
        if not 1.0 + _MARGIN < a_low < a_high < np.inf:
            raise ValueError(
                f"accel_range = {self.accel_range} must satisfy {1 + _MARGIN} < low < high"
            )


def _check_call(space: Space, u=None, what: str = "start", **counts) -> None:
    """Check ``space``, each of ``counts`` (an int >= 1) and ``u``'s last axis (its dims)."""
    space.check()
    for name, value in counts.items():
        _checks.integer(name, value)
    if u is not None and np.shape(u)[-1:] != (space.dims,):
        raise ValueError(
            f"{what} has shape {np.shape(u)}; its last axis must be the space's {space.dims} dims"
        )
    if u is not None:
        _check_unit(what, u)


def _check_unit(name: str, u) -> None:
    """A ValueError naming the first of ``u``'s unit coordinates outside [0, 1] (or NaN)."""
    given = np.asarray(u)
    values = given.astype(np.float64)
    bad = ~(np.isfinite(values) & (values >= 0.0) & (values <= 1.0))
    index = _validate.first_index(bad)
    if index is not None:
        raise ValueError(
            f"{_validate.element(name, index)} = {given[index]!s} must be a unit coordinate "
            f"in [0, 1]{_validate.more(bad)}"
        )


def _inverse_softplus(y):
    return y + jnp.log(-jnp.expm1(-y))  # log(exp(y) - 1), stable for large y


class SearchResult(NamedTuple):
    """Best-so-far per seed against evaluations."""

    best: np.ndarray
    """(S, E) best total cost after each evaluation (of one setting)."""
    best_u: np.ndarray
    """(S, D) the best setting found, per seed."""
    seconds: np.ndarray
    """(E,) wall time [s] after each evaluation (compile excluded)."""
    rollouts_per_evaluation: float
    """Forward-rollout equivalents one evaluation of one setting costs."""
    extra: dict | None = None
    """Method-specific logs (gradient: compile seconds, probe cosines, zeroed gradients)."""


def _result(values, points, seconds, per_evaluation, extra=None) -> SearchResult:
    """Values (S, E) at points (S, E, D): best-so-far, and each seed's best point."""
    values = np.where(np.isfinite(values), values, np.inf)  # non-finite never counts as best
    best = np.argmin(values, axis=1)
    return SearchResult(
        np.minimum.accumulate(values, axis=-1),
        points[np.arange(len(values)), best],
        np.asarray(seconds),
        float(per_evaluation),
        extra,
    )


def random_search(evaluate, space: Space, seeds: int, budget: int, *, batch: int = 16, seed=0):
    """Uniform samples of the box; ``budget`` evaluations per seed, in rounds of ``batch``."""
    _check_call(space, seeds=seeds, budget=budget, batch=batch)
    rng = np.random.default_rng([seed, 7])
    values, points, seconds = [], [], []
    clock = time.perf_counter()
    for begin in range(0, budget, batch):
        size = min(batch, budget - begin)
        u = rng.uniform(size=(seeds, size, space.dims))
        values.append(evaluate(u.reshape(-1, space.dims)).reshape(seeds, size))
        points.append(u)
        seconds += [time.perf_counter() - clock] * size
    return _result(np.concatenate(values, 1), np.concatenate(points, 1), seconds, 1.0)


def grid(evaluate, space: Space, budget: int):
    """A k x k grid of cell centres (``k = floor(sqrt(budget))``) of the 2-D box, in one batch."""
    _check_call(space, budget=budget)
    if space.dims != 2:
        raise ValueError(f"grid needs a 2-D space; this one has {space.dims} dimensions")
    k = int(np.floor(np.sqrt(budget)))
    axis = (np.arange(k) + 0.5) / k
    u = np.stack(np.meshgrid(axis, axis, indexing="ij"), -1).reshape(-1, 2)
    clock = time.perf_counter()
    values = evaluate(u)
    elapsed = time.perf_counter() - clock
    return _result(values[None], u[None], np.full(len(u), elapsed), 1.0)


def cross_entropy(
    evaluate, space: Space, seeds: int, budget: int, *, population: int = 16, elite: float = 0.25,
    start=None, spread: float = 1.5, seed: int = 0,
):  # fmt: skip
    """CEM on ``logit(u)``: a diagonal Gaussian per seed, refitted to its best ``elite`` fraction
    of each generation of ``population`` samples, ``budget // population`` generations."""
    _check_call(space, start, seeds=seeds, population=population)
    _checks.real("elite", elite, above=0.0)
    if elite > 1.0:
        raise ValueError(f"elite = {elite} must be a fraction in (0, 1]")
    _checks.real("spread", spread, above=0.0)
    if budget < population:
        raise ValueError(f"budget = {budget} must be at least population = {population}")
    rng = np.random.default_rng([seed, 11])
    D = space.dims
    mean = np.broadcast_to(
        _logit(space.encode_start() if start is None else start), (seeds, D)
    ).copy()
    std = np.full((seeds, D), spread)
    keep = max(2, int(round(elite * population)))
    values, points, seconds = [], [], []
    clock = time.perf_counter()
    for _ in range(budget // population):
        z = mean[:, None] + std[:, None] * rng.standard_normal((seeds, population, D))
        u = _sigmoid(z)
        v = evaluate(u.reshape(-1, D)).reshape(seeds, population)
        order = np.argsort(np.where(np.isfinite(v), v, np.inf), axis=1)[:, :keep]
        chosen = np.take_along_axis(z, order[..., None], axis=1)
        mean, std = chosen.mean(1), chosen.std(1) + 1e-3
        values.append(v)
        points.append(u)
        seconds += [time.perf_counter() - clock] * population
    return _result(np.concatenate(values, 1), np.concatenate(points, 1), seconds, 1.0)


def gradient_descent(
    loss, space: Space, starts: np.ndarray, steps: int, *, learning_rate: float = 0.3,
    clip_norm: float = 1.0, rollouts_per_step: float | None = 1.0, directions: int = 0,
    forward=None, probe_every: int = 4, seed: int = 0, forward_seconds: float | None = None,
    budget: float | None = None, method: str = "adam", memory_size: int = 10,
    linesearch_steps: int = 8, softening=None, perturbations: int = 0, sigma: float = 0.25,
):  # fmt: skip
    """Batched multi-start Adam or L-BFGS on ``z = logit(u)``, from ``starts (S, D)`` unit
    coordinates.

    ``loss(durations, accels) -> (S,) totals`` is differentiated (one jitted
    ``value_and_grad`` over the batch: each element's gradient is its own). The
    learning rate follows a cosine decay to 10% over ``steps``. ``method``:

    - ``"adam"``: :func:`mjx_hand.tune.clip_per_element` clips each element's
      gradient on its own, then Adam;
    - ``"lbfgs"``: ``optax.lbfgs`` per element, through ``jax.vmap``, so each
      element keeps its own curvature pairs and line search: the direction
      (the last ``memory_size`` steps), clipped to norm
      ``clip_norm`` (clipping the gradient instead would corrupt the pairs), then
      optax's zoom line search (at most ``linesearch_steps`` evaluations, each a
      ``value_and_grad`` of the element's loss inside the step; the learning
      rate is not used). A step therefore costs up to ``1 + linesearch_steps``
      gradient evaluations, which the measured ``rollouts_per_step`` counts.
      Without the line search L-BFGS climbed on ``logit(u)``, where the
      sigmoid's curvature turns the pairs' ``s.y`` negative.
    ``rollouts_per_step``: forward evaluations one element's step costs; None:
    measured, the median step time over ``forward_seconds`` (the time of a
    forward pass, on the same device, of the batch a step evaluates: ``S``
    settings, or ``K * S`` with perturbations, the ratio then times ``K``), and
    the run stops before a step that would take an element past ``budget``
    forward evaluations (it always takes one).

    With ``directions`` > 0 and ``forward(u (N, D)) -> (N,)`` (a forward-only
    evaluation), every ``probe_every`` steps it compares the autodiff
    directional derivatives along that many random unit directions with
    central differences at the step's scale (the learning rate; with
    perturbations their ``sigma``, the scale the averaged gradient describes)
    and logs their cosine (``extra["cosine"]``, per element; not counted in the
    budget).

    ``softening``: ``progress -> factor >= 1`` (e.g. :func:`annealed_softening`),
    ``progress`` in [0, 1] being the steps done over ``steps``, or with a
    ``budget`` and a known step cost the budget spent. The gradient is then
    taken with every contact that many times softer: ``loss(durations, accels,
    factor)``, to pass on to ``Objective.evaluate``'s ``contact_softening`` (a
    traced argument of the one compiled step). The values recorded are
    ``forward``'s (required) on the model as it is, one forward evaluation more
    per step, counted in the step's cost. ``extra["softening"]``: the factor
    at each step.

    ``perturbations`` ``K`` > 0 (even; Adam only): the gradient of the cost
    smoothed by a Gaussian of width ``sigma`` in ``z``, estimated as the mean of
    the autodiff gradients at ``K`` points ``z + sigma eps`` per element, in
    antithetic pairs (``eps`` and ``-eps``, drawn from ``seed``). Where contact
    makes the cost jagged at the step's scale, this is the slope of the cost
    averaged over the neighbourhood the step moves in. A perturbation whose
    gradient is not finite is left out of its element's mean (and counted in
    ``extra["zeroed"]``). The iterate itself is not evaluated: each step records
    the lowest of its ``K`` evaluated settings (and that setting), so the
    best-so-far is over settings the method actually rolled out; with
    ``softening`` it records ``forward`` at the iterate instead, as above. A
    step costs ``K`` plain ones (a given ``rollouts_per_step`` must count it).
    """
    if np.ndim(starts) != 2:
        raise ValueError(f"starts has shape {np.shape(starts)}; expected (S, {space.dims})")
    _check_call(space, starts, "starts", steps=steps)
    _checks.real("learning_rate", learning_rate, above=0.0)
    if rollouts_per_step is None and forward_seconds is None:
        raise ValueError("rollouts_per_step=None (measured) needs forward_seconds")
    S, D = starts.shape
    K, sigma = check_perturbations(perturbations, sigma)
    if K and method != "adam":
        raise ValueError(
            f"perturbations need method='adam' (got {method!r}): L-BFGS's line search "
            "evaluates the unsmoothed cost along its direction"
        )
    if softening is not None and forward is None:
        raise ValueError(
            "softening needs forward (a forward-only evaluation on the model as it is): "
            "every iterate is scored without softening"
        )
    schedule = optax.cosine_decay_schedule(learning_rate, max(steps, 1), alpha=0.1)
    if method == "adam":
        optimizer = optax.chain(clip_per_element(clip_norm), optax.adam(schedule))
    elif method == "lbfgs":
        optimizer = optax.lbfgs(
            memory_size=memory_size,
            linesearch=optax.chain(  # the direction clipped, then the line search
                optax.clip_by_global_norm(clip_norm),
                optax.scale_by_zoom_linesearch(max_linesearch_steps=linesearch_steps),
            ),
        )
    else:
        raise ValueError(f"method must be 'adam' or 'lbfgs'; got {method!r}")

    def objective(z, factor):
        settings = space.decode(jax.nn.sigmoid(z))
        return loss(*settings) if softening is None else loss(*settings, factor)

    def total(z, factor):
        values = objective(z, factor)
        return jnp.sum(values), values

    def gradient(z, factor, noise):
        """(values, grad, zeroed): values (S,), or (S, K) at ``z + sigma noise``; grad
        (S, D), with perturbations the mean of each element's finite ones."""
        if not K:
            (_, values), grad = jax.value_and_grad(total, has_aux=True)(z, factor)
            bad = ~jnp.isfinite(grad)
            return values, jnp.where(bad, 0.0, grad), jnp.sum(bad, axis=-1)
        # Element-major (s * K + k), so a batch split over devices keeps each element's own.
        perturbed = (z[:, None] + sigma * noise).reshape(S * K, D)
        (_, values), rows = jax.value_and_grad(total, has_aux=True)(perturbed, factor)
        zeroed = jnp.sum(~jnp.isfinite(rows.reshape(S, K * D)), axis=1)
        return values.reshape(S, K), finite_mean({"z": rows}, K)["z"], zeroed

    def update(grad, state, z, values, factor):
        if method == "adam":
            return optimizer.update(grad, state, z)

        def element_value(z_row):  # one element's loss, for its line search
            return objective(z_row[None], factor)[0]

        def one(g, s, p, v):
            return optimizer.update(g, s, p, value=v, grad=g, value_fn=element_value)

        return jax.vmap(one)(grad, state, z, values)  # each element on its own

    @jax.jit
    def step(z, state, factor, noise):
        values, grad, zeroed = gradient(z, factor, noise)
        updates, state = update(grad, state, z, values, factor)
        return optax.apply_updates(z, updates), state, values, grad, zeroed

    def factor_at(k):
        if softening is None:
            return jnp.float32(1.0)
        progress = k / max(steps, 1)
        if budget is not None and ratio is not None:
            progress = min(k * ratio / budget, 1.0)
        value = float(softening(progress))
        if not value >= 1.0:
            raise ValueError(f"softening({progress}) = {value}; the factor must be >= 1")
        return jnp.float32(value)

    z = jnp.asarray(_logit(starts), jnp.float32)
    state = optimizer.init(z) if method == "adam" else jax.vmap(optimizer.init)(z)
    scoring = 0.0 if softening is None else 1.0  # the unsoftened forward pass per step
    ratio = None if rollouts_per_step is None else rollouts_per_step + scoring
    step_seconds = []
    compile_clock = time.perf_counter()

    def noise_at(k):  # (S, K, D) antithetic pairs; (S, 0, D) without perturbations
        if not K:
            return jnp.zeros((S, 0, D), jnp.float32)
        return jnp.asarray(perturbation_noise({"z": z}, ["z"], K, seed, k)["z"])

    step = step.lower(z, state, factor_at(0), noise_at(0)).compile()
    compile_seconds = time.perf_counter() - compile_clock
    rng = np.random.default_rng([seed, 13])
    values, points, seconds, cosines, zeroed, factors = [], [], [], [], [], []
    clock = time.perf_counter()
    for k in range(steps):
        before = np.asarray(z)
        begin = time.perf_counter()
        factor = factor_at(k)
        noise = noise_at(k)
        z, state, v, g, bad = step(z, state, factor, noise)
        v, g = np.asarray(v), np.asarray(g)
        step_seconds.append(time.perf_counter() - begin)
        point = _sigmoid(before)
        if softening is not None:  # scored on the model as it is: one forward evaluation
            v = np.asarray(forward(point), v.dtype)
        elif K:  # the lowest of the K settings evaluated around each element
            lowest = np.argmin(np.where(np.isfinite(v), v, np.inf), axis=1)  # (S,)
            v = v[np.arange(S), lowest]
            point = _sigmoid(before + sigma * np.asarray(noise)[np.arange(S), lowest])
        factors.append(float(factor))
        values.append(v)
        points.append(point)
        zeroed.append(np.asarray(bad))
        seconds.append(time.perf_counter() - clock)
        if rollouts_per_step is None:
            ratio = max(K, 1) * float(np.median(step_seconds)) / float(forward_seconds) + scoring
            if budget is not None and (k + 2) * ratio > budget:  # the next step would pass it
                break
        if directions and forward is not None and k % probe_every == 0:
            probe = time.perf_counter()
            scale = sigma if K else float(schedule(k))
            cosines.append(_probe(forward, before, g, directions, scale, rng))
            clock += time.perf_counter() - probe  # diagnostics are not the method's time
    extra = {
        "compile_seconds": compile_seconds,
        "cosine": np.asarray(cosines),
        "zeroed": np.stack(zeroed, 1),
        "softening": np.asarray(factors),
    }
    return _result(np.stack(values, 1), np.stack(points, 1), seconds, ratio, extra)


def annealed_softening(start: float, *, fraction: float = 0.75):
    """``progress -> factor`` for :func:`gradient_descent`'s ``softening``: ``start`` at
    progress 0, geometrically down to 1 at ``fraction`` of the run, then 1 (the model as it
    is) to the end."""
    if not start >= 1.0:
        raise ValueError(f"start must be >= 1 (1: no softening); got {start}")
    if not 0.0 < fraction <= 1.0:
        raise ValueError(f"fraction must be in (0, 1]; got {fraction}")

    def factor(progress):
        return float(start ** max(1.0 - progress / fraction, 0.0))

    return factor


def _probe(forward, z, grad, directions, scale, rng) -> np.ndarray:
    """(S,) cosine between autodiff and central-difference directional derivatives of each
    element along ``directions`` random unit directions, at step ``scale`` in z."""
    S, D = z.shape
    v = rng.standard_normal((S, directions, D))
    v /= np.linalg.norm(v, axis=-1, keepdims=True)
    plus = forward(_sigmoid(z[:, None] + scale * v).reshape(-1, D)).reshape(S, directions)
    minus = forward(_sigmoid(z[:, None] - scale * v).reshape(-1, D)).reshape(S, directions)
    estimate = (plus - minus) / (2 * scale)
    autodiff = np.einsum("sd,skd->sk", grad, v)
    norms = np.linalg.norm(estimate, axis=-1) * np.linalg.norm(autodiff, axis=-1)
    return np.where(norms > 0, np.sum(estimate * autodiff, -1) / np.maximum(norms, 1e-30), np.nan)


def perturbed_starts(space: Space, count: int, *, spread: float = 0.5, seed: int = 0):
    """(count, D) unit coordinates: the start (:meth:`Space.encode_start`) first, then
    ``count - 1`` perturbations of it by ``spread`` standard deviations in ``logit(u)``."""
    rng = np.random.default_rng([seed, 17])
    start = _logit(space.encode_start())
    z = start + spread * rng.standard_normal((count, space.dims))
    z[0] = start
    return _sigmoid(z)


def bootstrap_median(samples: np.ndarray, *, resamples: int = 2000, level: float = 0.95, seed=0):
    """Median over axis 0 (seeds) and its percentile bootstrap interval: (median, low, high)."""
    samples = np.asarray(samples, float)
    rng = np.random.default_rng(seed)
    index = rng.integers(0, samples.shape[0], (resamples, samples.shape[0]))
    medians = np.median(samples[index], axis=1)
    tail = 100 * (1 - level) / 2
    return (
        np.median(samples, axis=0),
        np.percentile(medians, tail, axis=0),
        np.percentile(medians, 100 - tail, axis=0),
    )


def _logit(u):
    u = np.clip(np.asarray(u, float), 1e-6, 1 - 1e-6)
    return np.log(u) - np.log1p(-u)


def _sigmoid(z):
    return 1.0 / (1.0 + np.exp(-np.asarray(z, float)))
