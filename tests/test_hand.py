"""mjx_hand on a small third-party-style gripper: loading, IK, rollouts vs CPU MuJoCo.

MJX compiles slowly on a CPU: one module-scoped rollout (batch 2) serves
several tests, and the compilation cache in conftest.py is used.
"""

import copy
import importlib
import os

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import lspb_jax
import mjx_hand

cpu_rollout_module = importlib.import_module("mjx_hand.cpu_rollout")  # the function shadows it

GRIPPER = os.path.join(os.path.dirname(__file__), "models", "two_finger_gripper.xml")
PRESSER = os.path.join(os.path.dirname(__file__), "models", "two_pad_presser.xml")
THREE_FINGERS = os.path.join(os.path.dirname(__file__), "models", "three_finger_gripper.xml")
# A pad 14 mm square at its base, tapering to a point 42 mm down.
PAD_MESH = (
    '<asset><mesh name="pad" vertex="-0.007 -0.007 0 0.007 -0.007 0 -0.007 0.007 0 '
    "0.007 0.007 0 -0.005 -0.005 -0.035 0.005 -0.005 -0.035 -0.005 0.005 -0.035 "
    '0.005 0.005 -0.035 0 0 -0.042"/></asset>'
)
CTRL_DT, HORIZON, STRIDE = 0.01, 0.6, 5

pytestmark = pytest.mark.timeout(900)


@pytest.fixture(scope="module")
def gripper():
    return mjx_hand.Hand.load(GRIPPER)


def test_loader_infers_names(gripper):
    assert gripper.joint_names == ("lf_swing", "lf_bend", "rf_swing", "rf_bend")
    assert gripper.fingertip_names == ("lf_fingertip", "rf_fingertip")
    assert (
        mujoco.mj_id2name(gripper.mj_model, mujoco.mjtObj.mjOBJ_BODY, gripper.object_body_id)
        == "cube"
    )
    assert (
        mujoco.mj_id2name(gripper.mj_model, mujoco.mjtObj.mjOBJ_BODY, gripper.palm_body_id)
        == "base"
    )
    np.testing.assert_allclose(
        gripper.joint_ranges, [[-0.8, 0.8], [-0.2, 1.2], [-0.8, 0.8], [-0.2, 1.2]]
    )


def test_loader_errors_name_what_is_missing(tmp_path):
    text = open(GRIPPER).read()
    with pytest.raises(ValueError, match=r"no fingertip sites found .* pass fingertips="):
        mjx_hand.Hand.load(text.replace("fingertip", "pad_site"))
    with pytest.raises(ValueError, match=r"fingertip site 'nope' is not in the model"):
        mjx_hand.Hand.load(GRIPPER, fingertips=("nope",))
    with pytest.raises(ValueError, match=r"actuated joint 'lf_swing_x' is not in the model"):
        mjx_hand.Hand.load(GRIPPER, actuated_joints=("lf_swing_x",))
    two_objects = text.replace(
        "</worldbody>",
        '<body name="ball" pos="0.1 0 0.02"><freejoint/><geom type="sphere" size="0.01"/></body></worldbody>',
    )
    with pytest.raises(
        ValueError,
        match=r"several bodies have free joints \(\['cube', 'ball'\]\): pass object_body",
    ):
        mjx_hand.Hand.load(two_objects)
    chosen = mjx_hand.Hand.load(two_objects, object_body="ball")
    assert chosen.object_body_id == mujoco.mj_name2id(
        chosen.mj_model, mujoco.mjtObj.mjOBJ_BODY, "ball"
    )
    with pytest.raises(
        ValueError, match=r"tendon=True needs joints named <finger>_mid and <finger>_dist"
    ):
        mjx_hand.Hand.load(GRIPPER, tendon=True)
    with pytest.raises(ValueError, match=r"neither an existing MJCF file nor an MJCF string"):
        mjx_hand.Hand.load(str(tmp_path / "missing.xml"))
    with pytest.raises(ValueError, match=r"object_shape 'cone' must be one of"):
        mjx_hand.Hand.load(GRIPPER, object_shape="cone")
    # A servo on a tendon: name the joints that have joint actuators (the message named
    # no choice that works, and naming lf_swing said it had no actuator at all).
    on_tendon = text.replace(
        '<position name="m_lf_swing" joint="lf_swing"', '<position name="m_lf_swing" tendon="t_lf"'
    ).replace(
        "<actuator>",
        '<tendon><fixed name="t_lf"><joint joint="lf_swing" coef="1"/></fixed></tendon>\n'
        "  <actuator>",
    )
    with pytest.raises(ValueError, match=r"'m_lf_swing' does not drive a joint .* naming the"):
        mjx_hand.Hand.load(on_tendon)
    with pytest.raises(ValueError, match=r"'lf_swing' has no position actuator on the joint"):
        mjx_hand.Hand.load(on_tendon, actuated_joints=("lf_swing", "lf_bend"))
    others = mjx_hand.Hand.load(on_tendon, actuated_joints=("lf_bend", "rf_swing", "rf_bend"))
    assert others.joint_names == ("lf_bend", "rf_swing", "rf_bend")


def test_an_unnamed_object_is_resized_resting():
    """object_size on an object whose body and geom have no names (an IndexError before:
    the body was looked up by its empty name): the cube, 4 -> 6 cm, still rests on the
    floor, by MuJoCo's signed distance from it to the floor."""
    text = open(GRIPPER).read()
    unnamed = text.replace('<body name="cube"', "<body").replace('name="cube_geom" ', "")
    hand = mjx_hand.Hand.load(unnamed.replace('<freejoint name="cube_free"/>', "<freejoint/>"),
                              object_size=0.03)  # fmt: skip
    m = hand.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = hand.qpos0
    mujoco.mj_forward(m, d)
    cube = int(m.body_geomadr[hand.object_body_id])
    np.testing.assert_allclose(m.geom_size[cube], [0.03, 0.03, 0.03])
    floor = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "floor")
    assert mujoco.mj_geomDistance(m, d, cube, floor, 1.0, None) == pytest.approx(0.0, abs=1e-12)


def test_object_parameters(gripper):
    hand = mjx_hand.Hand.load(
        GRIPPER, object_shape="sphere", object_size=0.015, object_mass=0.2, object_friction=0.7
    )
    geom = hand.mj_model.body_geomadr[hand.object_body_id]
    assert hand.mj_model.geom_type[geom] == int(mujoco.mjtGeom.mjGEOM_SPHERE)
    np.testing.assert_allclose(hand.mj_model.geom_size[geom, 0], 0.015)
    np.testing.assert_allclose(hand.mj_model.body_mass[hand.object_body_id], 0.2)
    np.testing.assert_allclose(hand.mj_model.geom_friction[geom, 0], 0.7)


def tip_positions(hand, q):
    """(F, 3) fingertip sites at joint angles q, by C MuJoCo kinematics (the reference)."""
    m, d = hand.mj_model, mujoco.MjData(hand.mj_model)
    d.qpos[:] = np.asarray(hand.full_qpos(q))
    mujoco.mj_kinematics(m, d)
    return d.site_xpos[hand.fingertip_site_ids].copy()


