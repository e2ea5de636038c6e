"""The Pallas evaluate kernel, run by Pallas's interpreter, against the pure-JAX path.

The kernel must give the pure-JAX path's samples: within 1 ulp in float32
and to the bit in float64, over random plans (feasible and not), batch
shapes, joint counts that leave padding lanes, sample counts that leave a
partial last block, grids that start before 0, end after the last point,
pass exactly through switch times, or are not sorted. Small block sizes make
every test trajectory span several blocks.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from strategies import plan_inputs

import lspb_jax
from lspb_jax import evaluate_kernel
from lspb_jax.evaluate import select_chain as pure_jax

# Both sides are compiled at XLA's default optimization level (2), not the
# suite's 0 (tests/conftest.py): unoptimized CPU code rounds q and qd
# differently from one program to another (which multiply-adds become fused
# ones depends on the program; 2-200 samples in 500 differ by a few ulp even
# between two block sizes of the kernel), while at level 2 they agree to the bit.
OPTIONS = {"xla_backend_optimization_level": 2}


@functools.partial(jax.jit, static_argnames="block_samples", compiler_options=OPTIONS)
def kernel(plan, t, block_samples=16):
    return evaluate_kernel.evaluate_kernel(plan, t, block_samples=block_samples, interpret=True)


@functools.partial(jax.jit, compiler_options=OPTIONS)
def pure_jax_on_grid(plan, t):
    return pure_jax(plan, t.reshape((1,) * len(plan.batch_shape) + t.shape))


def grid(plan, rng, samples=40, shuffle=False):
    """(T,) times from before 0 to after the longest plan, with some switch times exactly."""
    end = float(np.max(np.asarray(plan.duration)))
    starts = np.asarray(plan.segment_start_times).reshape(-1)
    t = np.concatenate([np.linspace(-0.3, end + 0.3, samples), rng.choice(starts, 7)])
    t = rng.permutation(t) if shuffle else np.sort(t)
    return jnp.asarray(t, plan.points.dtype)


def check(plan, t, maxulp):
    got, want = kernel(plan, t), pure_jax_on_grid(plan, t)
    for name, a, b in zip(("q", "qd", "qdd"), got, want, strict=True):
        a, b = np.asarray(a), np.asarray(b)
        assert a.shape == b.shape, name
        if maxulp == 0:
            np.testing.assert_array_equal(a, b, err_msg=name)
        else:
            np.testing.assert_array_max_ulp(a, b, maxulp=maxulp)


def as_plan(inputs, dtype):
    # jit: infeasible joints give a feasible=False plan instead of an eager error.
    return jax.jit(lspb_jax.plan)(*(np.asarray(x, dtype) for x in inputs))


EXAMPLES = settings(max_examples=4)  # each example compiles the kernel and the reference anew


@EXAMPLES
@given(
    inputs=plan_inputs(max_points=5, max_joints=13),
    seed=st.integers(0, 2**16),
    shuffle=st.booleans(),
)
def test_float32_within_one_ulp(inputs, seed, shuffle):
    plan = as_plan(inputs, np.float32)
    check(plan, grid(plan, np.random.default_rng(seed), shuffle=shuffle), maxulp=1)


@EXAMPLES
@given(
    inputs=plan_inputs(max_points=5, max_joints=13, feasible=False),
    seed=st.integers(0, 2**16),
    shuffle=st.booleans(),
)
def test_float64_bitwise(x64, inputs, seed, shuffle):
    plan = as_plan(inputs, np.float64)
    check(plan, grid(plan, np.random.default_rng(seed), shuffle=shuffle), maxulp=0)


def test_known_answer_single_segment(x64):
    """Rest to rest from 0 to 1 rad in 2 s with |a| = 2 rad/s^2 (Craig, eq. 7.15-7.17).

    Blend time tb = td/2 - sqrt(a^2 td^2 - 4 a dq) / (2 a) = 1 - sqrt(16 - 8) / 4 = 1 - 1/sqrt(2);
    in the first blend q = a t^2 / 2; at the midpoint q = 0.5 with peak velocity a tb.
    """
    plan = lspb_jax.plan(np.array([[0.0], [1.0]]), np.array([2.0]), np.array([[2.0], [2.0]]))
    tb = 1.0 - 1.0 / np.sqrt(2.0)
    t = jnp.asarray([-1.0, 0.0, tb / 2, 1.0, 2.0, 3.0])
    q, qd, qdd = (np.asarray(x)[:, 0] for x in kernel(plan, t, block_samples=4))
    np.testing.assert_allclose(q, [0.0, 0.0, tb**2 / 4, 0.5, 1.0, 1.0], atol=1e-14)
    np.testing.assert_allclose(qd, [0.0, 0.0, tb, 2 * tb, 0.0, 0.0], atol=1e-14)
    np.testing.assert_allclose(qdd, [0.0, 2.0, 2.0, 0.0, 0.0, 0.0], atol=1e-14)


def test_dispatch_and_gradients():
    """evaluate takes the kernel's path (custom_jvp) only for one shared grid; its
    gradients and forward derivatives are the pure-JAX path's."""
    rng = np.random.default_rng(3)
    points = rng.uniform(-1, 1, (2, 3, 4)).astype(np.float32)
    durations = np.full((2, 2), 0.8, np.float32)
    accels = np.full((2, 3, 4), 12.0, np.float32)
    t = jnp.linspace(0.0, 1.6, 30)
    plan = lspb_jax.plan(points, durations, accels)
    assert evaluate_kernel.supported(plan, t[None, None])
    assert not evaluate_kernel.supported(plan, jnp.stack([t, t])[:, None])

    def loss(evaluate):
        return lambda a: jnp.sum(evaluate(lspb_jax.plan(points, durations, a), t).q ** 2)

    reference = loss(lambda plan, t: pure_jax(plan, t[None]))
    dispatched = loss(lspb_jax.evaluate)
    np.testing.assert_array_equal(jax.grad(dispatched)(accels), jax.grad(reference)(accels))
    np.testing.assert_array_equal(jax.jacfwd(dispatched)(accels), jax.jacfwd(reference)(accels))


def test_cuda_lowering_dispatches_to_the_kernel():
    """On this CPU the dispatch above runs the pure-JAX path on both sides; lowered for CUDA,
    evaluate with one shared grid emits the Triton kernel, and with a grid per element or
    for the CPU it does not."""
    rng = np.random.default_rng(3)
    points = rng.uniform(-1, 1, (2, 3, 4)).astype(np.float32)
    plan = lspb_jax.plan(points, np.full((2, 2), 0.8, np.float32), np.full((2, 3, 4), 12.0))
    t = jnp.linspace(0.0, 1.6, 30)

    def lowered(grid, platform):
        traced = jax.jit(lspb_jax.evaluate).trace(plan, grid)
        return traced.lower(lowering_platforms=(platform,)).as_text()

    triton = "custom_call @__gpu$xla.gpu.triton"
    assert triton in lowered(t, "cuda")
    assert "custom_call" not in lowered(jnp.stack([t, t]), "cuda")
    assert "triton" not in lowered(t, "cpu")


def test_rejects_what_it_cannot_take():
    plan = lspb_jax.plan(np.zeros((2, 3)), np.ones(1), np.ones((2, 3)))
    with pytest.raises(ValueError, match="power of two"):
        evaluate_kernel.evaluate_kernel(plan, jnp.zeros(5), block_samples=12, interpret=True)
    with pytest.raises(ValueError, match=r"one time grid \(T,\)"):
        evaluate_kernel.evaluate_kernel(plan, jnp.zeros((2, 5)), interpret=True)
