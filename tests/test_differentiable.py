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
        # Under jit: the error comes while tracing the reverse pass (nothing runs eagerly).
        jax.jit(jax.grad(lambda c: jnp.sum(mjx.step(model, data.replace(ctrl=c)).qpos)))(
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

            return f

        ctrl = jnp.array([0.3, 0.2])
        plain = jax.jit(loss(mjx.step))
        value, grad = jax.jit(jax.value_and_grad(loss(differentiable.step)))(ctrl)
        assert float(plain(ctrl)) == float(value)  # bitwise: the solver converges within 4
        h = 1e-6
        fd = np.array(
            [(plain(ctrl.at[i].add(h)) - plain(ctrl.at[i].add(-h))) / (2 * h) for i in range(2)]
        )
        np.testing.assert_allclose(grad, fd, rtol=1e-6)


def test_grasp_gradient_matches_finite_differences_sane_and_isolated(capsys):
    """One float64 value_and_grad of the gripper's grasp cost (the test objective's task,
    rollout and weights, through the parametrization tune optimizes: accelerations from
    ``theta`` by ``lspb_jax.accels_from_params``) serves every check (each central
    difference one call: its two sides are the batch's two rows):

    - element 0 grasps the cube (contact): central differences in both durations, the two
      ``theta`` entries and the interior via-point coordinate with the largest gradients,
      to 1.5e-2 (the physics is only piecewise smooth; measured 2026-12-17, XLA -O0, via
      points from the C MuJoCo IK: 0.49% and 0.91% for the durations, 0.31% for theta,
      0.17% for the points);
    - element 1 opens the fingers away from the cube (no hand contact), the two fingers
      unlike each other: a random direction in its ``theta``, to 1e-4 (mirror-symmetric
      openings put ``tracking``, a max over joints, at a tie: the gradient there was 9%
      off for that term on an AMD EPYC, 2026-12-17, and 1e-4 passed elsewhere by luck);
    - the gradient is finite and of sane size;
    - a plan too long for the rollout costs the penalty, with a zero gradient;
    - element 0 poisoned (a NaN reference, so its rollout diverges): its gradient is zero,
      element 1's unchanged.
    """
    with x64_enabled():
        hand = mjx_hand.Hand.load(GRIPPER)
        task = mjx_hand.default_task(hand, durations=(0.1, 0.1))
        objective = mjx_hand.Objective.create(hand, task, hold=0.05)
        opening = task.points.astype(np.float64)
        # Not mirror-symmetric: with the fingers' errors equal, the tracking term's max over
        # joints would sit at a tie (a kink), where rounding picks the branch autodiff takes.
        opening[1:] = opening[0] + np.array([[-0.1, 0.0, -0.13, 0.02], [-0.2, -0.1, -0.26, -0.05]])
        points = jnp.asarray(np.stack([task.points.astype(np.float64), opening]))
        durations = jnp.asarray(np.stack([task.durations, task.durations]), jnp.float64)
        accels = jnp.asarray(np.stack([task.accels, task.accels]), jnp.float64) * 1.3
        accels = accels.at[1].set(lspb_jax.accel_bounds(points[1], durations[1]) * 2.0 + 1.0)
        theta = lspb_jax.accels_to_params(points, durations, accels)
        targets = jnp.asarray(np.stack([objective.targets] * 2), jnp.float64)

        def cost(durations, theta, points, poison):
            """Objective.evaluate's computation, written out so element 0 can be poisoned."""
            plan = lspb_jax.plan(
                points, durations, lspb_jax.accels_from_params(points, durations, theta)
            )
            feasible = jnp.all(plan.feasible, -1) & (plan.duration <= objective.max_duration)
            anchors = plan.anchor_positions
            plan = plan._replace(
                anchor_positions=anchors.at[0].set(jnp.where(poison, jnp.nan, anchors[0]))
            )
            out = mjx_hand.rollout(
                hand, plan, ctrl_dt=objective.ctrl_dt, stride=objective.stride,
                horizon=objective.horizon, differentiable=True,
            )  # fmt: skip
            total = mjx_hand.grasp_cost(plan, out, targets, weights=objective.weights).total
            total = jnp.where(feasible, total, jax.lax.stop_gradient(objective.infeasible_penalty))
            return jnp.sum(total), (total, out.diverged)

        value_and_grad = jax.jit(jax.value_and_grad(cost, argnums=(0, 1, 2), has_aux=True))
        args = [durations, theta, points]
        (_, (per_element, diverged)), grads = value_and_grad(*args, False)
        assert not np.any(diverged) and np.all(per_element < objective.infeasible_penalty)
        for g in grads:
            g = np.asarray(g)
            assert np.all(np.isfinite(g)) and np.max(np.abs(g)) < 1e4  # cost per s, per unit
        grads = [np.asarray(g) for g in grads]

        def central_difference(element, arg, step):
            """One call of the compiled program: row 0 is ``element`` moved by ``+step`` in
            argument ``arg``, row 1 the same element moved by ``-step`` (rows are independent)."""
            both = [jnp.stack([x[element], x[element]]) for x in args]
            both[arg] = both[arg] + jnp.stack([step, -step])
            per_element = value_and_grad(*both, False)[0][1][0]
            return float(per_element[0] - per_element[1])

        rows = []
        theta_order = np.argsort(-np.abs(grads[1][0]).reshape(-1))[:2]
        point_grad = np.abs(grads[2][0])
        point_grad[[0, -1]] = 0.0  # the interior point
        checks = [(0, (0,)), (0, (1,))]
        checks += [(1, np.unravel_index(i, theta.shape[1:])) for i in theta_order]
        checks.append((2, np.unravel_index(np.argmax(point_grad), points.shape[1:])))
        for arg, index in checks:
            index = tuple(int(i) for i in index)
            x = args[arg][0]
            h = 1e-6 * max(abs(float(x[index])), 1.0)
            fd = central_difference(0, arg, jnp.zeros_like(x).at[index].set(h)) / (2 * h)
            rows.append(
                (
                    f"{('durations', 'theta', 'points')[arg]}{[0, *index]}",
                    grads[arg][(0, *index)],
                    fd,
                    1.5e-2,
                )
            )
        # Element 1, no hand contact: a random direction in all of its theta.
        direction = np.random.default_rng(0).normal(size=theta.shape[1:])
        h = 1e-4
        fd = central_difference(1, 1, h * jnp.asarray(direction)) / (2 * h)
        rows.append(
            ("theta[1] along a random direction", np.sum(grads[1][1] * direction), fd, 1e-4)
        )
        # Too long for the rollout (3x the task's, over max_duration = 1.5x): the penalty.
        (_, (penalty, _)), zero = value_and_grad(3.0 * durations, theta, points, False)
        np.testing.assert_array_equal(penalty, objective.infeasible_penalty)
        for g in zero:
            np.testing.assert_array_equal(g, 0.0)
        # Element 0 diverges: a zero gradient for it, element 1's the same.
        (_, (_, diverged)), poisoned = value_and_grad(*args, True)
        np.testing.assert_array_equal(diverged, [True, False])
        for g, clean in zip(poisoned, grads, strict=True):
            g = np.asarray(g)
            assert np.all(np.isfinite(g))
            np.testing.assert_array_equal(g[0], 0.0)
            np.testing.assert_allclose(g[1], clean[1], rtol=1e-10, atol=1e-14)
    with capsys.disabled():
        for name, g, fd, _ in rows:
            print(f"\n  d cost / d {name}: autodiff {g:.6e}, central FD {fd:.6e}, "
                  f"relative difference {abs(g - fd) / abs(fd):.2e}")  # fmt: skip
    for name, g, fd, rtol in rows:
        assert np.isfinite(g) and abs(fd) > 1e-8, name
        np.testing.assert_allclose(g, fd, rtol=rtol, err_msg=name)
