"""The embedded three-finger hand: model, grasp and hold, MJX vs CPU MuJoCo, IK.

One module-scoped batch of 64 closing plans followed by a palm lift (element
0 the nominal grasp, the others other closing depths and blend
accelerations) serves the physics tests: MJX compiles slowly on a CPU, and
the batch costs no more to compile than one plan.
"""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from conftest import x64_enabled

import lspb_jax
import mjx_hand
from mjx_hand.model import lowest_offset

pytestmark = pytest.mark.timeout(1200)

# Each finger closes along prox : mid : dist = 1 : 0.7 : 0.5 until it touches the
# default sphere (found in CPU MuJoCo while tuning the model), plus 0.05 rad.
CLOSED = np.array([0, 0, 0.51, 0.37, 0.28, 0.47, 0.34, 0.26, 0, 0.51, 0.37, 0.28], np.float32)
CTRL_DT, STRIDE, HORIZON, LIFT, LIFT_START, LIFT_TIME = 0.01, 10, 1.8, 0.08, 0.9, 0.5


@pytest.fixture(scope="module")
def hand():
    return mjx_hand.Hand.load()


ROLLOUT = dict(
    ctrl_dt=CTRL_DT,
    stride=STRIDE,
    horizon=HORIZON,
    lift_height=LIFT,
    lift_start=LIFT_START,
    lift_duration=LIFT_TIME,
)


def closing_settings():
    """(64,) closing depth (a factor on CLOSED) and blend acceleration [rad/s^2]; element 0
    is the nominal grasp (1.0, 8.0)."""
    depth, accel = np.meshgrid([1.0, 0.4, 0.8, 1.15], np.geomspace(8.0, 48.0, 16), indexing="ij")
    return depth.reshape(-1).astype(np.float32), accel.reshape(-1).astype(np.float32)


@pytest.fixture(scope="module")
def grasp(hand):
    depth, accel = closing_settings()
    points = np.stack([np.zeros((64, 12), np.float32), depth[:, None] * CLOSED], axis=1)
    planned = lspb_jax.plan(
        points,
        np.full((64, 1), 0.6, np.float32),
        np.broadcast_to(accel[:, None, None], (64, 2, 12)),
    )
    return planned, mjx_hand.rollout(hand, planned, **ROLLOUT)


def test_model_structure(hand):
    assert hand.joint_names == (
        "wrist_rot",
        "f1_abd",
        "f1_prox",
        "f1_mid",
        "f1_dist",
        "f2_prox",
        "f2_mid",
        "f2_dist",
        "f3_abd",
        "f3_prox",
        "f3_mid",
        "f3_dist",
    )
    assert hand.fingertip_names == ("f1_tip", "f2_tip", "f3_tip")
    assert hand.palm_mocap_id is not None and hand.object_body_id is not None
    m = hand.mj_model
    assert m.ngeom < 40 and m.opt.timestep == 0.002
    # Realistic sizes: links 3-5 cm, palm ~8 cm, the object 100 g.
    assert np.isclose(m.body_mass[hand.object_body_id], 0.1)
    for f in ("f1", "f2", "f3"):
        prox = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"{f}_middle")
        assert prox < 0 or 0.025 <= np.linalg.norm(m.body_pos[prox]) <= 0.055
    # Contacts only with the object: no finger-finger, finger-palm or finger-table pairs.
    model_data = mujoco.MjData(m)
    mujoco.mj_forward(m, model_data)
    for i in range(m.ngeom):
        for j in range(i + 1, m.ngeom):
            can = (m.geom_contype[i] & m.geom_conaffinity[j]) or (
                m.geom_contype[j] & m.geom_conaffinity[i]
            )
            if can:
                bodies = {m.geom_bodyid[i], m.geom_bodyid[j]}
                assert hand.object_body_id in bodies, (i, j)