def test_ik_reaches_reachable_targets(gripper):
    """Two target sets per call, 100 iterations: the program default_task compiles."""
    rng = np.random.default_rng(0)
    lower, upper = gripper.joint_ranges[:, 0], gripper.joint_ranges[:, 1]
    q_true = rng.uniform(lower + 0.1, upper - 0.1, (4, gripper.num_joints))
    targets = np.stack([tip_positions(gripper, q) for q in q_true])
    for pair in (targets[:2], targets[2:]):
        result = mjx_hand.solve_ik(gripper, pair, iterations=100)
        assert result.q.shape == (2, 4) and result.residual.shape == (2, 2)
        assert np.all(result.residual < 1e-3), result.residual  # under 1 mm
        q = np.asarray(result.q)
        assert np.all((q >= lower - 1e-6) & (q <= upper + 1e-6))
        # The angles found put the tips there in C MuJoCo too.
        reached = np.stack([tip_positions(gripper, x) for x in q])
        np.testing.assert_allclose(reached, pair, atol=1e-3)
    # An unreachable target: the residual says so, the angles stay in range.
    far = np.stack([targets[0], targets[1] + np.array([0.0, 0.0, 0.5])])
    miss = mjx_hand.solve_ik(gripper, far, iterations=100)
    assert np.all(np.asarray(miss.residual[0]) < 1e-3) and np.all(
        np.asarray(miss.residual[1]) > 0.3
    )
    assert np.all((np.asarray(miss.q) >= lower - 1e-6) & (np.asarray(miss.q) <= upper + 1e-6))


def bend_ctrlrange(ctrlrange: str) -> str:
    """The gripper's MJCF with lf_bend's servo limited to ``ctrlrange`` (its joint: -0.2 1.2)."""
    old = 'name="m_lf_bend" joint="lf_bend" ctrlrange="-0.2 1.2"'
    text = open(GRIPPER).read()
    assert old in text
    return text.replace(old, f'name="m_lf_bend" joint="lf_bend" ctrlrange="{ctrlrange}"')


def closing_plans():
    open_pose = np.zeros(4, np.float32)
    closed = np.array([0.3, 0.5, 0.3, 0.5], np.float32)
    points = np.stack([np.stack([open_pose, closed]), np.stack([open_pose, 0.5 * closed])])
    return lspb_jax.plan(points, np.full((2, 1), 0.5, np.float32), 20.0)


@pytest.fixture(scope="module")
def rolled(gripper):
    plans = closing_plans()
    return plans, mjx_hand.rollout(gripper, plans, ctrl_dt=CTRL_DT, horizon=HORIZON, stride=STRIDE)


def test_rollout_shapes_and_tracking(gripper, rolled):
    plans, out = rolled
    frames = int(round(HORIZON / CTRL_DT)) // STRIDE
    assert out.q.shape == (2, frames, 4) and out.fingertips.shape == (2, frames, 2, 3)
    assert out.contact_force.shape == (2, frames, 2) and out.diverged.shape == (2,)
    np.testing.assert_allclose(out.time, (np.arange(frames) + 1) * STRIDE * CTRL_DT, rtol=1e-6)
    assert not np.any(out.diverged)
    np.testing.assert_allclose(out.q[:, -1], np.asarray(plans.points[:, -1]), atol=3e-3)
    assert np.max(out.tracking_error) < 0.05


def cpu_reference(gripper, m, plan_b):
    """(q, fingertips, object position) of one plan's rollout in C MuJoCo (float64) on
    ``m``, every recorded frame."""
    substeps = int(round(CTRL_DT / m.opt.timestep))
    reference = lspb_jax.realtime_stream(plan_b, CTRL_DT, int(round(HORIZON / CTRL_DT)))
    d = mujoco.MjData(m)
    d.qpos[:] = np.asarray(gripper.full_qpos(np.asarray(plan_b.points[0])))
    d.ctrl[gripper.actuator_ids] = np.asarray(plan_b.points[0])
    mujoco.mj_forward(m, d)
    recorded = []
    for k in range(reference.q.shape[0]):
        d.ctrl[gripper.actuator_ids] = np.asarray(reference.q[k])
        for _ in range(substeps):
            mujoco.mj_step(m, d)
        if (k + 1) % STRIDE == 0:
            cube = d.qpos[gripper.object_qpos_address : gripper.object_qpos_address + 3]
            recorded.append(
                (
                    d.qpos[gripper.qpos_ids].copy(),
                    d.site_xpos[gripper.fingertip_site_ids].copy(),
                    cube.copy(),
                )
            )
    return tuple(np.array([r[i] for r in recorded]) for i in range(3))


def check_cube(mjx_pos, cpu_pos):
    """The cube's position against C MuJoCo's: its first frames are the cube settling onto
    the floor, where the two differ most (measured 2026-12-17, 50 ms frames: 74, 14, 2.4 um
    as it is; 390, 244, 81, 9 um with contacts 3x softer), then within 10 um."""
    np.testing.assert_allclose(mjx_pos, cpu_pos, atol=5e-4)
    np.testing.assert_allclose(mjx_pos[4:], cpu_pos[4:], atol=1e-5)


def test_rollout_matches_cpu_mujoco(gripper, rolled):
    plans, out = rolled
    for b in range(2):
        q_cpu, tips_cpu, cube_cpu = cpu_reference(
            gripper, gripper.mj_model, jax.tree.map(lambda x, b=b: x[b], plans)
        )
        np.testing.assert_allclose(out.q[b], q_cpu, atol=1e-5)  # [rad], float32 MJX vs float64 C
        np.testing.assert_allclose(out.fingertips[b], tips_cpu, atol=1e-5)  # [m]
        check_cube(out.object_pos[b], cube_cpu)


def test_softened_contacts_match_cpu_mujoco_with_softer_solref(gripper, rolled):
    """``contact_softening=k`` is the same rollout as C MuJoCo on the model whose contact
    time constants are ``k`` times longer; the same compiled program (the factor is an
    argument); 1 is the model as it is, bit for bit."""
    plans, out = rolled
    options = dict(ctrl_dt=CTRL_DT, horizon=HORIZON, stride=STRIDE)
    compiles = []

    def listen(event, seconds, **_):
        if event == "/jax/core/compile/backend_compile_duration" and seconds > 1.0:
            compiles.append(seconds)  # a rollout's compile takes 10 s or more here

    jax.monitoring.register_event_duration_secs_listener(listen)
    try:
        soft = mjx_hand.rollout(gripper, plans, contact_softening=3.0, **options)
    finally:
        jax.monitoring.unregister_event_duration_listener(listen)
    assert compiles == []  # the rolled fixture's program, the factor an argument
    same = mjx_hand.rollout(gripper, plans, contact_softening=jnp.float32(1.0), **options)
    for field in ("q", "fingertips", "contact_force", "object_pos"):
        np.testing.assert_array_equal(getattr(same, field), getattr(out, field), err_msg=field)
    softer = copy.copy(gripper.mj_model)
    softer.geom_solref[:, 0] *= 3.0
    for b in range(2):
        q_cpu, tips_cpu, cube_cpu = cpu_reference(
            gripper, softer, jax.tree.map(lambda x, b=b: x[b], plans)
        )
        np.testing.assert_allclose(soft.q[b], q_cpu, atol=1e-5)
        np.testing.assert_allclose(soft.fingertips[b], tips_cpu, atol=1e-5)
        check_cube(soft.object_pos[b], cube_cpu)
    # Softer contacts give way: the cube sinks further into the floor.
    sink = np.asarray(out.object_pos[:, -1, 2]) - np.asarray(soft.object_pos[:, -1, 2])
    assert np.all(sink > 1e-4), sink
    for bad in (0.0, -2.0, float("nan"), np.ones(2)):
        with pytest.raises(ValueError, match=r"contact_softening must be a scalar > 0"):
            mjx_hand.rollout(gripper, plans, contact_softening=bad, **options)


