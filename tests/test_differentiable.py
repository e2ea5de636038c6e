"""The fixed-iteration solver: MJX internals it relies on, and gradients through rollouts.

If a new MJX release changes the solver so that these tests fail, revisit
mjx_hand/differentiable.py (see its docstring); if the canary fails, MJX has
become reverse-differentiable by itself and the proxy can go.
"""

import os

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from conftest import x64_enabled

import lspb_jax
import mjx_hand
from mjx_hand import differentiable
from mjx_hand.model import mjx

pytestmark = pytest.mark.timeout(1200)

BOX = """
<mujoco>
  <option timestep="0.005" iterations="4"/>
  <worldbody>
    <geom name="floor" type="plane" size="2 2 .1"/>
    <body name="box" pos="0 0 0.1">
      <joint name="x" type="slide" axis="1 0 0"/>
      <joint name="z" type="slide" axis="0 0 1"/>
      <joint name="ry" type="hinge" axis="0 1 0"/>
      <geom type="box" size=".1 .1 .1" mass="1"/>
    </body>
  </worldbody>
  <actuator>
    <position joint="x" kp="50"/>
    <position joint="ry" kp="5"/>
  </actuator>
</mujoco>
"""
GRIPPER = os.path.join(os.path.dirname(__file__), "models", "two_finger_gripper.xml")


def count_while(jaxpr) -> int:
    count = 0
    for equation in jaxpr.eqns:
        count += equation.primitive.name == "while"
        for value in equation.params.values():
            for sub in value if isinstance(value, tuple | list) else (value,):
                inner = getattr(sub, "jaxpr", None)
                if inner is not None:
                    count += count_while(getattr(inner, "jaxpr", inner))
    return count


@pytest.fixture(scope="module")
def box():
    mj_model = mujoco.MjModel.from_xml_string(BOX)
    with jax.numpy_rank_promotion("allow"):
        model = mjx.put_model(mj_model)
        data = mjx.make_data(model)
    return model, data.replace(qpos=data.qpos.at[1].set(-0.001))  # resting in contact


def scan_lengths(jaxpr, depth=0, found=None):
    """(nesting depth, length) of every scan in a jaxpr, sub-jaxprs included."""
    found = [] if found is None else found
    for equation in jaxpr.eqns:
        inner_depth = depth
        if equation.primitive.name == "scan":
            found.append((depth, int(equation.params["length"])))
            inner_depth = depth + 1
        for value in equation.params.values():
            for sub in value if isinstance(value, tuple | list) else (value,):
                inner = getattr(sub, "jaxpr", None)
                if inner is not None:
                    scan_lengths(getattr(inner, "jaxpr", inner), inner_depth, found)
    return found


def test_solver_is_capped_at_iterations_and_line_search_keeps_its_own(box):
    """Behaviour, not source text: what a new MJX release must still do for the swap to hold.

    With the swap, the step has no while loop left; the solver's main loop is a
    scan of exactly ``opt.iterations`` steps, and inside it the line search
    still runs ``opt.ls_iterations`` steps. Plain ``mjx.step`` keeps its while loop.
    """
    model, data = box
    model = model.replace(opt=model.opt.replace(iterations=5, ls_iterations=7))
    with jax.numpy_rank_promotion("allow"):
        plain = jax.make_jaxpr(lambda d: mjx.step(model, d))(data)
        fixed = jax.make_jaxpr(lambda d: differentiable.step(model, d))(data)
    assert count_while(plain.jaxpr) >= 1, "MJX's solver no longer loops with while_loop"
    assert count_while(fixed.jaxpr) == 0
    lengths = scan_lengths(fixed.jaxpr)
    outer = [depth for depth, length in lengths if length == 5]
    assert outer, f"no solver scan of opt.iterations = 5 steps; scans: {lengths}"
    assert any(length == 7 and depth > min(outer) for depth, length in lengths), (
        f"no line-search scan of ls_iterations = 7 inside the solver scan; scans: {lengths}"
    )


def test_proxy_removes_the_while_loop(box):
    model, data = box
    with jax.numpy_rank_promotion("allow"):
        plain = jax.make_jaxpr(lambda d: mjx.step(model, d))(data)
        fixed = jax.make_jaxpr(lambda d: differentiable.step(model, d))(data)
    assert count_while(plain.jaxpr) == 1
    assert count_while(fixed.jaxpr) == 0
    from mujoco.mjx._src import solver

    assert solver.jax is jax  # restored