def test_variants_load(hand):
    tendon = mjx_hand.Hand.load(tendon=True)
    assert tendon.num_joints == 9 and "f1_dist" not in tendon.joint_names
    assert len(tendon.coupled) == 3
    q = np.linspace(0.1, 0.9, 9)
    qpos = np.asarray(tendon.full_qpos(q))
    for target, source, gain in tendon.coupled:
        assert qpos[target] == pytest.approx(gain * qpos[source])
    for shape, size in (("box", 0.025), ("cylinder", (0.03, 0.03))):
        variant = mjx_hand.Hand.load(object_shape=shape, object_size=size, object_mass=0.2)
        geom = variant.mj_model.body_geomadr[variant.object_body_id]
        assert variant.mj_model.geom_type[geom] == int(
            getattr(mujoco.mjtGeom, f"mjGEOM_{shape.upper()}")
        )


def test_an_edited_object_still_rests_on_the_table(hand):
    """object_size / object_shape keep the object's lowest point where it was (MuJoCo's
    geometry of the unedited model is the reference), and a second of C MuJoCo physics
    with the hand still leaves it there: a larger sphere used to start inside the table
    and jump, a smaller one to fall."""
    m0 = hand.mj_model
    d0 = mujoco.MjData(m0)
    d0.qpos[:] = hand.qpos0
    mujoco.mj_forward(m0, d0)
    geom0 = m0.body_geomadr[hand.object_body_id]
    bottom = d0.geom_xpos[geom0][2] - m0.geom_size[geom0][0]  # the nominal sphere's bottom
    for shape, size, half_height in (
        ("sphere", 0.045, 0.045), ("sphere", 0.02, 0.02), ("box", 0.025, 0.025),
        ("cylinder", (0.03, 0.02), 0.02),
    ):  # fmt: skip
        variant = mjx_hand.Hand.load(object_shape=shape, object_size=size)
        m = variant.mj_model
        d = mujoco.MjData(m)
        d.qpos[:] = variant.qpos0
        d.ctrl[variant.actuator_ids] = variant.qpos0[variant.qpos_ids]
        mujoco.mj_forward(m, d)
        start = d.xpos[variant.object_body_id][2]
        assert start - half_height == pytest.approx(bottom, abs=1e-9), (shape, size)
        mujoco.mj_step(m, d, nstep=int(round(1.0 / m.opt.timestep)))
        assert abs(d.xpos[variant.object_body_id][2] - start) < 1e-3, (shape, size)
    with pytest.raises(ValueError, match=r"object_shape 'box' replaces the object's sphere: give"):
        mjx_hand.Hand.load(object_shape="box")


_SHAPES = {
    "sphere": 'type="sphere" size="0.03"',
    "capsule": 'type="capsule" size="0.02 0.03"',
    "cylinder": 'type="cylinder" size="0.025 0.035"',
    "ellipsoid": 'type="ellipsoid" size="0.03 0.02 0.015"',
    "box": 'type="box" size="0.03 0.02 0.025"',
    "mesh": 'type="mesh" mesh="wedge"',
}


@pytest.mark.parametrize("shape", sorted(_SHAPES))
def test_lowest_offset_is_how_far_a_turned_geom_reaches_down(shape):
    """What keeps a resized object resting (object variants, ``object_size``), at random
    orientations of the body and of the geom in it, against MuJoCo's own signed distance
    from the geom to a floor plane. The bounding box it used reached up to 73% too far
    down for a turned sphere, and too far for any turned curved geom."""
    rng = np.random.default_rng(sorted(_SHAPES).index(shape))
    for _ in range(4):
        body, geom = (q / np.linalg.norm(q) for q in rng.normal(size=(2, 4)))
        pos = rng.uniform(-0.02, 0.02, 3)
        xml = f"""<mujoco><asset><mesh name="wedge" vertex="0 0 0 0.04 0 0 0 0.03 0 0 0 0.02 0.03 0.03 0.01"/></asset>
          <worldbody><geom name="floor" type="plane" size="1 1 0.1"/>
          <body pos="0.1 0 0.5" quat="{" ".join(map(str, body))}"><freejoint/>
          <geom {_SHAPES[shape]} pos="{" ".join(map(str, pos))}" quat="{" ".join(map(str, geom))}"/>
          </body></worldbody></mujoco>"""  # fmt: skip
        m = mujoco.MjModel.from_xml_string(xml)
        d = mujoco.MjData(m)
        mujoco.mj_forward(m, d)
        floor_to_geom = mujoco.mj_geomDistance(m, d, 0, 1, 10.0, None)
        assert lowest_offset(m, 1) == pytest.approx(d.xpos[1][2] - floor_to_geom, abs=1e-12)
        # At another configuration: the offset follows the body's orientation.
        qpos = m.qpos0.copy()
        qpos[3:7] = np.roll(body, 1)
        d.qpos[:] = qpos
        mujoco.mj_forward(m, d)
        floor_to_geom = mujoco.mj_geomDistance(m, d, 0, 1, 10.0, None)
        assert lowest_offset(m, 1, qpos) == pytest.approx(d.xpos[1][2] - floor_to_geom, abs=1e-12)