def test_diverged_element_leaves_the_others_bit_identical(gripper, rolled):
    plans, out = rolled
    # Element 0's table is poisoned (NaN references): its physics goes non-finite.
    poisoned = plans._replace(anchor_positions=plans.anchor_positions.at[0].set(jnp.nan))
    bad = mjx_hand.rollout(gripper, poisoned, ctrl_dt=CTRL_DT, horizon=HORIZON, stride=STRIDE)
    np.testing.assert_array_equal(bad.diverged, [True, False])
    for field in ("q", "qd", "fingertips", "object_pos", "contact_force"):
        np.testing.assert_array_equal(getattr(bad, field)[1], getattr(out, field)[1], err_msg=field)
        assert np.all(np.isfinite(getattr(bad, field)[0])), field  # frozen at the last good state


def test_divergence_partway_keeps_the_frames_before_it(gripper, rolled):
    """Element 0 goes bad only when its last segment starts (a NaN there): every frame
    before matches the clean run bit for bit, and from then on it is frozen."""
    plans, out = rolled
    last = plans.num_segments - 1
    poisoned = plans._replace(anchor_positions=plans.anchor_positions.at[0, last].set(jnp.nan))
    bad = mjx_hand.rollout(gripper, poisoned, ctrl_dt=CTRL_DT, horizon=HORIZON, stride=STRIDE)
    np.testing.assert_array_equal(bad.diverged, [True, False])
    starts = np.asarray(plans.segment_start_times)[0, last]  # (J,) when each joint's NaN begins
    time = np.asarray(out.time)
    # A frame ends at `time`; its ticks ran from time - STRIDE * CTRL_DT on.
    clean = time <= float(np.min(starts)) - CTRL_DT
    assert 3 <= np.sum(clean) < len(time) - 3, (np.min(starts), time)
    for field in ("q", "qd", "fingertips", "contact_force"):
        np.testing.assert_array_equal(getattr(bad, field)[0][clean], getattr(out, field)[0][clean])
        np.testing.assert_array_equal(getattr(bad, field)[1], getattr(out, field)[1], err_msg=field)
    frozen = np.asarray(bad.q[0][~clean])
    assert np.all(np.isfinite(frozen))
    np.testing.assert_array_equal(frozen[-1], frozen[-2])  # no longer moving


def test_grasp_cost_terms(gripper, rolled):
    plans, out = rolled
    frames = out.time.shape[0]
    arrival = np.argmin(
        np.abs(np.asarray(out.time)[None] - np.asarray(plans.duration)[:, None]), axis=1
    )
    reached = np.asarray(out.fingertips)[np.arange(2), arrival]  # (2, F, 3)
    cost = mjx_hand.grasp_cost(plans, out, reached)
    assert set(cost.terms) == set(mjx_hand.TERMS)
    for name, value in cost.terms.items():
        assert (
            value.shape == (2,) and np.all(np.isfinite(value)) and np.all(np.asarray(value) >= 0)
        ), name
    np.testing.assert_allclose(
        cost.terms["arrival"], 0.0, atol=1e-12
    )  # targets = where the tips arrived
    np.testing.assert_allclose(cost.terms["duration"], plans.duration)
    # 1 cm off in x for every fingertip: arrival = 1e-4 m^2.
    shifted = mjx_hand.grasp_cost(plans, out, reached + np.array([0.01, 0.0, 0.0]))
    np.testing.assert_allclose(shifted.terms["arrival"], 1e-4, rtol=1e-4)
    # No fingertip touches the cube in these plans: the contact term is near its maximum.
    assert np.all(np.asarray(cost.terms["contact"]) > 0.25 * (0.5 / 0.25))
    # Tracking and effort from the rollout's own records (float64 NumPy, cost.py's definitions:
    # the mean squared tracking error, the mean summed squared actuator force).
    tracking = np.mean(np.square(np.asarray(out.tracking_error, np.float64)), axis=-1)
    effort = np.mean(np.asarray(out.effort, np.float64), axis=-1)
    assert np.all(tracking > 0) and np.all(effort > 0)
    np.testing.assert_allclose(cost.terms["tracking"], tracking, rtol=1e-5)
    np.testing.assert_allclose(cost.terms["effort"], effort, rtol=1e-5)
    # Contact, hold and disturbance from the records, in float64 NumPy, as the module doc
    # defines them (the default options: a 0.5-5 N band of scale 0.25 N, a 5 mm dead zone,
    # 2 cm per radian; non-smooth: the arrival frame nearest the plan's end).
    rows = np.arange(2)
    force = np.asarray(out.contact_force, np.float64)[rows, arrival]  # (2, F)
    contact = 0.25 * np.mean(
        np.logaddexp(0.0, (0.5 - force) / 0.25) + np.logaddexp(0.0, (force - 5.0) / 0.25), -1
    )
    relative = np.asarray(out.object_pos, np.float64) - np.asarray(out.palm_pos, np.float64)
    drift = np.linalg.norm(relative[:, -1] - relative[rows, arrival], axis=-1)
    hold = np.square(np.maximum(drift - 0.005, 0.0))
    pos, quat = np.asarray(out.object_pos, np.float64), np.asarray(out.object_quat, np.float64)
    dot = np.minimum(np.abs(np.sum(quat[:, :1] * quat, -1)), 1.0)
    moved = np.sum(np.square(pos - pos[:, :1]), -1) + np.square(0.02 * 2 * np.arccos(dot))
    approach = np.asarray(out.time)[None] <= np.asarray(plans.duration)[:, None]
    disturbance = np.sum(moved * approach, -1) / np.maximum(approach.sum(-1), 1)
    np.testing.assert_allclose(cost.terms["contact"], contact, rtol=1e-5)
    np.testing.assert_allclose(cost.terms["hold"], hold, rtol=1e-5, atol=1e-10)
    np.testing.assert_allclose(cost.terms["disturbance"], disturbance, rtol=1e-4, atol=1e-10)
    # The total: the default weights times these independent values.
    independent = {"tracking": tracking, "effort": effort, "arrival": 0.0,
                   "duration": np.asarray(plans.duration, np.float64), "contact": contact,
                   "hold": hold, "disturbance": disturbance, "reach": 0.0}  # fmt: skip
    assert set(independent) == set(cost.terms)
    weights = mjx_hand.DEFAULT_WEIGHTS
    expected = sum(weights[k] * independent[k] for k in independent)
    np.testing.assert_allclose(cost.total, expected, rtol=1e-5)
    with pytest.raises(ValueError, match=r"unknown cost terms \['grip'\]"):
        mjx_hand.grasp_cost(plans, out, reached, weights={"grip": 1.0})
    assert frames > 0


def test_velocity_feedforward_reduces_lag(gripper, rolled):
    """On the C MuJoCo backend (the control law is mjx_hand.control's, shared with MJX;
    feed-forward there would compile another MJX program)."""
    plans, out = rolled
    kw = dict(ctrl_dt=CTRL_DT, horizon=HORIZON, stride=STRIDE)
    plain = mjx_hand.cpu_rollout(gripper, plans, **kw)
    fed = mjx_hand.cpu_rollout(gripper, plans, **kw, velocity_feedforward=True)
    moving = np.asarray(out.time) < 0.5  # while the plan moves
    assert np.max(fed.tracking_error[:, moving]) < np.max(plain.tracking_error[:, moving])
    np.testing.assert_allclose(fed.q[:, -1], plain.q[:, -1], atol=2e-3)  # same end pose
    kp, kv = mjx_hand.control.position_gains(gripper)
    q, qd = np.array([0.1, 0.2, 0.3, 0.4]), np.array([1.0, -1.0, 2.0, 0.0])
    np.testing.assert_allclose(
        mjx_hand.control.actuator_target(q, qd, (kp, kv), True), q + kv / kp * qd
    )
    assert mjx_hand.control.actuator_target(q, qd, (kp, kv), False) is q


