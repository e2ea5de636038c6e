"""The feasibility-preserving parametrization: every parameter gives a valid plan."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from strategies import plan_inputs
from test_gradients import central_difference

import lspb_jax


@given(plan_inputs(max_joints=6), st.integers(0, 2**31), st.floats(0.1, 8.0))
def test_any_parameters_give_a_feasible_plan(inputs, seed, spread):
    points, _, _ = inputs
    rng = np.random.default_rng(seed)
    phi = rng.normal(0.0, spread, points.shape[:-2] + (points.shape[-2] - 1,))
    theta = rng.normal(0.0, spread, points.shape)
    durations = lspb_jax.durations_from_params(phi.astype(np.float32))
    accels = lspb_jax.accels_from_params(
        points.astype(np.float32), durations, theta.astype(np.float32)
    )
    planned = jax.jit(lspb_jax.plan)(points.astype(np.float32), durations, accels)
    assert np.all(planned.feasible)
    assert np.all(np.asarray(planned.linear_times) >= 0)
    assert np.all(np.asarray(durations) > 0)


def test_gradients_through_the_parametrization_match_finite_differences(x64):
    rng = np.random.default_rng(0)
    points = rng.uniform(-1, 1, (3, 5, 4))
    points[:, 2] = points[:, 1]  # a zero displacement
    t = jnp.linspace(0.0, 4.0, 64)

    def cost(phi, theta):
        durations = lspb_jax.durations_from_params(phi)
        accels = lspb_jax.accels_from_params(points, durations, theta)
        s = lspb_jax.evaluate(lspb_jax.plan(points, durations, accels), t)
        return jnp.mean(jnp.square(s.qdd)) * 1e-3 + jnp.mean(jnp.square(s.q)) + jnp.sum(durations)

    phi = rng.normal(0.0, 0.3, (3, 4))
    theta = rng.normal(0.0, 0.3, (3, 5, 4))
    grads = jax.grad(cost, argnums=(0, 1))(phi, theta)
    f = jax.jit(cost)
    for argnum, g in enumerate(grads):
        want = central_difference(f, (phi, theta), argnum)
        np.testing.assert_allclose(g, want, rtol=1e-5, atol=1e-6 * (1 + np.abs(want).max()))
    assert np.abs(grads[1]).max() > 1e-3  # the accelerations matter to this cost


def test_round_trip(x64):
    rng = np.random.default_rng(1)
    for n in (2, 5):
        points = rng.uniform(-1, 1, (n, 3))
        durations = rng.uniform(0.5, 1.0, n - 1)
        np.testing.assert_allclose(
            lspb_jax.durations_from_params(lspb_jax.durations_to_params(durations)),
            durations,
            rtol=1e-12,
        )
        theta = rng.normal(size=(n, 3))
        accels = lspb_jax.accels_from_params(points, durations, theta)
        back = lspb_jax.accels_to_params(points, durations, accels)
        np.testing.assert_allclose(back, theta, rtol=1e-8, atol=1e-8)


def test_bounds_are_tight_for_two_points():
    # n = 2: the bound is the single-segment minimum itself.
    bounds = lspb_jax.accel_bounds(np.array([[0.0], [1.0]]), np.array([2.0]))
    np.testing.assert_allclose(bounds[:, 0], [1.0, 1.0])


def test_round_trip_with_joints_at_rest():
    # Joint 1 holds still over the last segment, joint 0 never moves: zero bounds there.
    points = np.array([[0.0, 0.0, 0.1], [0.0, -0.4, 0.3], [0.0, -0.4, 0.5]], np.float32)
    durations = np.array([0.4, 0.3], np.float32)
    accels = 2.0 * np.asarray(lspb_jax.accel_bounds(points, durations)) + 1.0
    theta = lspb_jax.accels_to_params(points, durations, accels)
    assert np.all(np.isfinite(theta))
    back = np.asarray(lspb_jax.accels_from_params(points, durations, theta))
    assert np.all(np.isfinite(back)) and np.all(back > 0)
    assert np.all(lspb_jax.plan(points, durations, back).feasible)
    # Where the joint moves, the round trip is exact; where it rests, the plan is unchanged.
    moving = np.asarray(lspb_jax.accel_bounds(points, durations, accels[[0, -1]])) > 0
    np.testing.assert_allclose(back[moving], accels[moving], rtol=1e-5)
    t = np.linspace(0, 0.7, 50, dtype=np.float32)
    np.testing.assert_allclose(
        lspb_jax.evaluate(lspb_jax.plan(points, durations, back), t).q,
        lspb_jax.evaluate(lspb_jax.plan(points, durations, accels), t).q,
        atol=1e-6,
    )


def test_gradients_with_joints_at_rest_match_finite_differences(x64):
    # A zero bound used to give 0/0 inside accel_bounds: a NaN in reverse mode (0 * inf)
    # even for outputs that do not depend on it. Joint 0 barely moves, joint 1 rests
    # in the second segment.
    points = np.array([[0.0, 0.0, 0.1], [1e-9, -0.4, 0.3], [0.0, -0.4, 0.5]])
    durations = np.array([0.4, 0.3])
    theta = np.zeros((3, 3))

    def total(durations, theta):
        accels = lspb_jax.accels_from_params(points, durations, theta)
        plan = lspb_jax.plan(points, durations, accels)
        return jnp.sum(lspb_jax.evaluate(plan, jnp.linspace(0.01, 0.69, 41)).q) + jnp.sum(accels)

    f = jax.jit(total)
    for argnum, g in enumerate(jax.grad(total, argnums=(0, 1))(durations, theta)):
        want = central_difference(f, (durations, theta), argnum)
        np.testing.assert_allclose(g, want, rtol=1e-5, atol=1e-6 * (1 + np.abs(want).max()))
    jacobian = np.asarray(jax.jacrev(lambda d: lspb_jax.accel_bounds(points, d))(durations))
    bounds = jax.jit(lambda d: lspb_jax.accel_bounds(points, d))
    h = 1e-7
    for i in range(2):
        step = np.eye(2)[i] * h
        want = (np.asarray(bounds(durations + step)) - np.asarray(bounds(durations - step))) / (
            2 * h
        )
        np.testing.assert_allclose(
            jacobian[..., i], want, rtol=1e-5, atol=1e-6 * (1 + np.abs(want).max())
        )
    # And in the points of joints 1 and 2 (joint 0's |dq| kink is 1e-9 away, inside the
    # step): joint 1 still over the last segment, where the end blend at its own bound
    # (0/0) used to cut dq's link to the bound (d/dq was 1/td, not 1/(td (1 - rho/2)));
    # the interior bounds are smooth there (the end bounds, 2|dq|/..., have a kink).
    by_points = jax.jit(lambda p: lspb_jax.accel_bounds(p, durations))
    jacobian = np.asarray(jax.jacfwd(by_points)(points))
    for index in np.ndindex(points.shape[0], 2):
        index = (index[0], index[1] + 1)
        step = np.zeros_like(points)
        step[index] = h
        want = (np.asarray(by_points(points + step)) - np.asarray(by_points(points - step))) / (
            2 * h
        )
        np.testing.assert_allclose(
            jacobian[(slice(1, -1), ..., *index)], want[1:-1], rtol=1e-5,
            atol=1e-6 * (1 + np.abs(want).max()), err_msg=str(index),
        )  # fmt: skip


def test_eager_calls_run_one_program_per_shape_and_still_check_arguments():
    """The maps are jitted: eager calls with new values and the same shapes reuse one
    compiled program; a bad blend_fraction is still refused by name."""
    rng = np.random.default_rng(5)
    points = rng.uniform(-1, 1, (2, 4, 3)).astype(np.float32)
    durations = np.full((2, 3), 0.5, np.float32)
    before = lspb_jax.accels_from_params._cache_size()
    first = lspb_jax.accels_from_params(points, durations, np.zeros((2, 4, 3), np.float32))
    second = lspb_jax.accels_from_params(2 * points, durations, np.ones((2, 4, 3), np.float32))
    assert lspb_jax.accels_from_params._cache_size() == before + 1
    assert not np.array_equal(first, second)
    with pytest.raises(ValueError, match=r"blend_fraction = 0.9 must be in \(0, 2/3\]"):
        lspb_jax.accel_bounds(points, durations, blend_fraction=0.9)


@given(plan_inputs(max_joints=6), st.integers(0, 2**31), st.booleans())
def test_accel_bounds_numpy_is_the_jitted_bounds(x64, inputs, seed, given_ends):
    """The NumPy bounds (no compile: the C MuJoCo path's) are the jitted ones to rounding,
    with their own end accelerations or given ones, as NumPy arrays of the input dtype."""
    points, durations, accels = inputs
    ends = None
    if given_ends and points.shape[-2] >= 3:
        ends = np.concatenate([accels[..., :1, :], accels[..., -1:, :]], axis=-2)
    host = lspb_jax.accel_bounds_numpy(points, durations, ends)
    assert isinstance(host, np.ndarray) and host.dtype == np.float64
    device = np.asarray(lspb_jax.accel_bounds(points, durations, ends))
    np.testing.assert_allclose(host, device, rtol=1e-12, atol=1e-12)
    single = lspb_jax.accel_bounds_numpy(points.astype(np.float32), durations.astype(np.float32))
    assert single.dtype == np.float32