def test_success_without_a_lift_needs_the_fingertips_on_the_object(hand):
    """No lift: a hand that never closes does not 'hold' the untouched object (its success
    was 1, since the object did not drift); the default closing does."""
    task = mjx_hand.default_task(hand)
    never = mjx_hand.Objective.create(
        hand, task, backend="mujoco", points=np.repeat(task.points[:1], 3, axis=0)
    )
    closes = mjx_hand.Objective.create(hand, task, backend="mujoco")
    np.testing.assert_array_equal(never(task.durations[None], task.accels[None]).success, [0.0])
    np.testing.assert_array_equal(closes(task.durations[None], task.accels[None]).success, [1.0])


def test_closing_plan_grasps_and_holds(hand, grasp):
    planned, out = grasp
    assert not out.diverged[0]
    time = np.asarray(out.time)
    closed = np.argmin(np.abs(time - 0.9))  # after the close, before the lift
    force = np.asarray(out.contact_force[0])
    assert np.all(force[closed] > 0.5), force[closed]  # every fingertip presses on the object
    relative = np.asarray(out.object_pos[0] - out.palm_pos[0])
    lifted = np.asarray(out.palm_pos[0, -1, 2] - out.palm_pos[0, closed, 2])
    assert lifted == pytest.approx(LIFT, abs=5e-3)
    # Held: the object rose with the palm and stayed within 5 mm of its place in the hand.
    assert np.linalg.norm(relative[-1] - relative[closed]) < 5e-3
    assert np.all(force[-1] > 0.5)
    # Tracking in free motion (before the fingers meet the object) within 0.01 rad;
    # in contact the targets lie 0.05 rad past the object, which blocks the fingers.
    assert np.max(np.asarray(out.tracking_error[0, time < 0.45])) < 0.01


def test_rollout_matches_cpu_mujoco(hand, grasp):
    planned, out = grasp
    m = hand.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = np.asarray(hand.full_qpos(np.asarray(planned.points[0, 0])))
    d.ctrl[hand.actuator_ids] = np.asarray(planned.points[0, 0])
    mujoco.mj_forward(m, d)
    mocap0 = d.mocap_pos.copy()
    ticks = int(round(HORIZON / CTRL_DT))
    reference = lspb_jax.realtime_stream(jax.tree.map(lambda x: x[0], planned), CTRL_DT, ticks)
    substeps = int(round(CTRL_DT / m.opt.timestep))
    q, objects = [], []
    for k in range(ticks):
        d.ctrl[hand.actuator_ids] = np.asarray(reference.q[k])
        x = min(max((k * CTRL_DT - LIFT_START) / LIFT_TIME, 0.0), 1.0)  # the documented rise:
        lift = LIFT * (2 * x * x if x < 0.5 else 1 - 2 * (1 - x) ** 2)  # two parabolas
        d.mocap_pos[:] = mocap0
        d.mocap_pos[hand.palm_mocap_id, 2] += lift
        for _ in range(substeps):
            mujoco.mj_step(m, d)
        if (k + 1) % STRIDE == 0:
            q.append(d.qpos[hand.qpos_ids].copy())
            objects.append(d.qpos[hand.object_qpos_address : hand.object_qpos_address + 3].copy())
    # float32 MJX vs float64 C MuJoCo through contact, grasp and lift.
    np.testing.assert_allclose(out.q[0], np.array(q), atol=1e-3)  # [rad]
    np.testing.assert_allclose(out.object_pos[0], np.array(objects), atol=2e-4)  # [m]


