"""Gradients of evaluated trajectories: finite differences, jacfwd vs jacrev, edge cases."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference

import lspb_jax


def random_plan(seed, n, joints):
    rng = np.random.default_rng(seed)
    points = rng.uniform(-1, 1, (n, joints))
    durations = rng.uniform(0.4, 1.2, n - 1)
    accels = reference.feasible_accels(points, durations, rng.uniform(1.5, 4.0, (n, joints)))
    return points, durations, accels


def objective(t, weights):
    def f(points, durations, accels):
        s = lspb_jax.evaluate(lspb_jax.plan(points, durations, accels), t)
        return jnp.sum(weights[0] * s.q + 0.1 * weights[1] * s.qd)

    return jax.jit(f)


def central_difference(f, args, argnum, h=1e-6):
    x = np.array(args[argnum], dtype=np.float64)
    grad = np.zeros_like(x)
    for index in np.ndindex(*x.shape):
        up, down = x.copy(), x.copy()
        up[index] += h
        down[index] -= h
        plus = list(args)
        minus = list(args)
        plus[argnum], minus[argnum] = up, down
        grad[index] = (float(f(*plus)) - float(f(*minus))) / (2 * h)
    return grad


@pytest.mark.parametrize("seed,n,joints", [(0, 2, 3), (1, 3, 2), (2, 5, 3), (3, 8, 2)])
def test_gradient_matches_finite_differences(x64, seed, n, joints):
    points, durations, accels = random_plan(seed, n, joints)
    duration = durations.sum()
    rng = np.random.default_rng(100 + seed)
    t = np.sort(rng.uniform(0.0, duration, 25))
    weights = rng.normal(size=(2, 25, joints))
    f = objective(t, weights)
    args = (points, durations, accels)
    grads = jax.grad(f, argnums=(0, 1, 2))(*args)
    for argnum, name in enumerate(("points", "durations", "accels")):
        want = central_difference(f, args, argnum)
        got = np.asarray(grads[argnum])
        assert np.all(np.isfinite(got)), name
        np.testing.assert_allclose(
            got, want, rtol=1e-5, atol=1e-6 * (1 + np.abs(want).max()), err_msg=name
        )


def test_jacfwd_equals_jacrev(x64):
    points, durations, accels = random_plan(4, 4, 2)
    t = np.linspace(0.05, durations.sum() - 0.05, 9)

    def f(points, durations, accels):
        s = lspb_jax.evaluate(lspb_jax.plan(points, durations, accels), t)
        return jnp.concatenate([s.q.reshape(-1), s.qd.reshape(-1)])

    for argnum in range(3):
        forward = jax.jacfwd(f, argnums=argnum)(points, durations, accels)
        reverse = jax.jacrev(f, argnums=argnum)(points, durations, accels)
        np.testing.assert_allclose(forward, reverse, rtol=1e-10, atol=1e-12)


def edge_cases():
    """Feasible inputs where a denominator, a root or a branch reaches its edge."""
    yield (
        "zero displacement",
        [[0.3, 0.0], [0.3, 1.0], [0.3, 1.0], [0.8, 0.5]],
        [1.0, 1.0, 1.0],
        20.0,
    )
    # Equally spaced collinear points: equal neighbouring velocities, zero-length blends.
    yield (
        "equal velocities",
        [[0.0], [1.0], [2.0], [3.0]],
        [1.0, 1.0, 1.0],
        [[10.0], [5.0], [5.0], [10.0]],
    )
    # n = 2 exactly at the minimum acceleration 4|dq|/td^2 (no linear segment).
    yield "minimum accel", [[0.0, 1.0], [1.0, -1.0]], [2.0], [[1.0, 2.0], [1.0, 2.0]]
    yield "no motion at all", [[0.5], [0.5]], [1.0], 1.0


@pytest.mark.parametrize("name,points,durations,accels", list(edge_cases()))
def test_gradient_finite_at_edges(name, points, durations, accels):
    points, durations = np.asarray(points, np.float32), np.asarray(durations, np.float32)
    accels = np.broadcast_to(np.asarray(accels, np.float32), points.shape)
    planned = lspb_jax.plan(points, durations, accels)
    assert np.all(planned.feasible), name
    # Include every switch time exactly, t = 0 and t = duration.
    t = jnp.concatenate(
        [planned.segment_start_times.reshape(-1), jnp.array([0.0, planned.duration])]
    )

    def f(points, durations, accels):
        s = lspb_jax.evaluate(lspb_jax.plan(points, durations, accels), t)
        return jnp.sum(s.q) + jnp.sum(s.qd) + jnp.sum(jnp.square(s.qdd))

    grads = jax.grad(f, argnums=(0, 1, 2))(points, durations, accels)
    for g in grads:
        assert np.all(np.isfinite(g)), (name, grads)
        assert np.max(np.abs(g)) < 1e4, (name, grads)  # finite *and* of sane size


def test_gradient_exact_at_minimum_accel(x64):
    # One-sided: just above the minimum only a sliver of linear segment appears
    # around td/2, so samples away from it change linearly in the acceleration.
    points = np.array([[0.0], [1.2]])
    durations = np.array([1.5])
    a_min = 4 * 1.2 / 1.5**2
    t = np.array([0.2, 0.6, 0.9, 1.3])

    def f(a):
        return lspb_jax.evaluate(lspb_jax.plan(points, durations, a), t).q[:, 0]

    jac = jax.jacfwd(f)(a_min)
    h = 1e-7
    np.testing.assert_allclose(jac, (f(a_min + h) - f(a_min)) / h, atol=1e-6)
