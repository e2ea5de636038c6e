"""The fixed-iteration solver: MJX internals it relies on, and gradients through rollouts.

If a new MJX release changes the solver so that these tests fail, revisit
mjx_hand/differentiable.py (see its docstring); if the canary fails, MJX has
become reverse-differentiable by itself and the proxy can go.
"""

import inspect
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


def test_internals_relied_on_are_there():
    from mujoco.mjx._src import forward, solver

    assert solver.jax is jax, "mjx's solver module no longer reads jax through a module global"
    assert inspect.getsource(solver.solve).count("jax.lax.while_loop(") == 1
    assert forward.solver is solver
    assert "solve" in inspect.unwrap(forward.forward).__code__.co_names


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
    hand = mjx_hand.Hand.load(GRIPPER)
    points = jnp.array([[0.0, 0.0, 0.0, 0.0], [0.3, 0.5, 0.3, 0.5]], jnp.float32)
    durations = jnp.full((2, 1), 0.3, jnp.float32)

    def cost(accels, poison):
        plan = lspb_jax.plan(jnp.stack([points, points]), durations, accels)
        # Element 0 may be poisoned (a NaN reference) to check isolation.
        anchors = plan.anchor_positions
        plan = plan._replace(
            anchor_positions=anchors.at[0].set(jnp.where(poison, jnp.nan, anchors[0]))
        )
        out = mjx_hand.rollout(hand, plan, ctrl_dt=0.01, horizon=0.2, stride=5, differentiable=True)
        per_element = jnp.sum(out.fingertips[..., -1, 0, :], axis=-1) + jnp.sum(
            out.q[..., -1, :], axis=-1
        )
        return jnp.sum(jnp.where(out.diverged, 0.0, per_element)), out.diverged

    accels = jnp.full((2, 2, 4), 60.0, jnp.float32)
    assert np.all(lspb_jax.plan(jnp.stack([points, points]), durations, accels).feasible)
    (_, diverged), grad = jax.value_and_grad(cost, has_aux=True)(accels, False)
    assert not np.any(diverged)
    grad = np.asarray(grad)
    assert np.all(np.isfinite(grad)) and np.max(np.abs(grad)) < 1.0  # rad or m per rad/s^2
    assert np.max(np.abs(grad)) > 1e-6
    # Central differences through the same forward (float32: loose tolerance).
    f = jax.jit(lambda a: cost(a, False)[0])
    h = 2.0
    for index in [(0, 0, 1), (1, 1, 3)]:
        e = np.zeros(accels.shape, np.float32)
        e[index] = h
        fd = (f(accels + e) - f(accels - e)) / (2 * h)
        np.testing.assert_allclose(grad[index], fd, rtol=0.1, atol=1e-5)
    # A diverging element: its gradient is zero, the other's unchanged and finite.
    (_, diverged), poisoned = jax.value_and_grad(cost, has_aux=True)(accels, True)
    np.testing.assert_array_equal(diverged, [True, False])
    poisoned = np.asarray(poisoned)
    assert np.all(np.isfinite(poisoned))
    np.testing.assert_array_equal(poisoned[0], 0.0)
    np.testing.assert_allclose(poisoned[1], grad[1], rtol=1e-5, atol=1e-9)