def test_ik_reaches_targets_on_the_object(hand):
    """Two target sets, 100 iterations, in the world's and the object's frame: both solves
    run one compiled MJX program (the object frame's targets, committed to the device by
    to_world, once made jit compile it again: 23 s)."""
    rng = np.random.default_rng(1)
    lower, upper = hand.joint_ranges[:, 0], hand.joint_ranges[:, 1]
    q_true = rng.uniform(lower * 0.5, upper * 0.5 + 0.2 * (upper > 1), (2, 12)).clip(lower, upper)
    m, d = hand.mj_model, mujoco.MjData(hand.mj_model)

    def tips(q):
        d.qpos[:] = np.asarray(hand.full_qpos(q))
        mujoco.mj_kinematics(m, d)
        return d.site_xpos[hand.fingertip_site_ids].copy()

    targets = np.stack([tips(q) for q in q_true])
    result = mjx_hand.solve_ik(hand, targets, iterations=100)
    assert np.all(np.asarray(result.residual) < 1e-3), result.residual
    np.testing.assert_allclose(
        np.stack([tips(q) for q in np.asarray(result.q)]), targets, atol=1e-3
    )
    # In the object's frame: the same targets, expressed relative to the object.
    d.qpos[:] = hand.qpos0
    mujoco.mj_kinematics(m, d)
    position = d.xpos[hand.object_body_id]
    rotation = d.xmat[hand.object_body_id].reshape(3, 3)
    local = np.einsum("ji,bfj->bfi", rotation, targets - position)
    again = mjx_hand.solve_ik(hand, local, frame="object", iterations=100)
    assert np.all(np.asarray(again.residual) < 1e-3)
    assert mjx_hand.ik._solver(hand, 100)._cache_size() == 1
    # C MuJoCo's iterations (what default_task uses): the same targets reached, and the same
    # angles as MJX's float32 solve, from the same start.
    for frame, goal in (("world", targets), ("object", local)):
        c = mjx_hand.solve_ik(hand, goal, frame=frame, iterations=100, backend="mujoco")
        assert c.q.dtype == np.float64 and c.residual.shape == (2, 3)
        assert np.all(c.residual < 1e-3), c.residual
        np.testing.assert_allclose(np.stack([tips(q) for q in c.q]), targets, atol=1e-3)
        np.testing.assert_allclose(c.q, np.asarray(result.q), atol=2e-3)
    with pytest.raises(ValueError, match="backend = 'cuda' must be 'mjx' or 'mujoco'"):
        mjx_hand.solve_ik(hand, targets, backend="cuda")


def test_mujoco_ik_follows_coupled_joints():
    """The C MuJoCo solve on the tendon-coupled hand: its Jacobian includes the joints that
    follow the actuated ones, so it converges to rounding in 40 iterations (measured: without
    them, 2.3e-4 m is left)."""
    tendon = mjx_hand.Hand.load(tendon=True)
    m, d = tendon.mj_model, mujoco.MjData(tendon.mj_model)
    lower, upper = tendon.joint_ranges[:, 0], tendon.joint_ranges[:, 1]
    rng = np.random.default_rng(2)
    q_true = rng.uniform(lower + 0.2 * (upper - lower), upper - 0.2 * (upper - lower), (4, 9))
    targets = []
    for q in q_true:
        d.qpos[:] = np.asarray(tendon.full_qpos(q))  # coupled joints set by the hand's rule
        mujoco.mj_kinematics(m, d)
        targets.append(d.site_xpos[tendon.fingertip_site_ids].copy())
    result = mjx_hand.solve_ik(tendon, np.stack(targets), iterations=40, backend="mujoco")
    assert np.all(result.residual < 1e-9), result.residual
    assert np.all((result.q >= lower) & (result.q <= upper))


