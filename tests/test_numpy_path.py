"""The planner in NumPy (``lspb_jax.plan_numpy``, ``evaluate_numpy``) and the C MuJoCo
objective that uses it: flags instead of errors, bit-identical grid evaluation, no compile.
Its answers against the float64 reference are tests/test_plan.py's "numpy" cases."""

import dataclasses
import importlib
import itertools
import re

import jax
import numpy as np
import pytest
import reference
from hypothesis import given
from strategies import plan_inputs

import lspb_jax
import mjx_hand


def test_plan_numpy_gives_numpy_arrays_in_the_inputs_dtype():
    """(Its values against the float64 reference: tests/test_plan.py, the "numpy" cases.)"""
    points = np.array([[0.0, 1.0], [1.0, -1.0], [2.0, 0.5]])
    planned = lspb_jax.plan_numpy(points, np.ones(2), 10.0)
    assert all(isinstance(x, np.ndarray) for x in planned)
    assert planned.points.dtype == np.float64
    sample = lspb_jax.evaluate_numpy(planned, np.linspace(0, 2, 5))
    assert all(isinstance(x, np.ndarray) and x.dtype == np.float64 for x in sample)


@given(plan_inputs(batch_shapes=[(3,)]))
def test_plan_numpy_from_a_moving_start(inputs):
    """From an initial velocity: starts at the first point with that velocity, passes
    continuously, and ends at the last point at rest (the reference plans from rest only)."""
    points, durations, accels = inputs
    rng = np.random.default_rng(points.size)
    v0 = rng.uniform(-0.2, 0.2, points[..., 0, :].shape)
    planned = lspb_jax.plan_numpy(points, durations, 4.0 * accels, initial_velocity=v0)
    ok = planned.feasible
    # Not vacuous: from a slow start most joints are feasible (at least a third in 300
    # examples), and the flags are the JAX planner's.
    assert ok.any()
    on_jax = jax.jit(lspb_jax.plan)(points, durations, 4.0 * accels, initial_velocity=v0)
    np.testing.assert_array_equal(ok, np.asarray(on_jax.feasible))
    start = lspb_jax.evaluate_numpy(planned, 0.0)
    np.testing.assert_allclose(start.q[ok], points[..., 0, :][ok], atol=1e-12)
    np.testing.assert_allclose(start.qd[ok], v0[ok], atol=1e-12)
    end = lspb_jax.evaluate_numpy(planned, planned.duration[:, None] - 1e-9)
    np.testing.assert_allclose(end.q[:, 0][ok], points[..., -1, :][ok], atol=1e-7)
    # 1 ns before the end the last blend is |a| x 1 ns from rest.
    last = np.abs(planned.blend_accels[:, -1])
    assert np.all(np.abs(end.qd[:, 0])[ok] <= 1.01 * last[ok] * 1e-9 + 1e-12)
    t = np.linspace(0.0, float(np.max(planned.duration)), 2001)
    q = lspb_jax.evaluate_numpy(planned, t).q
    step = np.max(np.abs(np.diff(q, axis=-2)), axis=-2)  # no jumps: speed x dt at most
    speed = np.max(np.abs(planned.linear_velocities), axis=-2) + np.abs(v0)
    assert np.all(step[ok] <= 1.01 * speed[ok] * (t[1] - t[0]) + 1e-12)


@given(plan_inputs(feasible=False, batch_shapes=[(), (3,), (2, 3)]))
def test_evaluate_numpy_on_a_grid_is_the_select_chain_bit_for_bit(inputs):
    """The ascending-grid path (count each sample's segment, then gather) against the
    select chain it replaces, in float32, on plans with overlapping (infeasible) blends
    too, at times before 0, after the end, and exactly at segment starts."""
    points, durations, accels = (x.astype(np.float32) for x in inputs)
    planned = lspb_jax.plan_numpy(points, durations, accels)
    starts = np.unique(planned.segment_start_times)
    rng = np.random.default_rng(points.size)
    extra = rng.uniform(-0.2, float(np.max(planned.duration)) + 0.3, 50).astype(np.float32)
    t = np.sort(np.concatenate([starts[:40], extra, planned.duration.reshape(-1)]))
    fast = lspb_jax.evaluate_numpy(planned, t)
    shaped = t.reshape((1,) * len(planned.batch_shape) + t.shape)
    chain = importlib.import_module("lspb_jax.evaluate")._select_chain(planned, shaped)
    for x, y in zip(fast, chain, strict=True):
        np.testing.assert_array_equal(x, y)
    unsorted = lspb_jax.evaluate_numpy(planned, t[::-1])  # the select chain itself
    np.testing.assert_array_equal(unsorted.q[..., ::-1, :], fast.q)