def test_rollout_errors_name_the_problem(gripper):
    plans = closing_plans()
    wrong_joints = lspb_jax.plan(
        np.zeros((2, 3), np.float32) + [[0.0], [0.2]], np.ones(1, np.float32), 20.0
    )
    with pytest.raises(
        ValueError, match=r"drives 3 joints but the hand has 4 actuated joints \(lf_swing"
    ):
        mjx_hand.rollout(gripper, wrong_joints)
    with pytest.raises(
        ValueError, match=r"ctrl_dt = 0.003 must be a positive multiple of the timestep 0.002"
    ):
        mjx_hand.rollout(gripper, plans, ctrl_dt=0.003)
    with pytest.raises(ValueError, match="ctrl_dt = 0.0 must be a positive multiple"):
        mjx_hand.rollout(gripper, plans, ctrl_dt=0.0)
    assert gripper.palm_mocap_id is None  # a fixed base: it cannot be lifted
    with pytest.raises(ValueError, match="lift_height needs a hand whose palm is a mocap body"):
        mjx_hand.rollout(gripper, plans, lift_height=0.05)

    def traced(durations):
        plan = lspb_jax.plan(plans.points, durations, 20.0)
        return mjx_hand.rollout(gripper, plan).q

    with pytest.raises(ValueError, match="needs a static horizon"):
        jax.jit(traced)(plans.durations)


# ---------------------------------------------------------------- the "mujoco" backend


def test_cpu_rollout_records_what_mjx_records(gripper, rolled):
    """Every recorded field of the C MuJoCo backend against the MJX rollout of the same plans
    (the cube settling on the table differs most: 7e-5 m in its first frames)."""
    plans, out = rolled
    cpu = mjx_hand.cpu_rollout(gripper, plans, ctrl_dt=CTRL_DT, horizon=HORIZON, stride=STRIDE)
    assert type(cpu) is mjx_hand.Rollout and cpu.q.dtype == np.float64
    np.testing.assert_allclose(cpu.time, out.time, rtol=1e-6)
    np.testing.assert_array_equal(cpu.q_ref, np.asarray(out.q_ref, np.float64))
    np.testing.assert_array_equal(cpu.diverged, out.diverged)
    tolerance = {"q": 1e-5, "qd": 1e-3, "fingertips": 1e-5, "palm_pos": 1e-6,
                 "object_pos": 2e-4, "object_quat": 1e-3, "contact_force": 1e-3,
                 "tracking_error": 1e-5}  # fmt: skip
    for field, atol in tolerance.items():
        np.testing.assert_allclose(
            getattr(cpu, field), getattr(out, field), atol=atol, err_msg=field
        )
    np.testing.assert_allclose(cpu.effort, out.effort, rtol=1e-3, atol=1e-6)
    # Velocity feed-forward and the chunking over the batch change nothing else.
    one_by_one = mjx_hand.cpu_rollout(
        gripper, plans, ctrl_dt=CTRL_DT, horizon=HORIZON, stride=STRIDE, chunk_size=1, num_threads=1
    )
    for field in ("q", "fingertips", "contact_force"):
        np.testing.assert_array_equal(getattr(one_by_one, field), getattr(cpu, field))


def test_cpu_rollout_divergence_is_frozen_and_isolated(gripper, rolled):
    """As in MJX: a NaN reference in element 0's last segment flags it and freezes it at its
    last good tick; its earlier frames and element 1 are those of the clean run."""
    plans, _ = rolled
    clean = mjx_hand.cpu_rollout(gripper, plans, ctrl_dt=CTRL_DT, horizon=HORIZON, stride=STRIDE)
    last = plans.num_segments - 1
    poisoned = plans._replace(anchor_positions=plans.anchor_positions.at[0, last].set(jnp.nan))
    bad = mjx_hand.cpu_rollout(gripper, poisoned, ctrl_dt=CTRL_DT, horizon=HORIZON, stride=STRIDE)
    np.testing.assert_array_equal(bad.diverged, [True, False])
    starts = float(np.min(np.asarray(plans.segment_start_times)[0, last]))
    ok = np.asarray(clean.time) <= starts - CTRL_DT
    assert 3 <= ok.sum() < len(ok) - 3
    for field in ("q", "qd", "fingertips", "contact_force", "effort"):
        np.testing.assert_array_equal(getattr(bad, field)[0][ok], getattr(clean, field)[0][ok])
        np.testing.assert_array_equal(
            getattr(bad, field)[1], getattr(clean, field)[1], err_msg=field
        )
        frozen = getattr(bad, field)[0][~ok]
        assert np.all(np.isfinite(frozen)) and np.all(frozen == frozen[-1]), field
    # A speed limit below what the closing reaches: flagged from the first fast tick.
    slow = mjx_hand.cpu_rollout(
        gripper, plans, ctrl_dt=CTRL_DT, horizon=HORIZON, stride=STRIDE, max_speed=0.5
    )
    assert np.all(slow.diverged)
    np.testing.assert_array_equal(slow.q[:, -1], slow.q[:, -2])
    assert np.max(np.abs(slow.qd)) <= 0.5


def test_cpu_rollout_errors_name_the_problem(gripper):
    plans = closing_plans()
    with pytest.raises(ValueError, match="ctrl_dt = 0.003 must be a positive multiple"):
        mjx_hand.cpu_rollout(gripper, plans, ctrl_dt=0.003)
    with pytest.raises(ValueError, match="lift_height needs a hand whose palm is a mocap body"):
        mjx_hand.cpu_rollout(gripper, plans, lift_height=0.05)
    bare = mjx_hand.Hand.from_model(gripper.mj_model)
    with pytest.raises(ValueError, match=r"has none \(made by Hand.from_model without spec=\)"):
        mjx_hand.cpu_rollout(bare, plans)


def test_object_variants_start_from_the_keyframe():
    """With a keyframe, rollouts on object variants start where the hand's own do (keyframe 0),
    the object moved by each variant's offset, on C MuJoCo and in the MJX batched model."""
    text = (
        open(GRIPPER)
        .read()
        .replace(
            "</mujoco>",
            '<keyframe><key name="home" qpos="0 0 0 0  0 0.05 0.02 1 0 0 0"/></keyframe></mujoco>',
        )
    )
    hand = mjx_hand.Hand.load(text)
    friction = float(hand.mj_model.geom_friction[mjx_hand.objects.object_geom(hand), 0])
    nominal = mjx_hand.nominal_objects(friction, 2)
    objects = nominal._replace(offset=np.array([[0.0, 0.0], [0.01, -0.005]]))
    plans = closing_plans()  # the fingers close on empty space: the cube is 5 cm to the side
    options = dict(ctrl_dt=CTRL_DT, horizon=0.2, stride=STRIDE)
    alone = mjx_hand.cpu_rollout(hand, plans, **options)
    varied = mjx_hand.cpu_rollout(hand, plans, objects=objects, **options)
    np.testing.assert_allclose(alone.object_pos[:, 0], [[0.0, 0.05, 0.02]] * 2, atol=5e-4)
    np.testing.assert_allclose(varied.object_pos[0], alone.object_pos[0], atol=1e-9)
    np.testing.assert_allclose(
        varied.object_pos[1], alone.object_pos[1] + [0.01, -0.005, 0.0], atol=1e-9
    )
    np.testing.assert_allclose(varied.q, alone.q, atol=1e-9)
    start = mjx_hand.objects.batched_model(hand, objects).qpos0
    np.testing.assert_allclose(start[:, 4:7], [[0.0, 0.05, 0.02], [0.01, 0.045, 0.02]], atol=1e-12)
    np.testing.assert_array_equal(start[:, 7:], [[1.0, 0.0, 0.0, 0.0]] * 2)