def test_default_task_puts_fingertips_on_the_object(hand):
    task = mjx_hand.default_task(hand)
    assert task.points.shape == (3, 12) and task.durations.shape == (2,)
    assert np.all(lspb_jax.plan(task.points, task.durations, task.accels).feasible)
    # Targets on the sphere's equator, 2 mm inside its surface (the press depth).
    centre = hand.qpos0[hand.object_qpos_address : hand.object_qpos_address + 3]
    np.testing.assert_allclose(
        np.linalg.norm(task.targets - centre, axis=1), 0.03 - 0.002, atol=1e-6
    )
    # Reached within 2 mm (the outer fingers' abduction limit stops them short).
    assert np.all(task.residual < 2e-3), task.residual


# ---------------------------------------------------------------- the "mujoco" backend


@pytest.fixture(scope="module")
def grasp_on_cpu(hand, grasp):
    planned, _ = grasp
    return mjx_hand.cpu_rollout(hand, planned, **ROLLOUT)


def outcomes(out):
    """(contact, held) per element: a fingertip presses (> 0.1 N) once closed, before the
    lift; the object rose with the palm (by more than half the lift)."""
    time = np.asarray(out.time)
    closed = np.argmin(np.abs(time - LIFT_START))
    contact = np.any(np.asarray(out.contact_force)[:, closed] > 0.1, axis=-1)
    z = np.asarray(out.object_pos)[..., 2]
    held = z[:, -1] - z[:, closed] > 0.5 * LIFT
    return contact, held


def closed_targets(hand):
    """(F, 3) fingertip positions of the nominal closed pose (C MuJoCo kinematics)."""
    m, d = hand.mj_model, mujoco.MjData(hand.mj_model)
    d.qpos[:] = np.asarray(hand.full_qpos(CLOSED))
    mujoco.mj_kinematics(m, d)
    return d.site_xpos[hand.fingertip_site_ids].astype(np.float32)


def test_cpu_backend_agrees_with_mjx_on_64_closings(hand, grasp, grasp_on_cpu):
    """C MuJoCo threads against MJX on the same 64 plans: the same outcome for every
    setting, the joints before contact within 1e-5 rad (1e-3 after), the grasp cost
    within 1e-3 relative. Measured on a 2-core CPU (jax 0.10.2, MuJoCo/MJX 4.1.0):
    6.4e-8 rad before contact, 1.4e-4 rad after; cost median 1e-6, max 1.5e-4; object
    position 2.5e-5 m; fingertip forces 0.07 N (of about 7 N)."""
    planned, mjx_out = grasp
    cpu = grasp_on_cpu
    assert not np.any(mjx_out.diverged) and not np.any(cpu.diverged)
    np.testing.assert_allclose(cpu.time, mjx_out.time, rtol=1e-6)
    np.testing.assert_array_equal(cpu.q_ref, np.asarray(mjx_out.q_ref, np.float64))
    contact_mjx, held_mjx = outcomes(mjx_out)
    contact_cpu, held_cpu = outcomes(cpu)
    # The settings span both outcomes, and the backends agree on every one.
    assert 0 < contact_mjx.sum() < 64 and 0 < held_mjx.sum() < 64, (contact_mjx, held_mjx)
    np.testing.assert_array_equal(contact_cpu, contact_mjx)
    np.testing.assert_array_equal(held_cpu, held_mjx)
    # Before the first fingertip touches (in either), the joints agree to 1e-3 rad.
    touching = (np.asarray(mjx_out.contact_force).max(-1) > 0) | (cpu.contact_force.max(-1) > 0)
    first = np.where(touching.any(-1), touching.argmax(-1), touching.shape[1])
    before = np.arange(touching.shape[1])[None] < first[:, None]
    assert before.sum() > 64 * 3
    error = np.abs(cpu.q - np.asarray(mjx_out.q)).max(-1)
    assert error[before].max() < 1e-5 and error.max() < 1e-3, (error[before].max(), error.max())
    np.testing.assert_allclose(cpu.object_pos, mjx_out.object_pos, atol=2e-4)  # [m]
    np.testing.assert_allclose(cpu.contact_force, mjx_out.contact_force, atol=0.15)  # [N]
    targets = np.broadcast_to(closed_targets(hand), (64, hand.num_fingertips, 3))
    cost_mjx = np.asarray(mjx_hand.grasp_cost(planned, mjx_out, targets).total)
    cpu32 = cpu._replace(**{f: np.asarray(getattr(cpu, f), np.float32) for f in cpu._fields[:-1]})
    cost_cpu = np.asarray(mjx_hand.grasp_cost(planned, cpu32, targets).total)
    np.testing.assert_allclose(cost_cpu, cost_mjx, rtol=1e-3)