def test_evaluate_numpy_on_a_grid_with_many_segments():
    """70 via points (139 segments, more than an int8 segment count holds)."""
    rng = np.random.default_rng(2)
    points = rng.uniform(-1, 1, (2, 70, 3))
    planned = lspb_jax.plan_numpy(points, np.full(69, 1.0), 50.0)
    t = np.linspace(-0.5, 70.0, 700)
    fast = lspb_jax.evaluate_numpy(planned, t)
    chain = importlib.import_module("lspb_jax.evaluate")._select_chain(planned, t[None])
    for x, y in zip(fast, chain, strict=True):
        np.testing.assert_array_equal(x, y)


def test_entry_points_refuse_strings_and_none_by_name():
    """lspb and time_optimal worked out the dtype before checking types: TypeErrors."""
    for fn, args, message in [
        (lspb_jax.lspb, (0.0, 1.0, 1.0, "2", 0.5), "accel must be an array of floats, got str"),
        (lspb_jax.lspb, (0.0, [1.0, None], 1.0, 2.0, 0.5), "qf must be an array of floats"),
        (lspb_jax.time_optimal, (np.zeros((3, 2)), "2", 20.0), "max_velocity must be an array"),
    ]:
        with pytest.raises(ValueError, match=re.escape(message)):
            fn(*args)


def test_plan_numpy_float32_agrees_with_the_jitted_plan_to_rounding():
    rng = np.random.default_rng(7)
    points = rng.uniform(-1, 1, (64, 5, 12)).astype(np.float32)
    durations = rng.uniform(0.3, 1.5, (64, 4)).astype(np.float32)
    accels = reference.feasible_accels(points, durations, 2.0).astype(np.float32)
    fast = lspb_jax.plan_numpy(points, durations, accels)
    jitted = jax.jit(lspb_jax.plan)(points, durations, accels)
    assert fast.points.dtype == np.float32
    np.testing.assert_array_equal(fast.feasible, np.asarray(jitted.feasible))
    for name in ("blend_times", "linear_times", "linear_velocities", "anchor_positions"):
        np.testing.assert_allclose(getattr(fast, name), getattr(jitted, name), atol=1e-5)
    t = np.linspace(-0.1, 6.1, 300, dtype=np.float32)
    a, b = lspb_jax.evaluate_numpy(fast, t), lspb_jax.evaluate(jitted, t)
    np.testing.assert_allclose(a.q, b.q, atol=1e-5)
    assert a.q.dtype == np.float32


def test_plan_numpy_flags_a_bad_element_and_leaves_the_others():
    rng = np.random.default_rng(1)
    points = rng.uniform(-1, 1, (3, 4, 2))
    durations = rng.uniform(0.5, 1.0, (3, 3))
    accels = reference.feasible_accels(points, durations, 3.0)
    clean = lspb_jax.plan_numpy(points, durations, accels)
    bad_points, bad_durations = points.copy(), durations.copy()
    bad_points[1, 2, 0] = np.nan
    bad_durations[2, 0] = -1.0
    with np.errstate(all="raise"):  # nothing warns either
        flagged = lspb_jax.plan_numpy(bad_points, bad_durations, accels)
    np.testing.assert_array_equal(flagged.feasible, [[True, True], [False, True], [False, False]])
    for x, y in zip(clean, flagged, strict=True):
        np.testing.assert_array_equal(x[0], y[0])
    assert all(np.all(np.isfinite(x)) for x in flagged)


