"""Gradients of evaluated trajectories: finite differences (of lspb_jax and of the reference), edge cases."""

import functools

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


def test_jacobian_matches_the_reference_differences(x64):
    """The whole Jacobian of the samples (reverse mode) against central differences of
    the independent float64 NumPy reference (tests/reference.py), not of lspb_jax."""
    points, durations, accels = random_plan(4, 4, 2)
    t = np.linspace(0.05, durations.sum() - 0.05, 9)

    def f(points, durations, accels):
        s = lspb_jax.evaluate(lspb_jax.plan(points, durations, accels), t)
        return jnp.concatenate([s.q.reshape(-1), s.qd.reshape(-1)])

    def reference_samples(points, durations, accels):
        planned, full = reference.plan(points, durations, accels)
        q, qd, _ = reference.evaluate(planned, full, t)
        return np.concatenate([q.reshape(-1), qd.reshape(-1)])

    args = (points, durations, accels)
    for argnum in range(3):
        got = np.asarray(jax.jacrev(f, argnums=argnum)(*args))
        want = np.zeros_like(got)
        x, h = np.asarray(args[argnum], np.float64), 1e-6
        for index in np.ndindex(*x.shape):
            up, down = x.copy(), x.copy()
            up[index] += h
            down[index] -= h
            moved = lambda y, k=argnum: [y if i == k else a for i, a in enumerate(args)]  # noqa: E731
            want[(slice(None), *index)] = (
                reference_samples(*moved(up)) - reference_samples(*moved(down))
            ) / (2 * h)
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6 * (1 + np.abs(want).max()))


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


def one_sided_differences(f, feasible, args, argnum, h=1e-7):
    """(backward, forward) float64 differences of the vector ``f`` in each element of
    ``args[argnum]``: ``(2, outputs, *shape)``, NaN where the step leaves the feasible set."""
    x = np.array(args[argnum], dtype=np.float64)
    base = np.asarray(f(*args))
    out = np.full((2, base.size, *x.shape), np.nan)
    for index in np.ndindex(*x.shape):
        for side, step in enumerate((-h, h)):
            moved = x.copy()
            moved[index] += step
            shifted = list(args)
            shifted[argnum] = moved
            if feasible(*shifted):
                out[(side, slice(None), *index)] = (np.asarray(f(*shifted)) - base) / step
    return out