def test_unplanned_actuators_hold_the_keyframe_on_both_backends():
    """A keyframe's ctrl drives the actuators a plan does not (they were sent to 0): with
    lf_swing unplanned and held at 0.3 by keyframe 0, the left fingertip stays where MuJoCo's
    kinematics puts it at that joint angle, on MJX and on C MuJoCo."""
    text = (
        open(GRIPPER)
        .read()
        .replace(
            "</mujoco>",
            '<keyframe><key name="home" qpos="0.3 0 0 0  0 0 0.02 1 0 0 0" ctrl="0.3 0 0 0"/>'
            "</keyframe></mujoco>",
        )
    )
    hand = mjx_hand.Hand.load(text, actuated_joints=("lf_bend", "rf_swing", "rf_bend"))
    np.testing.assert_array_equal(hand.ctrl0, [0.3, 0.0, 0.0, 0.0])
    points = np.array([[[0.0, 0.0, 0.0], [0.2, 0.3, 0.2]]], np.float32)
    plans = lspb_jax.plan(points, np.full((1, 1), 0.3, np.float32), 20.0)
    options = dict(ctrl_dt=CTRL_DT, horizon=0.4, stride=STRIDE)
    m = hand.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = hand.qpos0
    d.qpos[hand.qpos_ids] = points[0, -1]
    mujoco.mj_kinematics(m, d)
    expected = d.site_xpos[hand.fingertip_site_ids[0]]  # lf_swing at 0.3, the plan's end
    for out in (
        mjx_hand.cpu_rollout(hand, plans, **options),
        mjx_hand.rollout(hand, plans, **options),
    ):
        np.testing.assert_allclose(np.asarray(out.fingertips)[0, -1, 0], expected, atol=2e-3)


def test_rollouts_start_at_the_keyframes_mocap_pose():
    """Keyframe 0's mocap position is where the palm starts (it started at the mocap body's
    own position, so the weld yanked a hand raised by its keyframe back down)."""
    spec = mujoco.MjSpec.from_file(mjx_hand.DEFAULT_MODEL)
    m0 = spec.compile()
    qpos = m0.qpos0.copy()
    qpos[2] += 0.01  # the hand's free base, 1 cm higher
    mpos = m0.body_pos[m0.body_mocapid >= 0].reshape(-1).copy()
    mpos[2] += 0.01  # and its mocap palm
    spec.add_key(name="home", qpos=qpos, mpos=mpos, mquat=[1, 0, 0, 0])
    hand = mjx_hand.Hand.load(spec)
    np.testing.assert_allclose(hand.mocap_pos0[hand.palm_mocap_id], mpos[:3])
    task = mjx_hand.default_task(hand)
    plans = lspb_jax.plan(task.points[None], task.durations[None], task.accels[None])
    out = mjx_hand.cpu_rollout(hand, plans, ctrl_dt=CTRL_DT, horizon=1.0, stride=STRIDE)
    np.testing.assert_allclose(np.asarray(out.palm_pos)[0, :, 2], mpos[2], atol=1e-3)
    time = np.asarray(out.time)
    arrived = np.argmin(np.abs(time - float(plans.duration[0]) - 0.1))
    error = np.linalg.norm(np.asarray(out.fingertips)[0, arrived] - task.targets, axis=-1)
    assert np.all(error < np.asarray(task.residual[1]) + 3e-3), error  # the IK's pose, reached


def test_a_mocap_marker_is_not_the_palm():
    """Only a mocap body that carries the hand (the fingers hang from it, or it is welded to
    their base) is the palm: a marker beside a fixed gripper is not (it became the palm, and
    lift_height lifted the marker), nor one beside the default hand's welded palm."""
    marker = '<body name="marker" mocap="true" pos="0.2 0 0.1"><geom type="sphere" size="0.01" contype="0" conaffinity="0"/></body>'
    gripper = mjx_hand.Hand.load(
        open(GRIPPER).read().replace("</worldbody>", marker + "</worldbody>")
    )
    assert gripper.palm_mocap_id is None
    assert (
        mujoco.mj_id2name(gripper.mj_model, mujoco.mjtObj.mjOBJ_BODY, gripper.palm_body_id)
        == "base"
    )
    with pytest.raises(ValueError, match="lift_height needs a hand whose palm is a mocap body"):
        mjx_hand.cpu_rollout(gripper, closing_plans(), lift_height=0.05)
    spec = mujoco.MjSpec.from_file(mjx_hand.DEFAULT_MODEL)
    spec.worldbody.add_body(name="marker", mocap=True, pos=[0.2, 0, 0.1])
    hand = mjx_hand.Hand.load(spec)
    assert mujoco.mj_id2name(hand.mj_model, mujoco.mjtObj.mjOBJ_BODY, hand.palm_body_id) == "palm"
    assert hand.palm_mocap_id == hand.mj_model.body_mocapid[hand.palm_body_id]


def test_no_object_no_contact_force_on_c_mujoco():
    """Without an object the recorded fingertip forces are zero on C MuJoCo, as on MJX (its
    contact sensors had no reference body and counted the fingertips pressing the floor)."""
    text = open(GRIPPER).read()
    start, end = (
        text.index('<body name="cube"'),
        text.index("</body>", text.index('<body name="cube"')),
    )
    bare = text[:start] + text[end + len("</body>") :]
    hand = mjx_hand.Hand.load(bare.replace('pos="0 0 0.12"', 'pos="0 0 0.07"'))  # tips on the floor
    assert hand.object_body_id is None
    plans = closing_plans()
    out = mjx_hand.cpu_rollout(hand, plans, ctrl_dt=CTRL_DT, horizon=0.3, stride=STRIDE)
    m = hand.mj_model
    d = mujoco.MjData(m)
    d.qpos[hand.qpos_ids] = np.asarray(plans.points)[0, -1]
    mujoco.mj_forward(m, d)
    assert d.ncon > 0  # the fingertips do touch the floor there
    np.testing.assert_array_equal(out.contact_force, 0.0)


def replay(hand, plans, options):
    """An independent C MuJoCo reference for ``cpu_rollout``, built from the model alone:
    from keyframe 0's configuration (the model's qpos0 without one) with the plan's first
    point, at rest; at every control tick the plan at the tick's start on
    the planned servos and keyframe 0's ctrl on the others, the mocap bodies at
    keyframe 0's pose, stepped one ``mj_step`` at a time. At each recorded frame's last
    step (whose forward pass ``d`` holds after ``mj_step``): the fingertip sites, the
    normal force by ``mj_contactForce`` of every contact between a fingertip's rigid body
    and the object's (the bodies welded together, by ``body_weldid``), the effort and the
    most contacts of one fingertip."""
    m = hand.mj_model
    assert m.neq == 0  # no coupled joints to follow in these models
    ctrl_dt, stride = options["ctrl_dt"], options["stride"]
    substeps = int(round(ctrl_dt / m.opt.timestep))
    ticks = int(np.ceil(options["horizon"] / ctrl_dt / stride)) * stride  # whole frames
    B, K, F = plans.points.shape[0], ticks // stride, hand.num_fingertips
    out = dict(fingertips=np.zeros((B, K, F, 3)), contact=np.zeros((B, K, F)),
               effort=np.zeros((B, K)), most=0)  # fmt: skip
    for b in range(B):
        plan_b = jax.tree.map(lambda x, b=b: np.asarray(x)[b], plans)
        dtype = plan_b.points.dtype  # each tick's start, in the plan's dtype (as MJX's)
        reference = lspb_jax.evaluate_numpy(
            plan_b, np.arange(ticks, dtype=dtype) * dtype.type(ctrl_dt)
        ).q
        d = mujoco.MjData(m)
        d.qpos[:] = m.key_qpos[0] if m.nkey else m.qpos0
        d.qpos[hand.qpos_ids] = plan_b.points[0]
        if m.nkey and m.nmocap:
            d.mocap_pos[:] = m.key_mpos[0].reshape(-1, 3)
            d.mocap_quat[:] = m.key_mquat[0].reshape(-1, 4)
        for tick in range(ticks):
            d.ctrl[:] = m.key_ctrl[0] if m.nkey else 0.0
            d.ctrl[hand.actuator_ids] = reference[tick]
            for _ in range(substeps):
                mujoco.mj_step(m, d)
            if (tick + 1) % stride:
                continue
            k = (tick + 1) // stride - 1
            out["fingertips"][b, k] = d.site_xpos[hand.fingertip_site_ids]
            out["effort"][b, k] = np.sum(np.square(d.actuator_force))
            force, touching = np.zeros(6), np.zeros(F, int)
            weld = m.body_weldid
            for i in range(d.ncon):
                c = d.contact[i]
                bodies = {int(weld[m.geom_bodyid[c.geom1]]), int(weld[m.geom_bodyid[c.geom2]])}
                for f, tip in enumerate(hand.fingertip_body_ids):
                    if bodies == {int(weld[tip]), int(weld[hand.object_body_id])}:
                        mujoco.mj_contactForce(m, d, i, force)
                        out["contact"][b, k, f] += force[0]
                        touching[f] += 1
            out["most"] = max(out["most"], int(touching.max(initial=0)))
    return out


