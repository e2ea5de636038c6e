"""Single-segment LSPB: known answers, symmetries and the exact special cases."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import lspb_jax


def reference_segment(q0, qf, tf, a, t):
    """The seed's three-piece formula, float64, with Craig's sign convention."""
    dq = qf - q0
    a = np.sign(dq) * abs(a)
    tb = 0.0 if dq == 0 else tf / 2 - np.sqrt(max(tf**2 / 4 - dq / a, 0.0))
    if t < 0:
        return q0, 0.0, 0.0
    if t < tb:
        return q0 + 0.5 * a * t**2, a * t, a
    if t < tf - tb:
        return q0 + 0.5 * a * tb**2 + a * tb * (t - tb), a * tb, 0.0
    if t < tf:
        return qf - 0.5 * a * (tf - t) ** 2, a * (tf - t), -a
    return qf, 0.0, 0.0


def test_known_answers():
    # q0 = 0, qf = 1, tf = 2, a = 2: t_b = 1 - sqrt(1 - 1/2) = 1 - 1/sqrt(2).
    assert float(lspb_jax.min_accel(0.0, 1.0, 2.0)) == 1.0
    np.testing.assert_allclose(lspb_jax.blend_time(0.0, 1.0, 2.0, 2.0), 1 - np.sqrt(0.5), rtol=1e-6)
    s = lspb_jax.lspb(0.0, 1.0, 2.0, 2.0, jnp.array([0.25, 1.0, 1.75, 3.0]))
    np.testing.assert_allclose(s.q, [0.0625, 0.5, 0.9375, 1.0], rtol=1e-6)
    np.testing.assert_allclose(s.qd, [0.5, 2 * (1 - np.sqrt(0.5)), 0.5, 0.0], rtol=1e-6)
    np.testing.assert_allclose(s.qdd, [2.0, 0.0, -2.0, 0.0])


@given(
    q0=st.floats(-3, 3),
    dq=st.floats(-3, 3),
    tf=st.floats(0.05, 10),
    factor=st.floats(1, 50),
    seed=st.integers(0, 1000),
)
def test_matches_reference(x64, q0, dq, tf, factor, seed):
    qf = q0 + dq
    accel = max(4 * abs(dq) / tf**2, 1e-9) * factor
    t = np.random.default_rng(seed).uniform(-0.2 * tf, 1.2 * tf, 32)
    got = lspb_jax.lspb(q0, qf, tf, accel, t)
    want = np.array([reference_segment(q0, qf, tf, accel, x) for x in t]).T
    scale = max(abs(q0), abs(qf), 1.0)
    np.testing.assert_allclose(got.q, want[0], atol=1e-12 * scale)
    np.testing.assert_allclose(got.qd, want[1], atol=1e-9 * (1 + accel * tf))
    switch = lspb_jax.blend_time(q0, qf, tf, accel)
    far = np.minimum.reduce([abs(t - x) for x in (0, switch, tf - switch, tf)]) > 1e-9
    np.testing.assert_allclose(np.asarray(got.qdd)[far], want[2][far])


@pytest.mark.parametrize("shape", [(), (1,), (3, 1, 2)])
def test_broadcasts(shape):
    rng = np.random.default_rng(0)
    q0, qf = rng.normal(size=shape).astype(np.float32), rng.normal(size=shape).astype(np.float32)
    tf = np.float32(1.5)
    accel = 2 * lspb_jax.min_accel(q0, qf, tf)
    t = np.linspace(0, 1.5, 5, dtype=np.float32).reshape((5,) + (1,) * len(shape))
    s = lspb_jax.lspb(q0, qf, tf, accel, t)
    assert s.q.shape == s.qd.shape == s.qdd.shape == (5, *shape)
    np.testing.assert_array_equal(s.q[0], q0)
    np.testing.assert_array_equal(s.q[-1], qf)


def test_equality_case_is_two_parabolas():
    q0, qf, tf = jnp.float32(0.3), jnp.float32(-1.1), jnp.float32(1.7)
    accel = lspb_jax.min_accel(q0, qf, tf)  # may round one ulp low: still accepted
    tb = lspb_jax.blend_time(q0, qf, tf, accel)
    np.testing.assert_allclose(tb, tf / 2, rtol=1e-6)
    s = lspb_jax.lspb(q0, qf, tf, accel, jnp.array([0.0, tf / 2, tf]))
    np.testing.assert_allclose(s.q[1], (q0 + qf) / 2, atol=1e-6)
    np.testing.assert_allclose(s.qd[1], accel * tf / 2 * jnp.sign(qf - q0), rtol=1e-5)
    assert s.q[0] == q0 and s.q[2] == qf and s.qd[0] == 0 and s.qd[2] == 0


def test_zero_displacement_is_exactly_still():
    t = jnp.linspace(-1.0, 3.0, 41)
    s = lspb_jax.lspb(0.7, 0.7, 2.0, 1.0, t)
    np.testing.assert_array_equal(s.q, 0.7 * np.ones(41, np.float32))
    np.testing.assert_array_equal(s.qd, 0.0)
    np.testing.assert_array_equal(s.qdd, 0.0)
    assert float(lspb_jax.blend_time(0.7, 0.7, 2.0, 1.0)) == 0.0


@given(q0=st.floats(-3, 3), dq=st.floats(-3, 3), factor=st.floats(1, 10))
def test_negative_displacement_mirrors_positive(q0, dq, factor):
    tf = 1.3
    accel = max(4 * abs(dq) / tf**2, 1e-6) * factor
    t = jnp.linspace(-0.1, 1.5, 33)
    forward = lspb_jax.lspb(q0, q0 + dq, tf, accel, t)
    mirror = lspb_jax.lspb(-q0, -(q0 + dq), tf, accel, t)
    for a, b in zip(forward, mirror, strict=True):
        np.testing.assert_array_equal(a, -b)


def test_matches_two_point_plan():
    rng = np.random.default_rng(1)
    q0, qf = rng.uniform(-1, 1, 6).astype(np.float32), rng.uniform(-1, 1, 6).astype(np.float32)
    accel = 3 * np.asarray(lspb_jax.min_accel(q0, qf, 0.8))
    t = np.linspace(-0.1, 0.9, 50, dtype=np.float32)
    single = lspb_jax.lspb(q0, qf, 0.8, accel, t[:, None])
    planned = lspb_jax.evaluate(lspb_jax.plan(np.stack([q0, qf]), [0.8], accel), t)
    for a, b in zip(single, planned, strict=True):
        np.testing.assert_allclose(a, b, atol=2e-6)


def test_gradient_finite_and_exact_at_the_minimum(x64):
    # At the minimum the blend time has an infinite slope in accel, yet every
    # sample's true derivative is finite; the anchored pieces compute it exactly.
    q0, qf, tf = 0.2, 1.4, 1.5
    a_min = float(lspb_jax.min_accel(q0, qf, tf))
    t = jnp.array([0.1, 0.5, 0.74, 0.76, 1.2, 1.49])

    def f(a):
        return lspb_jax.lspb(q0, qf, tf, a, t).q

    jac = jax.jacfwd(f)(a_min)
    assert np.all(np.isfinite(jac))
    h = 1e-7
    one_sided = (f(a_min + h) - f(a_min)) / h
    np.testing.assert_allclose(jac, one_sided, atol=1e-6)
    assert np.all(np.isfinite(jax.grad(lambda a: jnp.sum(f(a)))(a_min)))


def test_gradient_at_zero_displacement_and_switch_times_is_one_sided(x64):
    """At rest, and at samples on the switch times (t = 0, t_b, t_f - t_b, t_f), each
    sample's derivative is one of the reference's one-sided differences, or between them
    (at a kink). At the minimum acceleration (the feasible set's boundary) only finite."""
    t = np.array([0.0, 0.5, 1.0, 1.5, 2.0])

    def f(q0, qf, tf, a):
        s = lspb_jax.lspb(q0, qf, tf, a, jnp.asarray(t))
        return jnp.concatenate([s.q, s.qd])

    def reference(args):
        q, qd, _ = np.array([reference_segment(*args, time) for time in t]).T
        return np.concatenate([q, qd])

    # At rest; t_b = 0.5 and 1.5 are samples (a = 4: t_b = 1 - sqrt(1 - 1/2) is not).
    for args in [(0.5, 0.5, 2.0, 1.0), (0.0, 1.0, 2.0, 4.0), (0.0, 0.75, 2.0, 2.0)]:
        jac = np.stack(jax.jacfwd(f, argnums=(0, 1, 2, 3))(*args), axis=-1)  # (outputs, 4)
        h = 1e-7
        for i in range(4):
            step = np.eye(4)[i] * h
            forward = (reference(np.add(args, step)) - reference(args)) / h
            backward = (reference(args) - reference(np.subtract(args, step))) / h
            low, high = np.minimum(forward, backward), np.maximum(forward, backward)
            tol = 1e-5 * (1 + np.abs([forward, backward]).max())
            between = (low - tol <= jac[:, i]) & (jac[:, i] <= high + tol)
            np.testing.assert_array_equal(between, True, err_msg=f"{args} input {i}: {jac[:, i]}")
    # a = 1 is the minimum for (0, 1, 2): below it the segment is infeasible.
    for g in jax.jacfwd(f, argnums=(0, 1, 2, 3))(0.0, 1.0, 2.0, 1.0):
        assert np.all(np.isfinite(g)) and np.max(np.abs(g)) < 1e4


def test_under_jit_a_low_accel_is_raised_to_the_minimum():
    s = jax.jit(lspb_jax.lspb)(0.0, 1.0, 1.0, 1.0, jnp.array([0.5, 1.0]))  # minimum is 4
    np.testing.assert_allclose(s.q, [0.5, 1.0], rtol=1e-6)
    # a = 4, t_b = 0.5: the peak velocity a t_b = 2 at the middle, at rest at the end.
    np.testing.assert_allclose(s.qd, [2.0, 0.0], rtol=1e-6, atol=1e-6)