def test_plan_numpy_shapes_types_and_broadcasting():
    points = np.array([[0.0, 1.0], [1.0, -1.0], [2.0, 0.0]])  # (n=3, J=2)
    planned = lspb_jax.plan_numpy(points, np.ones((4, 2)), 10)  # accels: a Python int
    assert planned.batch_shape == (4,) and planned.points.dtype == np.float64
    np.testing.assert_array_equal(planned.points[3], points)
    # A Python number does not widen float32 arrays (it did: the plan came out float64).
    single = lspb_jax.plan_numpy(points.astype(np.float32), np.ones(2, np.float32), 10.0)
    assert single.points.dtype == np.float32
    assert lspb_jax.evaluate_numpy(single, 0.5).q.dtype == np.float32
    # The same checks as plan: shapes and types refused by name (plan_numpy turned None
    # into NaN, parsed a string and dropped complex parts; plan raised TypeErrors for
    # None in a list and for a string).
    for fn, (args, message) in itertools.product(
        (lspb_jax.plan, lspb_jax.plan_numpy),
        [
            ((points, np.ones(3), 10.0), "durations must have shape (..., n-1) = (..., 2)"),
            ((points, np.ones(2), np.ones((2, 2))), "accels (2, 2) (broadcastable to (..., n, J))"),
            ((points, np.ones(2), None), "accels must be an array of floats, got NoneType"),
            (
                (points, [1.0, None], 10.0),
                "durations must be an array of floats, got object values",
            ),
            ((points, np.ones(2), "20"), "accels must be an array of floats, got str"),
            ((points, np.ones(2), np.full(3, 10 + 1j)), "accels has dtype complex128"),
            ((points > 0, np.ones(2), 10.0), "points has dtype bool"),
        ],
    ):
        with pytest.raises(ValueError, match=re.escape(message)):
            fn(*args)
    # Python ints in lists are numbers, as a Python int is.
    assert lspb_jax.plan_numpy([[0, 1], [1, 2]], [1], 10).feasible.all()
    with pytest.raises(ValueError, match="takes a plan of NumPy arrays"):
        lspb_jax.evaluate_numpy(lspb_jax.plan(points, np.ones(2), 10.0), 0.5)
    with pytest.raises(ValueError, match=r"t\[1\] = nan is not finite"):
        lspb_jax.evaluate_numpy(planned, [0.0, np.nan])
    with pytest.raises(ValueError, match=re.escape("t has batch dimensions (2,) that do not")):
        lspb_jax.evaluate_numpy(planned, np.zeros((2, 5)))
    with pytest.raises(ValueError, match="t has dtype int64"):
        lspb_jax.evaluate_numpy(planned, np.arange(3))


def test_c_mujoco_objective_compiles_nothing():
    """The forward path of the ``"mujoco"`` backend plans, evaluates and scores in NumPy:
    a fresh objective's first call starts no XLA compile (it started two before, 1.3-2.2 s
    of a 64-setting sweep's 2.5-3.5 s on a 2-core CPU: BENCHMARKS.md section 10)."""
    hand = mjx_hand.Hand.load()
    task = mjx_hand.default_task(hand)
    objective = mjx_hand.Objective.create(hand, task, backend="mujoco", lift_height=0.06)
    compiles = []

    def listen(event, duration, **_):
        if "compile" in event:
            compiles.append(event)

    jax.monitoring.register_event_duration_secs_listener(listen)
    try:
        evaluation = objective(task.durations[None], task.accels[None])
    finally:
        jax.monitoring.unregister_event_duration_listener(listen)
    assert compiles == []
    assert isinstance(evaluation.cost.total, np.ndarray)
    assert evaluation.cost.total.dtype == np.float32
    assert evaluation.feasible[0] and evaluation.success[0] == 1.0
    # One setting: 0-d arrays (not NumPy scalars), as a batch's fields are arrays.
    one = objective(task.durations, task.accels)
    for field in (one.cost.total, one.feasible, one.success, *one.cost.terms.values()):
        assert isinstance(field, np.ndarray) and field.shape == ()
    np.testing.assert_array_equal(one.cost.total, evaluation.cost.total[0])
    # float64 targets (an Objective built directly, not by create) still score in float32,
    # as on MJX (the cost was float64, every term promoted by the targets).
    wide = dataclasses.replace(objective, targets=np.asarray(objective.targets, np.float64))
    scored = wide(task.durations[None], task.accels[None])
    assert {x.dtype for x in (scored.cost.total, *scored.cost.terms.values())} == {
        np.dtype(np.float32)
    }
    np.testing.assert_allclose(scored.cost.total, evaluation.cost.total, rtol=1e-6)