def pressing_plans():
    points = np.array([[[0.0], [-0.06]], [[0.0], [-0.07]]], np.float32)
    return lspb_jax.plan_numpy(points, np.full((2, 1), 0.3, np.float32), 5.0)


def test_c_mujoco_sums_every_contact_of_a_fingertip():
    """A fingertip of two box pads pressed onto a box touches it at 8 points, more than
    the recorder's first CONTACT_SLOTS (4): the recorded normal force is still the sum over
    all of them, as in the step-by-step replay (it recorded half the force before the
    slots widened)."""
    hand = mjx_hand.Hand.load(PRESSER)
    plans = pressing_plans()
    options = dict(ctrl_dt=CTRL_DT, horizon=0.5, stride=STRIDE)
    out = mjx_hand.cpu_rollout(hand, plans, **options)
    expected = replay(hand, plans, options)
    assert expected["most"] > cpu_rollout_module.CONTACT_SLOTS  # the case this test is for
    assert np.all(expected["contact"][:, -1] > 1.0)  # pressing
    np.testing.assert_allclose(out.contact_force, expected["contact"], rtol=1e-9, atol=1e-12)
    again = mjx_hand.cpu_rollout(hand, plans, **options)  # with the width it found
    for field in mjx_hand.Rollout._fields:
        np.testing.assert_array_equal(getattr(again, field), getattr(out, field), field)


def test_contacts_count_for_the_rigid_fingertip_and_object():
    """The fingertip site on a geomless body welded below the pads, and the object's top
    on a body welded to it: the contacts of the welded bodies count (both backends counted
    none: 0 N recorded against about 2 N pressed; MJX agrees with C MuJoCo on these models
    to 1.4e-4 N, checked by hand, not here: an MJX compile)."""
    text = open(PRESSER).read()
    tip_below = text.replace(
        '<site name="press_tip" pos="0 0 -0.005" size="0.003"/>',
        '<body name="tip_marker" pos="0 0 -0.005"><site name="press_tip" size="0.003"/></body>',
    )
    top_welded = text.replace(
        '<geom name="block" type="box" size="0.03 0.03 0.02" mass="0.2"/>',
        '<geom name="block" type="box" size="0.03 0.03 0.01" pos="0 0 -0.01" mass="0.1"/>'
        '<body name="block_top" pos="0 0 0.01">'
        '<geom name="block_top" type="box" size="0.03 0.03 0.01" mass="0.1"/></body>',
    )
    plans = pressing_plans()
    options = dict(ctrl_dt=CTRL_DT, horizon=0.5, stride=STRIDE)
    for model in (tip_below, top_welded):
        assert model != text
        hand = mjx_hand.Hand.load(model)
        out = mjx_hand.cpu_rollout(hand, plans, **options)
        expected = replay(hand, plans, options)
        assert np.all(expected["contact"][:, -1] > 1.0)  # pressing
        np.testing.assert_allclose(out.contact_force, expected["contact"], rtol=1e-9, atol=1e-12)


def test_a_hand_with_sensors_mjx_refuses_loads():
    """A hand with a ``touch`` and a body ``contact`` sensor of its own (MJX's put_model
    refuses the latter): it loads, its MJX model leaves the sensors out (nothing reads
    them), and C MuJoCo records the same as without them."""
    text = open(GRIPPER).read()
    sensed = text.replace(
        "</actuator>",
        '</actuator>\n  <sensor><touch site="lf_fingertip"/>'
        '<contact body1="left_outer" body2="cube" data="found force"/></sensor>',
    )
    hand, plain = mjx_hand.Hand.load(sensed), mjx_hand.Hand.load(text)
    assert hand.mj_model.nsensor == 2 and hand.model.nsensor == 0
    options = dict(ctrl_dt=CTRL_DT, horizon=0.3, stride=STRIDE)
    out = mjx_hand.cpu_rollout(hand, closing_plans(), **options)
    expected = mjx_hand.cpu_rollout(plain, closing_plans(), **options)
    for field in mjx_hand.Rollout._fields:
        np.testing.assert_array_equal(getattr(out, field), getattr(expected, field), field)


@pytest.mark.filterwarnings("ignore:flex 'strand' is not rigid:UserWarning")
def test_a_hand_mjx_cannot_simulate_loads_for_c_mujoco(monkeypatch):
    """The gripper with a flex beside it (MJX has none): it loaded for neither backend
    (MJX's NotImplementedError from put_model). Now it loads with no MJX model and the
    reason; C MuJoCo records what the step-by-step replay does, ``"auto"`` picks C MuJoCo
    even where a GPU would pick MJX, and what needs MJX says why it cannot run."""
    from mjx_hand.backend import resolve_backend

    strand = (  # a flex of two bodies beside the gripper, touching nothing
        '<body name="s1" pos="0.1 0 0.01"/><body name="s2" pos="0.12 0 0.01"/></worldbody>\n'
        '  <deformable><flex name="strand" dim="1" body="s1 s2" vertex="0 0 0 0 0 0" '
        'element="0 1" radius="0.002"/></deformable>'
    )
    text = open(GRIPPER).read().replace("</worldbody>", strand)
    hand = mjx_hand.Hand.load(text)
    assert hand.mj_model.nflex == 1 and hand.model is None
    assert "Flex" in hand.mjx_refusal
    task = mjx_hand.default_task(hand)
    plans = lspb_jax.plan_numpy(task.points[None], task.durations[None], task.accels[None])
    options = dict(ctrl_dt=CTRL_DT, horizon=float(plans.duration[0]) + 0.2, stride=STRIDE)
    out = mjx_hand.cpu_rollout(hand, plans, **options)
    expected = replay(hand, plans, options)
    assert np.all(expected["contact"][:, -1] > 0.1)  # it grasps
    np.testing.assert_allclose(out.fingertips, expected["fingertips"], atol=1e-12)
    np.testing.assert_allclose(out.contact_force, expected["contact"], rtol=1e-9, atol=1e-12)
    monkeypatch.setattr(mjx_hand.backend, "default_backend", lambda: "mjx")  # as with a GPU
    assert resolve_backend("auto") == "mjx" and resolve_backend("auto", hand) == "mujoco"
    objective = mjx_hand.Objective.create(hand, task)
    assert objective.forward_backend == "mujoco"
    assert np.isfinite(objective(task.durations[None], task.accels[None]).cost.total).all()
    refusal = r"MJX cannot simulate this hand \(Flex"
    with pytest.raises(ValueError, match=refusal):
        mjx_hand.rollout(hand, jax.tree.map(jnp.asarray, plans), **options)
    with pytest.raises(ValueError, match=refusal):
        mjx_hand.solve_ik(hand, task.targets, backend="mjx")
    with pytest.raises(ValueError, match=refusal):
        mjx_hand.tune(objective.with_backend("mjx"), task.durations[None], task.accels[None])
    # A flex on a fingertip that touches the object is refused on C MuJoCo: its contacts
    # have no geom, which the recording's contact sensors match on (in a replay of this
    # grasp, all of the left fingertip's 4 N on the cube went through the flex, unrecorded).
    skin = (
        '<body name="skin1" pos="0.006 0 -0.03"/><body name="skin2" pos="0.006 0 -0.036"/>'
        '</body>\n      </body>\n      <body name="right"'
    )
    on_tip = text.replace('</body>\n      </body>\n      <body name="right"', skin, 1).replace(
        'body="s1 s2" vertex="0 0 0 0 0 0" element="0 1"',
        'body="left_outer skin1 skin2" vertex="0 0 0 0 0 0 0 0 0" element="0 1 1 2"',
    )
    assert on_tip.count("skin1") == 2
    with pytest.raises(ValueError, match="flex 'strand' is on fingertip 'lf_fingertip'"):
        mjx_hand.cpu_rollout(mjx_hand.Hand.load(on_tip), plans, **options)
    inert = on_tip.replace(
        'radius="0.002"/>', 'radius="0.002"><contact contype="0" conaffinity="0"/></flex>'
    )
    inert_hand = mjx_hand.Hand.load(inert)  # the flex touches nothing: recorded as replayed
    np.testing.assert_allclose(
        mjx_hand.cpu_rollout(inert_hand, plans, **options).contact_force,
        replay(inert_hand, plans, options)["contact"], rtol=1e-9, atol=1e-12,
    )  # fmt: skip