@pytest.mark.parametrize("name,points,durations,accels", list(edge_cases()))
def test_gradient_at_edges_is_a_one_sided_derivative(x64, name, points, durations, accels):
    """At an edge (a zero displacement, a closed blend, the minimum acceleration; every
    switch time sampled exactly, and the times between), the derivatives are finite, of sane size, and each
    sample's is one of its one-sided float64 differences (or between them, at a kink)."""
    points, durations = np.asarray(points, np.float64), np.asarray(durations, np.float64)
    accels = np.broadcast_to(np.asarray(accels, np.float64), points.shape)
    planned = lspb_jax.plan(points, durations, accels)
    assert np.all(planned.feasible), name
    # Include every switch time exactly, t = 0 and t = duration (the lines' from their
    # anchors: after a closed blend the start is one ulp later, so a sample at the via
    # time takes the blend).
    # And between them: inside each piece (a zero displacement's cruise, for one).
    switches = [planned.segment_start_times[0::2], planned.anchor_times[1::2]]
    t = jnp.concatenate([x.reshape(-1) for x in switches] + [jnp.array([0.0, planned.duration])])
    ends = np.unique(np.asarray(t))
    t = jnp.concatenate([t, jnp.asarray(0.5 * (ends[1:] + ends[:-1]))])

    def with_qdd(points, durations, accels):
        s = lspb_jax.evaluate(lspb_jax.plan(points, durations, accels), t)
        return jnp.sum(s.q) + jnp.sum(s.qd) + jnp.sum(jnp.square(s.qdd))

    grads = jax.grad(with_qdd, argnums=(0, 1, 2))(points, durations, accels)
    for g in grads:
        assert np.all(np.isfinite(g)), (name, grads)
        assert np.max(np.abs(g)) < 1e4, (name, grads)  # finite *and* of sane size

    if name == "minimum accel":
        return  # every step leaves the feasible set on one side: see the next test

    # q and qd are continuous in the inputs (qdd jumps where a switch time crosses a
    # sample): each sample's derivative against one-sided differences.
    def samples(points, durations, accels):
        s = lspb_jax.evaluate(lspb_jax.plan(points, durations, accels), t)
        return jnp.concatenate([s.q.reshape(-1), s.qd.reshape(-1)])

    f = jax.jit(samples)
    flags = jax.jit(lambda *a: jnp.all(lspb_jax.plan(*a).feasible))
    args = (points, durations, accels)
    for argnum, jac in enumerate(jax.jacfwd(samples, argnums=(0, 1, 2))(*args)):
        sides = one_sided_differences(f, lambda *a: bool(flags(*a)), args, argnum)
        jac = np.asarray(jac)
        for index in np.ndindex(*jac.shape):
            pair = sides[(slice(None), *index)]
            assert np.all(np.isfinite(pair)), (name, argnum, index, pair)  # inside the set
            tol = 1e-5 * (1 + np.max(np.abs(pair)))
            near_one = np.min(np.abs(pair - jac[index])) <= tol
            between = pair.min() - tol <= jac[index] <= pair.max() + tol
            assert near_one or between, (name, argnum, index, jac[index], pair)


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


@pytest.mark.parametrize(
    "dtype,tiny",
    [(np.float32, 1e-20), (np.float32, 1e-37), (np.float64, 1e-160), (np.float64, 1e-300)],
)
def test_a_still_joints_tiny_acceleration_changes_nothing(x64, dtype, tiny):
    """A joint that does not move (joint 0) is feasible at any acceleration, and its
    acceleration changes nothing: the samples and every derivative are those with an
    acceleration of 1, and the derivative in it is exactly 0. (A tiny one's 1/a**2 used to
    overflow, giving 0 x inf = NaN: float32 below 1e-19, float64 below about 1e-154.)"""
    t = np.linspace(0.0, 3.0, 31).astype(dtype)

    def loss(points, durations, accels, **options):
        s = lspb_jax.evaluate(lspb_jax.plan(points, durations, accels, **options), t)
        return jnp.sum(s.q) + jnp.sum(np.linspace(0.5, 2.0, 31).astype(dtype)[:, None] * s.qd)

    cases = {
        "two points": ([[0.2, 0.3], [0.2, 0.5]], {}),
        "two points, moving start": ([[0.2, 0.3], [0.2, 0.5]], {"initial_velocity": [0.0, 0.4]}),
        "via points": ([[0.2, 0.3], [0.2, 0.5], [0.2, 0.2], [0.2, -0.1]], {}),
        "via points, exact": ([[0.2, 0.3], [0.2, 0.5], [0.2, 0.2], [0.2, -0.1]], {"exact": True}),
    }
    for name, (points, options) in cases.items():
        points = np.asarray(points, dtype)
        durations = np.full(len(points) - 1, 3.0 / (len(points) - 1), dtype)
        options = {k: np.asarray(v, dtype) if k != "exact" else v for k, v in options.items()}
        normal = np.full(points.shape, 30.0, dtype)
        small = normal.copy()
        small[:, 0] = tiny
        f = jax.jit(jax.value_and_grad(functools.partial(loss, **options), argnums=(0, 1, 2)))
        (value, grads), (want_value, want_grads) = (
            f(points, durations, small),
            f(points, durations, np.where(np.arange(2) == 0, 1.0, normal).astype(dtype)),
        )
        assert np.all(lspb_jax.plan(points, durations, small, **options).feasible), name
        assert float(value) == float(want_value), name
        assert np.all(np.asarray(grads[2])[:, 0] == 0.0), (name, grads[2])
        for got, want in zip(grads, want_grads, strict=True):
            assert np.all(np.isfinite(got)), (name, got)
            np.testing.assert_array_equal(got, want, err_msg=name)

    segment = jax.jit(jax.grad(lambda a: jnp.sum(jnp.stack(lspb_jax.lspb(0.2, 0.2, 3.0, a, t)))))
    assert float(segment(dtype(tiny))) == 0.0
    blend = jax.jit(jax.grad(lambda a: lspb_jax.blend_time(0.2, 0.2, 3.0, a)))
    assert float(blend(dtype(tiny))) == 0.0