@pytest.mark.parametrize("tendon", [False, True], ids=["default", "tendon-coupled"])
def test_ik_jacobian_matches_central_differences(hand, tendon):
    """The MJX IK's Jacobian (from the joints' axes and anchors, coupled joints through their
    gains) against float64 central differences of C MuJoCo's kinematics at random angles."""
    hand = mjx_hand.Hand.load(tendon=True) if tendon else hand
    m, d = hand.mj_model, mujoco.MjData(hand.mj_model)
    lower, upper = hand.joint_ranges[:, 0], hand.joint_ranges[:, 1]
    q = np.random.default_rng(4).uniform(lower, upper)
    with jax.numpy_rank_promotion("allow"):
        tips, jac = jax.jit(mjx_hand.ik.fingertip_jacobian(hand))(
            hand.model, jnp.asarray(q, jnp.float32), jnp.asarray(hand.qpos0)
        )

    def positions(x):
        with x64_enabled():  # float32 angles would round the 1e-6 steps by several %
            d.qpos[:] = np.asarray(hand.full_qpos(jnp.asarray(x, jnp.float64)))
        mujoco.mj_kinematics(m, d)
        return d.site_xpos[hand.fingertip_site_ids].reshape(-1).copy()

    h = 1e-6
    columns = [
        (positions(q + h * np.eye(len(q))[j]) - positions(q - h * np.eye(len(q))[j])) / (2 * h)
        for j in range(len(q))
    ]
    np.testing.assert_allclose(np.asarray(tips), positions(q), atol=1e-6)
    np.testing.assert_allclose(np.asarray(jac), np.stack(columns, axis=-1), atol=2e-5)


def test_each_elements_lift_starts_when_its_own_plan_ends(hand):
    """Without lift_start, a batch's lift starts at each plan's own end (it started at the
    longest plan's end for every element, so a slower neighbour delayed a plan's lift)."""
    task = mjx_hand.default_task(hand)
    slow = 2.0 * task.durations
    plans = lspb_jax.plan(
        np.stack([task.points] * 2), np.stack([task.durations, slow]), task.accels
    )
    options = dict(ctrl_dt=CTRL_DT, stride=STRIDE, lift_height=0.06, lift_duration=0.3)
    both = mjx_hand.cpu_rollout(hand, plans, **options)
    alone = mjx_hand.cpu_rollout(hand, jax.tree.map(lambda x: x[:1], plans), **options)
    frames = alone.time.shape[0]
    np.testing.assert_allclose(both.palm_pos[0, :frames], alone.palm_pos[0], atol=1e-12)
    rise = both.palm_pos[:, :, 2] - both.palm_pos[:, :1, 2]
    ends = np.asarray(plans.duration)
    for b in range(2):
        before = both.time <= ends[b] + 1e-9
        np.testing.assert_allclose(rise[b, before], 0.0, atol=1e-12)  # still until its end
        assert np.all(rise[b, both.time > ends[b] + 0.3 + 1e-9] > 0.06 - 1e-9)  # then up