def test_default_task_spreads_mesh_fingertips_by_their_width():
    """Two fingertips side by side, with 14 mm capsule pads or mesh pads 14 mm wide and
    42 mm long: the same targets (a mesh pad's width was its bounding radius, 27 mm here,
    which moved the side-by-side fingers' targets 8 mm, around the cube's corner)."""
    text = open(THREE_FINGERS).read()
    mesh = text.replace("<worldbody>", PAD_MESH + "\n  <worldbody>")
    for pad in ("la_pad", "lb_pad", "right_pad"):
        mesh = mesh.replace(
            f'<geom name="{pad}" type="capsule" fromto="0 0 0 0 0 -0.035" size="0.007"',
            f'<geom name="{pad}" type="mesh" mesh="pad"',
        )
    assert mesh.count('mesh="pad"') == 3
    capsule = mjx_hand.default_task(mjx_hand.Hand.load(text))
    meshed = mjx_hand.default_task(mjx_hand.Hand.load(mesh))
    assert capsule.targets[0, 1] - capsule.targets[1, 1] > 0.014  # spread by at least a pad
    np.testing.assert_allclose(meshed.targets, capsule.targets, atol=1e-12)


def test_effort_of_saturated_and_unplanned_actuators():
    """The effort (the squared actuator forces, summed) at every recorded frame against the
    replay's MuJoCo ``actuator_force``: a servo whose force saturates (forcerange), and
    actuators the plan does not drive on a dial beside the gripper, holding keyframe 0's
    ctrl: a motor and a filtered position servo. (A plan past a ctrlrange is refused.)"""
    text = open(GRIPPER).read()
    text = text.replace('name="m_rf_swing" joint="rf_swing" ctrlrange="-0.8 0.8"',
                        'name="m_rf_swing" joint="rf_swing" ctrlrange="-0.8 0.8" forcerange="-0.05 0.05"')  # fmt: skip
    dial = (
        '<body name="dial" pos="0.2 0 0.05"><joint name="dial" axis="0 0 1" damping="0.01"/>'
        '<geom type="cylinder" size="0.01 0.005" mass="0.01"/></body>\n  </worldbody>'
    )
    text = text.replace("</worldbody>", dial).replace(
        "</actuator>",
        '<position name="dial_servo" joint="dial" kp="1" timeconst="0.05"/>'
        '<motor name="dial_push" joint="dial"/></actuator>\n'
        '  <keyframe><key qpos="0 0 0 0 0 0 0.02 1 0 0 0 0" ctrl="0 0 0 0 0.5 0.02"/></keyframe>',
    )
    hand = mjx_hand.Hand.load(text, actuated_joints=("lf_swing", "lf_bend", "rf_swing", "rf_bend"))
    plans = closing_plans()
    options = dict(ctrl_dt=CTRL_DT, horizon=HORIZON, stride=STRIDE)
    out = mjx_hand.cpu_rollout(hand, plans, **options)
    expected = replay(hand, plans, options)
    np.testing.assert_allclose(out.effort, expected["effort"], rtol=1e-13, atol=0)
    m, d = hand.mj_model, mujoco.MjData(hand.mj_model)
    mujoco.mj_resetDataKeyframe(m, d, 0)
    d.ctrl[:] = m.key_ctrl[0]
    d.ctrl[hand.actuator_ids] = plans.points[0, -1]  # closed: rf_swing saturated
    mujoco.mj_forward(m, d)
    assert abs(d.actuator_force[2]) == pytest.approx(0.05)  # at its forcerange
    mujoco.mj_step(m, d, nstep=20)
    assert abs(d.actuator_force[4]) > 1e-3 and d.actuator_force[5] == pytest.approx(0.02)


def test_a_plan_outside_a_joints_range_is_refused_by_name():
    """A via point past a servo's ctrlrange (or a joint's limits): MuJoCo clamps the command,
    and the joint silently stopped short of it. Named on both backends
    and by the objective; under a trace it is not checked (nothing concrete to name)."""
    text = bend_ctrlrange("-0.2 0.3")
    hand = mjx_hand.Hand.load(text)
    np.testing.assert_allclose(hand.joint_ranges[1], [-0.2, 0.3])
    plans = closing_plans()  # element 0 closes lf_bend to 0.5, element 1 to 0.25
    options = dict(ctrl_dt=CTRL_DT, horizon=0.3, stride=STRIDE)
    message = r"plan.points\[0, 1, 1\] = 0.5 is outside the range \[-0.2, 0.3\] of joint 'lf_bend'"
    with pytest.raises(ValueError, match=message):
        mjx_hand.cpu_rollout(hand, plans, **options)
    with pytest.raises(ValueError, match=message):
        mjx_hand.rollout(hand, plans, **options)
    inside = jax.tree.map(lambda x: x[1:], plans)
    assert mjx_hand.cpu_rollout(hand, inside, **options).q.shape[0] == 1
    task = mjx_hand.default_task(hand)
    points = np.asarray(task.points).copy()
    points[-1, 1] = 0.5
    with pytest.raises(ValueError, match=r"points\[2, 1\] = 0.5 is outside the range"):
        mjx_hand.Objective.create(hand, task, points=points)
    objective = mjx_hand.Objective.create(hand, task)
    with pytest.raises(ValueError, match=r"points\[0, 2, 1\] = 0.5 is outside the range"):
        objective(task.durations[None], task.accels[None], points[None])
    # The start is where the hand is, not a command: a model whose qpos0 lies outside a
    # ctrlrange (0 below lf_bend's 0.1 here) still plans and rolls out from it.
    starts_outside = mjx_hand.Hand.load(bend_ctrlrange("0.1 0.3"))
    task = mjx_hand.default_task(starts_outside)
    assert task.points[0, 1] == 0.0 and task.points[1:, 1].min() >= 0.1 - 1e-6
    scored = mjx_hand.Objective.create(starts_outside, task, backend="mujoco")(
        task.durations[None], task.accels[None]
    )
    assert np.all(scored.feasible) and not np.any(scored.diverged)
    assert np.isfinite(scored.cost.total).all()