def test_blend_times_at_zero_displacement_have_one_sided_derivatives(x64):
    """A blend time where nothing moves, t_b = |v| / a, has a kink: its derivative in the
    points is one of its one-sided float64 differences (+-1 / (a td) for one segment), or
    between them, and is scaled by the acceleration (not by a stand-in for it)."""
    segment = jax.jit(lambda q: jnp.atleast_1d(lspb_jax.blend_time(q[0], q[1], 1.0, 2.0)))
    cases = [("blend_time", segment, (np.array([0.5, 0.5]),), lambda q: True)]
    for points, accel in (([[0.5], [0.5]], 2.0), ([[0.2], [0.2], [0.2], [0.7]], 4.0)):
        durations = np.ones(len(points) - 1)
        blend_times = jax.jit(
            lambda p, d=durations, a=accel: lspb_jax.plan(p, d, a).blend_times.reshape(-1)
        )
        flags = jax.jit(lambda p, d=durations, a=accel: jnp.all(lspb_jax.plan(p, d, a).feasible))
        cases.append((f"plan, n={len(points)}", blend_times, (np.array(points),), flags))
    for name, f, args, feasible in cases:
        jac = np.asarray(jax.jacfwd(f)(*args)).reshape(len(f(*args)), -1)
        sides = one_sided_differences(f, lambda *a, ok=feasible: bool(ok(*a)), args, 0)
        sides = sides.reshape(2, *jac.shape)
        assert np.all(np.isfinite(sides)), name
        for index in np.ndindex(*jac.shape):
            pair, tol = sides[(slice(None), *index)], 1e-5 * (1 + np.max(np.abs(sides)))
            near_one = np.min(np.abs(pair - jac[index])) <= tol
            between = pair.min() - tol <= jac[index] <= pair.max() + tol
            assert near_one or between, (name, index, jac[index], pair)


def test_second_derivatives_at_rest_are_one_sided(x64):
    """At a joint at rest (two points, from rest or from a zero initial velocity) the
    second derivative of the cruise velocity in the end point is one of the one-sided
    differences of the first derivative, or between them: the accelerations enter it
    (a stand-in for them at rest, kept only for tiny ones, would not)."""
    h = 1e-6
    for options in ({}, {"initial_velocity": np.zeros(1)}):

        def velocity(q1, options=options):
            points = jnp.stack([jnp.array([0.2]), jnp.atleast_1d(q1)])
            return lspb_jax.plan(points, np.ones(1), 4.0, **options).linear_velocities[0, 0]

        first, second = jax.grad(velocity), jax.grad(jax.grad(velocity))
        at = 0.2
        sides = np.array(
            [(first(at + h) - first(at)) / h, (first(at) - first(at - h)) / h], np.float64
        )
        got, tol = float(second(at)), 1e-4 * (1 + np.max(np.abs(sides)))
        assert np.all(np.isfinite(sides)) and abs(sides[0] - sides[1]) > 0.1, sides  # a kink
        near_one = np.min(np.abs(sides - got)) <= tol
        between = sides.min() - tol <= got <= sides.max() + tol
        assert near_one or between, (options, got, sides)