def test_canary_plain_mjx_is_not_reverse_differentiable(box):
    model, data = box
    with (
        jax.numpy_rank_promotion("allow"),
        pytest.raises(ValueError, match="Reverse-mode differentiation"),
    ):
        jax.grad(lambda c: jnp.sum(mjx.step(model, data.replace(ctrl=c)).qpos))(
            jnp.array([0.3, 0.2])
        )


def test_gradient_matches_finite_differences_and_forward_is_unchanged():
    with x64_enabled(), jax.numpy_rank_promotion("allow"):
        mj_model = mujoco.MjModel.from_xml_string(BOX)
        model = mjx.put_model(mj_model)
        start = mjx.make_data(model)
        start = start.replace(qpos=start.qpos.at[1].set(-0.001))

        def loss(step):
            def f(ctrl):
                def body(d, _):
                    return step(model, d.replace(ctrl=ctrl)), None

                d, _ = jax.lax.scan(body, start, None, length=8)
                return jnp.sum(d.qpos)

            return jax.jit(f)

        ctrl = jnp.array([0.3, 0.2])
        plain, fixed = loss(mjx.step), loss(differentiable.step)
        assert float(plain(ctrl)) == float(fixed(ctrl))  # bitwise: the solver converges within 4
        grad = jax.grad(fixed)(ctrl)
        h = 1e-6
        fd = np.array(
            [(plain(ctrl.at[i].add(h)) - plain(ctrl.at[i].add(-h))) / (2 * h) for i in range(2)]
        )
        np.testing.assert_allclose(grad, fd, rtol=1e-6)


def test_rollout_gradient_is_finite_sane_and_isolated():
    """Gradient of a contact-free gripper rollout, float64: against central differences to
    1e-4, finite and of sane size, and a diverging element's zero and isolated."""
    with x64_enabled():
        hand = mjx_hand.Hand.load(GRIPPER)
        points = jnp.array([[0.0, 0.0, 0.0, 0.0], [0.3, 0.5, 0.3, 0.5]], jnp.float64)
        durations = jnp.full((2, 1), 0.3, jnp.float64)

        def cost(accels, poison):
            plan = lspb_jax.plan(jnp.stack([points, points]), durations, accels)
            # Element 0 may be poisoned (a NaN reference) to check isolation.
            anchors = plan.anchor_positions
            plan = plan._replace(
                anchor_positions=anchors.at[0].set(jnp.where(poison, jnp.nan, anchors[0]))
            )
            out = mjx_hand.rollout(
                hand, plan, ctrl_dt=0.01, horizon=0.2, stride=5, differentiable=True
            )
            per_element = jnp.sum(out.fingertips[..., -1, 0, :], axis=-1) + jnp.sum(
                out.q[..., -1, :], axis=-1
            )
            return jnp.sum(jnp.where(out.diverged, 0.0, per_element)), out.diverged

        accels = jnp.full((2, 2, 4), 60.0, jnp.float64)
        assert np.all(lspb_jax.plan(jnp.stack([points, points]), durations, accels).feasible)
        value_and_grad = jax.jit(jax.value_and_grad(cost, has_aux=True))
        (_, diverged), grad = value_and_grad(accels, False)
        assert not np.any(diverged)
        grad = np.asarray(grad)
        assert np.all(np.isfinite(grad)) and np.max(np.abs(grad)) < 1.0  # rad or m per rad/s^2
        assert np.max(np.abs(grad)) > 1e-6
        # Central differences along a random direction in every acceleration, reusing the
        # compiled value_and_grad's value.
        direction = np.random.default_rng(0).normal(size=accels.shape)
        h = 1e-3
        plus = float(value_and_grad(accels + h * direction, False)[0][0])
        minus = float(value_and_grad(accels - h * direction, False)[0][0])
        np.testing.assert_allclose(
            np.sum(grad * direction), (plus - minus) / (2 * h), rtol=1e-4, atol=1e-10
        )
        # A diverging element: its gradient is zero, the other's unchanged and finite.
        (_, diverged), poisoned = value_and_grad(accels, True)
        np.testing.assert_array_equal(diverged, [True, False])
        poisoned = np.asarray(poisoned)
        assert np.all(np.isfinite(poisoned))
        np.testing.assert_array_equal(poisoned[0], 0.0)
        np.testing.assert_allclose(poisoned[1], grad[1], rtol=1e-10, atol=1e-14)