def test_c_mujoco_calls_from_several_threads_share_its_pool_safely():
    """The C MuJoCo backend keeps its thread pool and MjData across calls: calls from four
    Python threads at once record what one call alone does."""
    import concurrent.futures

    hand = mjx_hand.Hand.load(GRIPPER)
    plans = closing_plans()
    options = dict(ctrl_dt=CTRL_DT, horizon=0.3, stride=STRIDE)
    alone = mjx_hand.cpu_rollout(hand, plans, **options)
    with concurrent.futures.ThreadPoolExecutor(4) as workers:
        outs = list(workers.map(lambda _: mjx_hand.cpu_rollout(hand, plans, **options), range(8)))
    for out in outs:
        for field in mjx_hand.Rollout._fields:
            np.testing.assert_array_equal(getattr(out, field), getattr(alone, field), field)
    # One pool per thread count, and a bounded few sets of MjData, however many hands.
    pools = dict(cpu_rollout_module._POOLS)
    for _ in range(4):
        mjx_hand.cpu_rollout(mjx_hand.Hand.load(GRIPPER), plans, **options)
    assert cpu_rollout_module._POOLS == pools
    assert len(cpu_rollout_module._DATAS) <= cpu_rollout_module._KEPT_DATAS


def test_object_variants_the_model_would_ignore_are_refused():
    """Randomized objects where the edit would not take: a mesh object's size (the geom's
    size does not scale a mesh; the body was still moved, floating it 3.6 mm at x1.18), and
    friction under an explicit contact pair (whose friction overrides the geom's)."""
    from mjx_hand.objects import Objects, object_models

    text = open(GRIPPER).read()
    larger = Objects(np.array([1.18]), np.ones(1), np.full(1, 0.7), np.zeros((1, 2)))
    mesh = text.replace(
        '<geom name="cube_geom" type="box" size="0.02 0.02 0.02"',
        '<geom name="cube_geom" type="mesh" mesh="cube"',
    ).replace(
        "<worldbody>",
        '<asset><mesh name="cube" vertex="-.02 -.02 -.02 .02 -.02 -.02 -.02 .02 -.02 '
        '.02 .02 -.02 -.02 -.02 .02 .02 -.02 .02 -.02 .02 .02 .02 .02 .02"/></asset>\n  <worldbody>',
    )
    with pytest.raises(ValueError, match="the object is a mesh"):
        object_models(mjx_hand.Hand.load(mesh), larger)
    same_size = larger._replace(radius_scale=np.ones(1))
    assert len(object_models(mjx_hand.Hand.load(mesh), same_size)) == 1  # mass, friction: fine
    paired = text.replace(
        "</actuator>",
        '</actuator>\n  <contact><pair geom1="floor" geom2="cube_geom" friction="1.5 1.5 0.005 '
        '0.0001 0.0001"/></contact>',
    )
    with pytest.raises(ValueError, match="explicit contact pairs"):
        object_models(mjx_hand.Hand.load(paired), same_size)


def test_c_mujoco_records_unnamed_actuators_and_bodies():
    """The recording sensors name what they read: an unnamed actuator and an unnamed
    fingertip body are given names (MuJoCo refused the sensors before), and the effort
    and forces match the replay."""
    text = open(PRESSER).read().replace('<position name="press" ', "<position ")
    text = text.replace('<body name="finger" ', "<body ")
    hand = mjx_hand.Hand.load(text)
    plans = pressing_plans()
    options = dict(ctrl_dt=CTRL_DT, horizon=0.5, stride=STRIDE)
    out = mjx_hand.cpu_rollout(hand, plans, **options)
    expected = replay(hand, plans, options)
    np.testing.assert_allclose(out.effort, expected["effort"], rtol=1e-12)
    np.testing.assert_allclose(out.contact_force, expected["contact"], rtol=1e-9, atol=1e-12)


TURNED_PALM = os.path.join(os.path.dirname(__file__), "models", "turned_palm.xml")


def test_c_mujoco_keeps_the_keyframes_mocap_orientation():
    """Keyframe 0 moves the mocap palm and turns it 90 degrees about z: the fingertips are recorded
    turned with it (mujoco.rollout reset the mocap orientation to the body's, 5 cm off)."""
    hand = mjx_hand.Hand.load(TURNED_PALM)
    plans = lspb_jax.plan_numpy(
        np.array([[[0.0], [0.3]]], np.float32), np.full((1, 1), 0.3, np.float32), 20.0
    )
    options = dict(ctrl_dt=CTRL_DT, horizon=0.4, stride=STRIDE)
    out = mjx_hand.cpu_rollout(hand, plans, **options)
    expected = replay(hand, plans, options)
    offset = expected["fingertips"][0, -1, 0, :2] - hand.mj_model.key_mpos[0][:2]
    assert offset[1] > 0.03 and abs(offset[0]) < 0.01  # the finger turned onto the y axis
    np.testing.assert_allclose(out.fingertips, expected["fingertips"], atol=1e-12)
    # MJX would leave the palm's children at the model's pose: refused by name.
    with pytest.raises(ValueError, match="mocap body that the fingers hang from"):
        mjx_hand.rollout(hand, jax.tree.map(jnp.asarray, plans), **options)


def test_models_the_rollouts_cannot_follow_are_refused():
    text = open(GRIPPER).read()
    # Two servos on one planned joint: the plan would drive one, the other hold ctrl0.
    two = text.replace(
        "<actuator>",
        '<actuator>\n    <position name="holder" joint="lf_swing" ctrlrange="-0.8 0.8"/>',
    )
    with pytest.raises(ValueError, match=r"planned joint 'lf_swing' has 2 actuators"):
        mjx_hand.Hand.load(two)
    # RK4: the backends would record different stages of the step.
    rk4 = mjx_hand.Hand.load(
        text.replace('<option timestep="0.002"', '<option integrator="RK4" timestep="0.002"')
    )
    with pytest.raises(ValueError, match="RK4 integrator"):
        mjx_hand.cpu_rollout(rk4, closing_plans(), ctrl_dt=CTRL_DT, horizon=0.3, stride=STRIDE)


def test_ik_keeps_within_the_actuators_ctrlrange():
    """A position servo's ctrlrange narrower than its joint's range bounds the IK (it solved
    to 1.0 rad where the servo could command at most 0.4, and the servo clipped silently)."""
    hand = mjx_hand.Hand.load(bend_ctrlrange("-0.2 0.4"))
    np.testing.assert_allclose(hand.joint_ranges[1], [-0.2, 0.4])
    m = hand.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = hand.qpos0
    d.qpos[hand.qpos_ids] = [0.3, 1.0, 0.3, 1.0]  # lf_bend past its servo's reach
    mujoco.mj_kinematics(m, d)
    targets = d.site_xpos[hand.fingertip_site_ids].copy()
    solved = mjx_hand.solve_ik(hand, targets, backend="mujoco", iterations=200)
    assert np.asarray(solved.q)[1] <= 0.4 + 1e-9
    residual = np.asarray(solved.residual)
    assert residual[0] > 1e-3 and residual[1] < 1e-3  # the left tip cannot get there
    with pytest.raises(
        ValueError, match=r"actuator 'm_lf_bend''s ctrlrange \[2.0, 3.0\] does not overlap"
    ):
        mjx_hand.Hand.load(bend_ctrlrange("2 3"))
