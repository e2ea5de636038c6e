"""The pick-and-lift task: randomized objects, the planned lift, the smooth cost terms, the search.

References: MuJoCo's own compiler on hand-edited MJCF for the object variants,
the float64 NumPy LSPB (tests/reference.py) for the planned lift, NumPy
signed distances, and float64 central differences for the new cost terms.
"""

import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import lspb_jax
import mjx_hand
from mjx_hand import cost as cost_module
from mjx_hand import search
from mjx_hand.objects import batched_model, object_geom, object_models, sample_objects
from mjx_hand.rollout import Rollout
from mjx_hand.tune import perturbation_noise
from tests import reference, strategies
from tests.conftest import x64_enabled

SPHERE = int(mujoco.mjtGeom.mjGEOM_SPHERE)
BOX = int(mujoco.mjtGeom.mjGEOM_BOX)
CYLINDER = int(mujoco.mjtGeom.mjGEOM_CYLINDER)


@pytest.fixture(scope="module")
def hand():
    return mjx_hand.Hand.load()


# ---------------------------------------------------------------- objects


@settings(max_examples=20, deadline=None)
@given(count=st.integers(1, 64), seed=st.integers(0, 2**31 - 1))
def test_objects_are_seeded_in_range_and_held_out_apart(count, seed):
    a, b = sample_objects(count, seed), sample_objects(count, seed)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    held = mjx_hand.held_out_objects(count, seed)
    assert not np.any(np.isin(held.radius_scale, a.radius_scale))
    other = sample_objects(count, seed + 1)
    assert not np.array_equal(other.radius_scale, a.radius_scale)
    for objects in (a, held):
        assert np.all((objects.radius_scale >= 0.8) & (objects.radius_scale <= 1.2))
        assert np.all((objects.mass_scale >= 0.5) & (objects.mass_scale <= 2.0))
        assert np.all((objects.friction >= 0.4) & (objects.friction <= 1.0))
        assert np.all(np.abs(objects.offset) <= 0.01) and objects.offset.shape == (count, 2)


def test_objects_spread_over_their_ranges():
    objects = sample_objects(4000, 3)
    # Mass is log-uniform: its log's mean is the middle of the log range.
    assert np.mean(np.log(objects.mass_scale)) == pytest.approx(0.0, abs=0.03)
    assert np.mean(objects.radius_scale) == pytest.approx(1.0, abs=0.01)
    assert np.mean(objects.friction) == pytest.approx(0.7, abs=0.01)
    assert np.quantile(objects.offset, 0.05) < -0.008 and np.quantile(objects.offset, 0.95) > 0.008


def test_sample_objects_rejects_bad_ranges():
    with pytest.raises(ValueError, match=r"count = 0"):
        sample_objects(0)
    with pytest.raises(ValueError, match=r"friction = \(0.9, 0.4\)"):
        sample_objects(3, friction=(0.9, 0.4))


def test_object_models_match_hand_edited_mjcf(hand):
    """Each variant's compiled model against MuJoCo compiling the MJCF edited by hand."""
    objects = sample_objects(3, 5)
    models = object_models(hand, objects)
    with open(mjx_hand.DEFAULT_MODEL) as f:
        xml = f.read()
    body = '<body name="object" pos="0 0 0.03">'
    geom = '<geom name="object_geom" type="sphere" size="0.03" mass="0.1"'
    assert body in xml and geom in xml
    g = object_geom(hand)
    for i, m in enumerate(models):
        r = float(0.03 * objects.radius_scale[i])
        x, y = (float(v) for v in objects.offset[i])
        edited = xml.replace(body, f'<body name="object" pos="{x!r} {y!r} {r!r}">').replace(
            geom,
            f'<geom name="object_geom" type="sphere" size="{r!r}" mass="{float(0.1 * objects.mass_scale[i])!r}" '
            f'friction="{float(objects.friction[i])!r} 0.005 0.0001" priority="1"',
        )
        expected = mujoco.MjModel.from_xml_string(edited)
        for name in ("geom_size", "geom_friction", "geom_priority", "body_mass", "body_inertia",
                     "qpos0", "body_invweight0", "dof_invweight0", "geom_rbound"):  # fmt: skip
            np.testing.assert_allclose(getattr(m, name), getattr(expected, name), rtol=1e-9,
                                       atol=1e-12, err_msg=name)  # fmt: skip
        # It rests on the table: its lowest point at z = 0.
        d = mujoco.MjData(m)
        mujoco.mj_forward(m, d)
        assert d.geom_xpos[g][2] - m.geom_size[g][0] == pytest.approx(0.0, abs=1e-12)


def test_nominal_variant_is_the_hand_itself(hand):
    """Scale 1, mass 1, the model's own friction, no offset: the compiled physics are the hand's."""
    m = object_models(hand, mjx_hand.nominal_objects(friction=1.0))[0]
    for name in ("geom_size", "geom_friction", "body_mass", "body_inertia", "qpos0", "body_pos"):
        np.testing.assert_allclose(getattr(m, name), getattr(hand.mj_model, name), rtol=1e-12,
                                   atol=1e-15, err_msg=name)  # fmt: skip


def test_batched_model_stacks_only_what_differs(hand):
    """Stacked leaves hold each variant's own MJX model; shared leaves are every variant's."""
    from mjx_hand.model import mjx

    objects = sample_objects(3, 1)
    variants = batched_model(hand, objects)
    leaves = jax.tree.leaves(variants.model)
    with jax.numpy_rank_promotion("allow"):
        each = [jax.tree.leaves(mjx.put_model(m)) for m in object_models(hand, objects)]
    assert variants.batched  # sizes, masses, friction, qpos0 differ
    for i, leaf in enumerate(leaves):
        for m in range(3):
            expected = np.asarray(each[m][i])
            got = np.asarray(leaf)[m] if i in variants.batched else np.asarray(leaf)
            np.testing.assert_array_equal(got, expected, err_msg=f"leaf {i}, variant {m}")
    np.testing.assert_allclose(variants.qpos0[:, hand.object_qpos_address + 2],
                               0.03 * objects.radius_scale, rtol=1e-12)  # fmt: skip


# ---------------------------------------------------------------- planned lift (C MuJoCo)


def test_planned_lift_moves_the_palm_as_planned_and_objects_by_variant(hand):
    """The palm follows the plan's last coordinate (float64 NumPy LSPB), and element b
    starts on variant b % M (its own object position)."""
    task = mjx_hand.pick_task(hand, durations=(0.1, 0.1, 0.15), lift_height=0.03)
    objects = sample_objects(2, 4)
    B = 4
    planned = lspb_jax.plan(
        np.repeat(task.points[None], B, 0), np.repeat(task.durations[None], B, 0),
        np.repeat(task.accels[None], B, 0),
    )  # fmt: skip
    out = mjx_hand.cpu_rollout(
        hand, planned, horizon=0.4, stride=2, planned_lift=True, objects=objects
    )
    ref, ref_points = reference.plan(task.points, task.durations, task.accels)
    ticks = (np.arange(len(out.time)) + 1) * 2 - 1  # each frame's last tick; its start time:
    q = reference.evaluate(ref, ref_points, ticks * 0.01)[0]  # (K, J + 1)
    rise = out.palm_pos[..., 2] - hand.mj_model.body_pos[hand.palm_body_id][2]
    for b in range(B):
        np.testing.assert_allclose(rise[b], q[:, -1], atol=1e-6)
        np.testing.assert_allclose(out.q_ref[b], q[:, :-1], atol=1e-5)
    m0 = object_models(hand, objects)[0]
    address = hand.object_qpos_address
    first = out.object_pos[:, 0]
    np.testing.assert_allclose(first[0], first[2], atol=1e-9)  # same variant, same start
    assert np.linalg.norm(first[0, :2] - first[1, :2]) > 1e-3  # the other variant is elsewhere
    assert np.linalg.norm(first[0, :2] - m0.qpos0[address : address + 2]) < 2e-3
    with pytest.raises(ValueError, match=r"3 variants, which does not divide the batch's 4"):
        mjx_hand.cpu_rollout(
            hand, planned, horizon=0.4, planned_lift=True, objects=sample_objects(3)
        )
    with pytest.raises(ValueError, match=r"drives 13 joints .*: expected 12"):
        mjx_hand.cpu_rollout(hand, planned, horizon=0.4)  # without planned_lift


def test_tune_points_keeps_the_grasp_and_the_planned_rise(hand):
    """On the pick task only the approach point's joints are movable: not the start, the
    grasp (where the lift starts) or the lifted pose, and never the palm's rise [m]."""
    task = mjx_hand.pick_task(hand, durations=(0.1, 0.1, 0.15), lift_height=0.03)
    objective = mjx_hand.Objective.create(
        hand, task, planned_lift=True, backend="mujoco", hold=0.05
    )
    movable = objective.movable_points()
    J = hand.num_joints
    assert movable.shape == (4, J + 1)
    np.testing.assert_array_equal(np.flatnonzero(movable.any(axis=1)), [1])
    assert movable[1, :J].all() and not movable[:, J].any()
    plain = mjx_hand.Objective.create(hand, mjx_hand.default_task(hand), backend="mujoco")
    np.testing.assert_array_equal(np.flatnonzero(plain.movable_points().any(axis=1)), [1])


def test_objective_over_objects_is_the_mean_over_single_objects(hand):
    task = mjx_hand.pick_task(hand, durations=(0.1, 0.1, 0.15), lift_height=0.03)
    objects = sample_objects(3, 2)
    objective = mjx_hand.Objective.create(
        hand, task, planned_lift=True, objects=objects, smooth=True, weights={"reach": 1e4},
        backend="mujoco", hold=0.05,
    )  # fmt: skip
    durations = np.stack([task.durations, task.durations * 1.2])
    accels = np.stack([task.accels, task.accels * 1.5])
    both = objective(durations, accels)
    single = [objective.with_objects(objects.take([m]))(durations, accels) for m in range(3)]
    np.testing.assert_allclose(
        both.cost.total, np.mean([s.cost.total for s in single], 0), rtol=1e-5
    )
    for name in mjx_hand.TERMS:
        np.testing.assert_allclose(
            both.cost.terms[name], np.mean([s.cost.terms[name] for s in single], 0), rtol=1e-5,
            atol=1e-12, err_msg=name,
        )  # fmt: skip
    np.testing.assert_allclose(both.success, np.mean([s.success for s in single], 0))
    assert set(np.round(np.asarray(both.success) * 3, 6)) <= {0.0, 1.0, 2.0, 3.0}
    assert (
        objective.fingerprint()["objects"]
        != objective.with_objects(objects.take([0])).fingerprint()["objects"]
    )


# ---------------------------------------------------------------- each object's own grasp


def _resting_centre(hand, objects, m):
    """The object geom's centre where variant ``m`` starts, from the nominal model alone: a
    sphere resting on the floor, its radius scaled about its lowest point, moved by its offset."""
    model, d = hand.mj_model, mujoco.MjData(hand.mj_model)
    d.qpos[:] = hand.qpos0
    mujoco.mj_forward(model, d)
    geom = object_geom(hand)
    centre = d.geom_xpos[geom].copy()
    radius = float(model.geom_size[geom, 0])
    assert model.geom_type[geom] == SPHERE and centre[2] == pytest.approx(radius)
    scale = float(objects.radius_scale[m])
    return centre + [*objects.offset[m], (scale - 1.0) * radius], scale * radius


@pytest.mark.parametrize("centre", [True, False])
@pytest.mark.parametrize("measured", ["exactly", "with noise"])
def test_object_grasps_target_each_object_where_it_rests(hand, centre, measured):
    """Each variant's targets lie ``press`` inside its surface as measured (exactly, or by
    ``perceive`` with noise), level with its centre (at offset 0 when the palm is centred
    over where it was measured, else where it was measured to lie), and MuJoCo's forward
    kinematics of each grasp pose puts the fingertips at its targets within the IK's
    residual. The objects are met as they are: their own size, mass and friction, at their
    offset less the measured one when centred. The plan is the pick task's shape: the same
    start, the grasp lifted."""
    objects = sample_objects(3, 11)
    press, lift = 0.008, 0.04
    perceived = None
    if measured == "with noise":
        perceived = mjx_hand.perceive(objects, size_error=0.05, place_error=0.004, seed=3)
        assert np.all(np.abs(perceived.radius_scale / objects.radius_scale - 1) > 1e-3)
    grasps = mjx_hand.object_grasps(
        hand, objects, perceived=perceived, centre=centre, press=press, lift_height=lift
    )
    J, F = hand.num_joints, hand.num_fingertips
    assert grasps.points.shape == (3, 4, J + 1) and grasps.targets.shape == (3, F, 3)
    seen = objects if perceived is None else perceived
    planned = seen._replace(offset=np.zeros((3, 2))) if centre else seen
    met = objects._replace(offset=objects.offset - seen.offset) if centre else objects
    np.testing.assert_array_equal(grasps.objects.offset, met.offset)
    for field in ("radius_scale", "mass_scale", "friction"):
        np.testing.assert_array_equal(getattr(grasps.objects, field), getattr(objects, field))
    nominal = mjx_hand.pick_task(hand, press=press, lift_height=lift)
    m_model, d = hand.mj_model, mujoco.MjData(hand.mj_model)
    for m in range(3):
        middle, radius = _resting_centre(hand, planned, m)
        targets = grasps.targets[m]
        np.testing.assert_allclose(
            np.linalg.norm(targets - middle, axis=1), radius - press, atol=1e-6
        )
        np.testing.assert_allclose(targets[:, 2], middle[2], atol=1e-6)
        d.qpos[:] = hand.qpos0
        d.qpos[hand.qpos_ids] = grasps.points[m, 2, :J]
        hand.follow_couplings(d.qpos)
        d.mocap_pos[:], d.mocap_quat[:] = hand.mocap_pos0, hand.mocap_quat0
        mujoco.mj_kinematics(m_model, d)
        reached = np.linalg.norm(d.site_xpos[hand.fingertip_site_ids] - targets, axis=1)
        np.testing.assert_allclose(reached, grasps.residual[m, 1], atol=2e-6)
        # Measured near the edge of the placement range (9 mm off), it is reached less closely.
        assert reached.max() < (0.005 if perceived is None else 0.008)
        np.testing.assert_array_equal(grasps.points[m, 0], nominal.points[0])
        np.testing.assert_array_equal(grasps.points[m, 3, :J], grasps.points[m, 2, :J])
        np.testing.assert_allclose(grasps.points[m, :, J], [0, 0, 0, lift])
    # A larger object's grasp differs from the nominal one (a check that it was solved again).
    big = int(np.argmax(seen.radius_scale))
    assert np.abs(grasps.points[big, 2] - nominal.points[2]).max() > 1e-2


def test_object_grasps_centre_needs_a_world_of_planes(hand):
    """Centring the palm is computed as offset 0, the same physics only where the world is
    the same under a horizontal shift: a table box refuses it, by name; centre=False does not."""
    objects = sample_objects(1, 0)
    decorated = hand.spec.copy()  # a geom that collides with nothing does not matter
    decorated.worldbody.add_geom(
        name="label", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.05, 0.05, 0.01],
        pos=[0.3, 0.0, 0.01], contype=0, conaffinity=0,
    )  # fmt: skip
    mjx_hand.object_grasps(mjx_hand.Hand.load(decorated), objects)
    for body in ("world", "mocap"):
        spec = hand.spec.copy()
        parent = spec.worldbody if body == "world" else spec.worldbody.add_body(
            name="wall_mount", mocap=True, pos=[0.3, 0.0, 0.01])  # fmt: skip
        parent.add_geom(
            name="side_table", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.05, 0.05, 0.01],
            pos=[0.3, 0.0, 0.01] if body == "world" else [0.0, 0.0, 0.0], contype=1,
            conaffinity=1,
        )  # fmt: skip
        boxed = mjx_hand.Hand.load(spec)
        match = r"geom 'side_table' \(mjGEOM_BOX\) is fixed to the world"
        with pytest.raises(ValueError, match=match):
            mjx_hand.object_grasps(boxed, objects)
        grasps = mjx_hand.object_grasps(boxed, objects, centre=False)
        np.testing.assert_array_equal(grasps.objects.offset, objects.offset)


def test_perceive_measures_size_and_place_with_the_errors_asked_for():
    """``perceive``: seeded and reproducible; sizes off by a log-normal factor and offsets by
    a normal error of the standard deviations asked for (20000 variants: within 3%); mass and
    friction untouched; no error gives the objects back; bad input is refused by name; and
    ``object_grasps`` refuses a measurement of another number of objects."""
    objects = sample_objects(20000, 4)
    seen = mjx_hand.perceive(objects, size_error=0.05, place_error=0.003, seed=9)
    again = mjx_hand.perceive(objects, size_error=0.05, place_error=0.003, seed=9)
    for a, b in zip(seen, again, strict=True):
        np.testing.assert_array_equal(a, b)
    assert not np.array_equal(
        mjx_hand.perceive(objects, seed=10).radius_scale, mjx_hand.perceive(objects).radius_scale
    )
    size = np.log(seen.radius_scale / objects.radius_scale)
    place = seen.offset - objects.offset
    assert abs(np.mean(size)) < 0.002 and np.std(size) == pytest.approx(0.05, rel=0.03)
    assert np.abs(np.mean(place, axis=0)).max() < 1e-4
    np.testing.assert_allclose(np.std(place, axis=0), 0.003, rtol=0.03)
    np.testing.assert_array_equal(seen.mass_scale, objects.mass_scale)
    np.testing.assert_array_equal(seen.friction, objects.friction)
    exact = mjx_hand.perceive(objects, size_error=0.0, place_error=0.0)
    for a, b in zip(exact, objects, strict=True):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="size_error"):
        mjx_hand.perceive(objects, size_error=-0.1)
    with pytest.raises(ValueError, match="place_error"):
        mjx_hand.perceive(objects, place_error=float("nan"))
    with pytest.raises(ValueError, match="perceived has 2 variants and objects 3"):
        mjx_hand.object_grasps(
            mjx_hand.Hand.load(), sample_objects(3, 0), perceived=sample_objects(2, 0)
        )


@settings(max_examples=25, deadline=None)
@given(inputs=strategies.plan_inputs(max_points=5, max_joints=4, batch_shapes=[(), (3,)]),
       seed=st.integers(0, 2**32 - 1))  # fmt: skip
def test_grasp_accels_keep_the_margin_and_feasibility(inputs, seed):
    """Accelerations at or above the sufficient bounds (the float64 NumPy reference's
    feasible_accels) stay feasible on other via points (the reference planner says), each
    keeping its margin over its bound; a blend whose bound is 0 keeps its acceleration."""
    from mjx_hand.objective import grasp_accels

    points, durations, accels = inputs
    rng = np.random.default_rng(seed)
    moved = points + rng.normal(0.0, 0.3, points.shape) * (rng.random(points.shape) < 0.7)
    moved[..., 1:, :] = np.where(rng.random(moved[..., 1:, :].shape) < 0.1, moved[..., :-1, :],
                                 moved[..., 1:, :])  # some still joints  # fmt: skip
    kept = grasp_accels(points, moved, durations, accels, np)
    planned, _ = reference.plan(moved, durations, kept)
    assert all(joint["feasible"] for joint in planned.reshape(-1))
    n = points.shape[-2]

    def margins(p, a):
        if n == 2:
            bound = lspb_jax.accel_bounds_numpy(p, durations)
            return a - bound, bound
        ends = np.concatenate([a[..., :1, :], a[..., -1:, :]], axis=-2)
        own = lspb_jax.accel_bounds_numpy(p, durations)
        at_ends = lspb_jax.accel_bounds_numpy(p, durations, ends)
        bound = np.concatenate([own[..., :1, :], at_ends[..., 1:-1, :], own[..., -1:, :]], -2)
        return a - bound, bound

    (before, _), (after, bound_m) = margins(points, accels), margins(moved, kept)
    moving = bound_m > 0
    np.testing.assert_allclose(after[moving], before[moving], rtol=1e-9, atol=1e-9)
    np.testing.assert_array_equal(kept[~moving], accels[~moving])


@pytest.fixture(scope="module")
def grasped(hand):
    """A short pick task on 2 objects, each with its own grasp (C MuJoCo)."""
    task = mjx_hand.pick_task(hand, durations=(0.1, 0.1, 0.15), lift_height=0.03)
    grasps = mjx_hand.object_grasps(hand, sample_objects(2, 5), lift_height=0.03)
    options = dict(planned_lift=True, smooth=True, weights={"reach": 1e4}, backend="mujoco",
                   hold=0.05)  # fmt: skip
    return task, grasps, options, mjx_hand.Objective.create(hand, task, grasps=grasps, **options)


def test_objective_with_grasps_is_each_object_on_its_own_grasp(hand, grasped):
    """A setting's cost over objects with their own grasps is the mean of single-object
    objectives built from each grasp's points and targets, at the accelerations the margin
    rule gives (grasp_accels, tested above). Grasps equal to the task's are bit for bit the
    objective without grasps."""
    from mjx_hand.objective import grasp_accels

    task, grasps, options, objective = grasped
    durations = np.stack([task.durations, task.durations * 1.3]).astype(np.float32)
    accels = np.stack([task.accels, task.accels * 1.5]).astype(np.float32)
    both = objective(durations, accels)
    assert np.all(both.feasible)
    single = []
    for m in range(2):
        points = np.broadcast_to(grasps.points[m], accels.shape)
        nominal = np.broadcast_to(task.points, accels.shape)
        own = grasp_accels(nominal, points, durations, accels, np)
        alone = mjx_hand.Objective.create(
            hand, task, points=grasps.points[m], targets=grasps.targets[m],
            objects=grasps.objects.take([m]), **options,
        )  # fmt: skip
        single.append(alone(durations, own))
    np.testing.assert_allclose(both.cost.total, np.mean([s.cost.total for s in single], 0),
                               rtol=1e-5)  # fmt: skip
    np.testing.assert_allclose(both.success, np.mean([s.success for s in single], 0))
    same = mjx_hand.Grasps(
        grasps.objects, np.stack([task.points] * 2), np.stack([task.targets] * 2),
        grasps.residual,
    )  # fmt: skip
    plain = mjx_hand.Objective.create(hand, task, objects=grasps.objects, **options)
    with_same = objective.with_grasps(same)(durations, accels)
    np.testing.assert_array_equal(with_same.cost.total, plain(durations, accels).cost.total)
    assert objective.fingerprint()["grasps"] != objective.with_grasps(same).fingerprint()["grasps"]


def test_lifted_counts_objects_that_came_up_with_the_palm(hand):
    """Known answers on C MuJoCo, the pick task at its default timing: the nominal sphere at
    friction 0.7 is lifted and held; at friction 0.02 it stays on the floor (no grip
    lifts it), neither; the mean over the two is half. Without a lift there is nothing to
    count (None)."""
    task = mjx_hand.pick_task(hand)
    objects = mjx_hand.Objects(
        np.ones(2), np.ones(2), np.array([0.7, 0.02]), np.zeros((2, 2))
    )  # fmt: skip
    objective = mjx_hand.Objective.create(
        hand, task, planned_lift=True, smooth=True, backend="mujoco",
        grasps=mjx_hand.object_grasps(hand, objects),
        max_duration=1.5 * float(np.sum(task.durations)),
    )  # fmt: skip
    both = objective(task.durations[None], task.accels[None])
    assert both.lifted.tolist() == [0.5] and both.success.tolist() == [0.5]
    for m, expected in ((0, 1.0), (1, 0.0)):
        one = objective.with_grasps(mjx_hand.object_grasps(hand, objects.take([m])))
        out = one(task.durations[None], task.accels[None])
        assert out.lifted.tolist() == [expected] and out.success.tolist() == [expected]
    grasp = mjx_hand.default_task(hand)
    flat = mjx_hand.Objective.create(hand, grasp, backend="mujoco")
    assert flat(grasp.durations[None], grasp.accels[None]).lifted is None


def test_objective_grasps_plan_alike_in_jax_and_numpy(grasped):
    """The MJX path's plans (jax.numpy, under jit) are the C MuJoCo path's (NumPy)."""
    task, _, _, objective = grasped
    durations = np.stack([task.durations, task.durations * 0.8]).astype(np.float32)
    accels = np.stack([task.accels, task.accels * 3.0]).astype(np.float32)
    points = np.broadcast_to(task.points, accels.shape).astype(np.float32)
    host, feasible = objective._plan(durations, accels, points, np)
    device, device_feasible = jax.jit(objective._plan)(durations, accels, points)
    assert host.points.shape[0] == 4  # 2 settings x 2 objects
    for a, b in zip(host, device, strict=True):
        np.testing.assert_allclose(np.asarray(b, np.float64), a, rtol=2e-5, atol=1e-6)
    np.testing.assert_array_equal(device_feasible, feasible)


def test_grasp_plans_roll_out_alike_on_mjx_and_c_mujoco(hand, grasped):
    """Each object's own plan (the objective's) rolled out on MJX and on C MuJoCo, each
    object on its own variant: the joints agree before the first contact, to 1e-4 rad."""
    task, _, _, objective = grasped
    accels = task.accels[None].astype(np.float32)
    points = np.broadcast_to(objective.points, accels.shape).astype(np.float32)
    plans, _ = objective._plan(task.durations[None].astype(np.float32), accels, points, np)
    options = objective._rollout_options()
    c = mjx_hand.cpu_rollout(hand, plans, objects=objective.objects, **options)
    m = mjx_hand.rollout(
        hand, jax.tree.map(jnp.asarray, plans), objects=objective.objects, **options
    )
    touch = np.asarray(c.contact_force).max(-1) > 0  # (M, K)
    first = np.where(touch.any(-1), touch.argmax(-1), touch.shape[-1])
    assert np.all(first >= 2)  # some frames before contact to compare
    for variant in range(2):
        before = slice(0, int(first[variant]))
        np.testing.assert_allclose(
            np.asarray(m.q)[variant, before], c.q[variant, before], atol=1e-4
        )
    # The two objects' plans differ (their own grasps), and each rollout follows its own.
    assert np.abs(c.q_ref[0] - c.q_ref[1]).max() > 1e-3


def test_mjx_evaluation_broadcasts_the_batch_as_c_mujoco_does(hand, grasped):
    """Settings whose batch shapes broadcast together (one duration vector for three
    acceleration sets) evaluate on MJX as on C MuJoCo: traced (jax.eval_shape, no compile),
    with each object's own grasp and with plain objects."""
    task, grasps, options, objective = grasped
    accels = np.stack([task.accels] * 3)
    for each in (
        objective,
        mjx_hand.Objective.create(hand, task, objects=grasps.objects, **options),
    ):
        out = jax.eval_shape(each.with_backend("mjx").evaluate, task.durations, accels, task.points)
        assert out.cost.total.shape == out.success.shape == (3,)
        np.testing.assert_allclose(
            each(task.durations, accels).cost.total,
            each(np.stack([task.durations] * 3), accels).cost.total,
        )


def test_objective_grasps_errors(hand, grasped):
    """Grasps for other objects, wrong shapes and with_objects on a grasping objective are
    refused with what to do."""
    task, grasps, options, objective = grasped
    with pytest.raises(ValueError, match=r"with_grasps\(mjx_hand.object_grasps\(hand, objects\)\)"):
        objective.with_objects(sample_objects(2, 6))
    with pytest.raises(ValueError, match="must be the objective's objects"):
        mjx_hand.Objective.create(
            hand, task, grasps=grasps, objects=sample_objects(2, 6), **options
        )
    short = grasps._replace(points=grasps.points[:, :3])
    with pytest.raises(
        ValueError, match=r"grasps.points has shape \(2, 3, 13\); expected \(2, 4, 13\)"
    ):
        objective.with_grasps(short)
    bad = grasps._replace(targets=np.where(np.arange(3) == 1, np.nan, grasps.targets))
    with pytest.raises(ValueError, match=r"grasps.targets\[0, 0, 1\] = nan"):
        objective.with_grasps(bad)


# ---------------------------------------------------------------- smooth cost terms


def _numpy_sdf(p, size, shape):
    if shape == SPHERE:
        return np.linalg.norm(p, axis=-1) - size[..., 0]
    if shape == BOX:
        q = np.abs(p) - size
    else:
        q = np.stack(
            [np.linalg.norm(p[..., :2], axis=-1) - size[..., 0], np.abs(p[..., 2]) - size[..., 1]],
            -1,
        )
    inside = np.all(q <= 0, -1)
    return np.where(inside, q.max(-1), np.linalg.norm(np.maximum(q, 0), axis=-1))


@pytest.mark.parametrize("shape", [SPHERE, BOX, CYLINDER])
def test_signed_distance_matches_numpy(shape):
    rng = np.random.default_rng(shape)
    p = rng.uniform(-0.06, 0.06, (500, 3))
    size = rng.uniform(0.01, 0.04, (500, 3))
    with x64_enabled():
        got = np.asarray(cost_module.signed_distance(jnp.asarray(p), jnp.asarray(size), shape))
    np.testing.assert_allclose(got, _numpy_sdf(p, size, shape), atol=1e-9)


def _synthetic(rng, B=3, K=40, F=3, J=2):
    """A smooth synthetic rollout (frames every 0.02 s) and its plan."""
    t = (np.arange(K) + 1) * 0.02
    wave = np.sin(np.outer(rng.uniform(1, 3, 7), t))  # smooth in time

    def field(*shape):  # noqa: E306
        return 0.01 * np.einsum("wk,bw...->bk...", wave, rng.standard_normal((B, 7, *shape)))

    tips = 0.04 * rng.standard_normal((1, 1, F, 3)) + field(F, 3)
    quat = np.concatenate([np.ones((B, K, 1)), field(3)], -1)
    quat /= np.linalg.norm(quat, axis=-1, keepdims=True)
    out = Rollout(
        time=t, q=field(J), qd=field(J), q_ref=field(J), fingertips=tips, object_pos=field(3),
        object_quat=quat, palm_pos=field(3), contact_force=2 + 50 * field(F),
        tracking_error=np.abs(field()), effort=np.abs(field()), diverged=np.zeros(B, bool),
    )  # fmt: skip
    return out


def test_reach_measures_from_the_geom_not_the_body():
    """A cylinder lying on its side, offset in its body: fingertips placed on its surface by
    MuJoCo's own geom pose (geom_xpos, geom_xmat) have the gap of a fingertip on the
    surface (the gap was measured in the body's frame: 16 mm RMS off)."""
    spec = mujoco.MjSpec()
    body = spec.worldbody.add_body(name="thing", pos=[0.01, -0.02, 0.05], quat=[0.9, 0.1, 0.3, 0.2])
    body.add_freejoint()
    body.add_geom(
        type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[0.02, 0.03, 0], pos=[0.004, 0.0, 0.006],
        quat=[np.cos(np.pi / 4), np.sin(np.pi / 4), 0.0, 0.0],
    )  # fmt: skip
    m = spec.compile()
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    angles = np.array([0.3, 2.2, 4.0])
    on_surface = np.stack([0.02 * np.cos(angles), 0.02 * np.sin(angles), [0.01, -0.02, 0.0]], -1)
    tips = d.geom_xpos[0] + on_surface @ d.geom_xmat[0].reshape(3, 3).T  # (3, 3) world
    K = 5
    frames = lambda x: np.broadcast_to(x, (1, K, *np.shape(x))).copy()  # noqa: E731
    out = Rollout(
        time=(np.arange(K) + 1) * 0.1, q=np.zeros((1, K, 1)), qd=np.zeros((1, K, 1)),
        q_ref=np.zeros((1, K, 1)), fingertips=frames(tips), object_pos=frames(d.xpos[1]),
        object_quat=frames(d.xquat[1]), palm_pos=np.zeros((1, K, 3)),
        contact_force=np.zeros((1, K, 3)), tracking_error=np.zeros((1, K)),
        effort=np.zeros((1, K)), diverged=np.zeros(1, bool),
    )  # fmt: skip
    planned = lspb_jax.plan(np.array([[[0.0], [0.1]]]), np.array([[0.3]]), 10.0)
    options = dict(
        weights=dict(mjx_hand.DEFAULT_WEIGHTS, reach=1.0), smooth=True, object_shape=CYLINDER,
        object_size=m.geom_size[0],
    )  # fmt: skip
    with x64_enabled():
        placed = cost_module.grasp_cost(
            planned, out, tips[None], object_geom_pos=m.geom_pos[0],
            object_geom_quat=m.geom_quat[0], **options,
        ).terms["reach"]  # fmt: skip
        centred = out._replace(  # the same fingertips on a cylinder at the world's origin
            fingertips=frames(on_surface),
            object_pos=np.zeros((1, K, 3)),
            object_quat=frames(np.array([1.0, 0.0, 0.0, 0.0])),
        )
        surface = cost_module.grasp_cost(planned, centred, tips[None], **options).terms["reach"]
        body_frame = cost_module.grasp_cost(planned, out, tips[None], **options).terms["reach"]
    np.testing.assert_allclose(placed, surface, rtol=1e-9)
    assert float(body_frame[0]) > 10 * float(surface[0])  # the body's frame is not the geom's


@pytest.mark.parametrize("shape", [SPHERE, BOX])
def test_smooth_terms_gradients_match_float64_central_differences(shape):
    """d total / d (arrival time, fingertips, object position) against central differences."""
    rng = np.random.default_rng(7)
    with x64_enabled():
        out = jax.tree.map(jnp.asarray, _synthetic(rng))
        B = out.q.shape[0]
        points = jnp.asarray(rng.uniform(-1, 1, (B, 3, 2)))
        durations = jnp.asarray(rng.uniform(0.2, 0.3, (B, 2)))
        planned = lspb_jax.plan(points, durations, 4 * lspb_jax.accel_bounds(points, durations) + 1)
        targets = jnp.asarray(rng.uniform(-0.03, 0.03, (B, 3, 3)))
        size = jnp.asarray(rng.uniform(0.01, 0.03, (B, 3)))
        weights = dict(mjx_hand.DEFAULT_WEIGHTS, reach=1e4)

        def total(arrival, tips, obj):
            result = out._replace(fingertips=tips, object_pos=obj)
            return jnp.sum(cost_module.grasp_cost(
                planned, result, targets, weights=weights, arrival_time=arrival, smooth=True,
                object_shape=shape, object_size=size,
            ).total)  # fmt: skip

        args = (jnp.asarray(rng.uniform(0.2, 0.6, B)), out.fingertips, out.object_pos)
        grads = jax.grad(total, argnums=(0, 1, 2))(*args)
        for which, grad in enumerate(grads):
            grad = np.asarray(grad)
            assert np.all(np.isfinite(grad)) and np.any(grad != 0), which
            direction = rng.standard_normal(grad.shape)
            direction /= np.linalg.norm(direction)
            h = 1e-6
            shifted = [list(args), list(args)]
            shifted[0][which] = args[which] + h * direction
            shifted[1][which] = args[which] - h * direction
            fd = (float(total(*shifted[0])) - float(total(*shifted[1]))) / (2 * h)
            assert np.sum(grad * direction) == pytest.approx(fd, rel=1e-5, abs=1e-9), which


def test_reach_and_hold_have_a_gradient_where_the_old_terms_have_none():
    """Far from the object, the contact term's gradient w.r.t. the fingertips is zero and the
    reach term's is not; below the hold tolerance the dead-zone hold has none, the smooth one has."""
    rng = np.random.default_rng(3)
    with x64_enabled():
        out = jax.tree.map(jnp.asarray, _synthetic(rng, B=1))
        out = out._replace(contact_force=jnp.zeros_like(out.contact_force))
        points = jnp.zeros((1, 3, 2)) + jnp.asarray([[[0.0], [0.5], [1.0]]])
        durations = jnp.full((1, 2), 0.3)
        planned = lspb_jax.plan(points, durations, 4 * lspb_jax.accel_bounds(points, durations) + 1)
        directions = rng.standard_normal((3, 3))
        directions /= np.linalg.norm(directions, axis=-1, keepdims=True)
        # 1 cm off the surface of an object 2 cm in radius, touching nothing (zero force).
        near = out.object_pos[:, :, None, :] + 0.03 * jnp.asarray(directions)[None, None]
        far = out.fingertips + 0.2  # 20 cm away
        targets = jnp.zeros((1, 3, 3))

        def term(name, tips, palm, smooth, **options):
            result = out._replace(fingertips=tips, palm_pos=palm)
            return cost_module.grasp_cost(
                planned, result, targets, smooth=smooth, object_shape=SPHERE,
                object_size=jnp.full((1, 3), 0.02), **options,
            ).terms[name][0]  # fmt: skip

        for tips in (near, far):
            g_contact = jax.grad(lambda x: term("contact", x, out.palm_pos, True))(tips)
            assert np.all(np.asarray(g_contact) == 0)
        g_reach = jax.grad(lambda x: term("reach", x, out.palm_pos, True))(near)
        assert np.linalg.norm(np.asarray(g_reach)) > 1e-3
        # From 20 cm the bounded reach barely pulls (a knocked-away object); unbounded it does.
        g_far = jax.grad(lambda x: term("reach", x, out.palm_pos, True))(far)
        g_unbounded = jax.grad(
            lambda x: term("reach", x, out.palm_pos, True, gap_scale=float("inf"))
        )(far)
        assert (
            np.linalg.norm(np.asarray(g_far))
            < 1e-4
            < 1e-3
            < np.linalg.norm(np.asarray(g_unbounded))
        )
        # The palm follows the object to within 1 mm: inside the 5 mm dead zone.
        palm = out.object_pos + 0.001 * jnp.sin(jnp.arange(out.object_pos.shape[1]))[None, :, None]
        g_dead = jax.grad(lambda p: term("hold", out.fingertips, p, False))(palm)
        g_smooth = jax.grad(lambda p: term("hold", out.fingertips, p, True))(palm)
        assert np.all(np.asarray(g_dead) == 0)
        assert np.linalg.norm(np.asarray(g_smooth)) > 0


def test_smooth_hold_is_bounded_at_its_scale_and_the_old_hold_unchanged():
    """Known answers of the bounded hold ``s^2 x / (s^2 + x)`` of the squared drift ``x``:
    about ``x`` for small drift, ``s^2 / 2`` at ``d = s``, below ``s^2`` and increasing beyond,
    with a gradient at every drift; unbounded with ``inf``; the dead-zone hold as before."""
    rng = np.random.default_rng(5)
    with x64_enabled():
        out = jax.tree.map(jnp.asarray, _synthetic(rng, B=1))
        planned = lspb_jax.plan(
            jnp.zeros((1, 2, 2)), jnp.full((1, 1), 0.3), jnp.full((1, 2, 2), 10.0)
        )
        still = jnp.broadcast_to(out.object_pos[:, :1], out.object_pos.shape)
        out = out._replace(object_pos=still, palm_pos=jnp.zeros_like(still))
        direction = np.array([0.6, 0.0, -0.8])
        arrival = out.time[0][None]  # with a 1 us window: exactly frame 0

        def hold(d, smooth=True, **options):
            moved = still.at[:, -1].add(d * jnp.asarray(direction))
            return cost_module.grasp_cost(
                planned, out._replace(object_pos=moved), jnp.zeros((1, 3, 3)),
                arrival_time=arrival, window=1e-6, smooth=smooth, **options,
            ).terms["hold"][0]  # fmt: skip

        s = cost_module.SMOOTH_HOLD_SCALE
        assert float(hold(1e-4)) == pytest.approx(1e-8, rel=1e-4)
        assert float(hold(s)) == pytest.approx(s**2 / 2, rel=1e-9)
        assert float(hold(0.03, hold_scale=0.01)) == pytest.approx(1e-4 * 9 / 10, rel=1e-9)
        drifts = np.sort(rng.uniform(0.0, 2.0, 50))
        values = np.array([float(hold(d)) for d in drifts])
        assert np.all(np.diff(values) > 0) and np.all(values < s**2)
        assert values[-1] > 0.999 * s**2  # a metre away: the bound, wherever it lands
        for d in (0.003, 0.05, 0.5):  # no dead zone, no flat tail
            g = float(jax.grad(hold)(d))
            fd = (float(hold(d + 1e-7)) - float(hold(d - 1e-7))) / 2e-7
            assert g > 0 and g == pytest.approx(fd, rel=1e-6), d
        assert float(hold(0.5, hold_scale=float("inf"))) == pytest.approx(0.25, rel=1e-9)
        # Without smooth: the dead zone, unbounded by default, bounded when asked.
        assert float(hold(0.004, smooth=False)) == 0.0
        assert float(hold(0.5, smooth=False)) == pytest.approx(0.495**2, rel=1e-9)
        assert float(hold(0.015, smooth=False, hold_scale=0.01)) == pytest.approx(
            1e-4 * 1e-4 / 2e-4, rel=1e-9
        )
        for bad in (0.0, -0.01):
            with pytest.raises(ValueError, match=rf"hold_scale = {bad} must be > 0.0 \[m\]"):
                hold(0.01, hold_scale=bad)


def test_smooth_disturbance_and_reach_are_bounded_at_their_scales():
    """Known answers of the bounded ``disturbance`` (per frame) and ``reach`` (per fingertip):
    ``s^2 x / (s^2 + x)`` of the squared displacement or gap ``x``; unbounded with ``inf`` and
    without ``smooth``; a gradient at every distance; bad scales named in the error."""
    rng = np.random.default_rng(11)
    with x64_enabled():
        out = jax.tree.map(jnp.asarray, _synthetic(rng, B=1))
        K, F = out.fingertips.shape[1:3]
        planned = lspb_jax.plan(
            jnp.zeros((1, 2, 2)), jnp.full((1, 1), 0.3), jnp.full((1, 2, 2), 10.0)
        )
        still = jnp.zeros_like(out.object_pos)
        quat = jnp.broadcast_to(out.object_quat[:, :1], out.object_quat.shape)
        out = out._replace(object_pos=still, object_quat=quat, palm_pos=still)
        late = out.time[-1][None] + 1.0  # every frame is in the approach window
        directions = rng.standard_normal((F, 3))
        directions /= np.linalg.norm(directions, axis=-1, keepdims=True)
        radius = 0.02

        def terms(result, smooth=True, **options):
            return cost_module.grasp_cost(
                planned, result, jnp.zeros((1, F, 3)), arrival_time=late, window=1e-3,
                smooth=smooth, object_shape=SPHERE, object_size=jnp.full((1, 3), radius),
                reach_scale=1e-9, **options,
            ).terms  # fmt: skip

        def disturbance(d, **options):  # pushed by d from the second frame on
            moved = still.at[:, 1:].add(d * jnp.asarray(directions[0]))
            return terms(out._replace(object_pos=moved), **options)["disturbance"][0]

        def reach(g, **options):  # every fingertip g off the sphere's surface
            tips = jnp.broadcast_to((radius + g) * jnp.asarray(directions), out.fingertips.shape)
            return terms(out._replace(fingertips=tips), **options)["reach"][0]

        s = cost_module.SMOOTH_DISTURBANCE_SCALE
        pushed = (K - 1) / K  # frame 0 is the start pose
        assert float(disturbance(s)) == pytest.approx(pushed * s**2 / 2, rel=1e-9)
        assert float(disturbance(0.03, disturbance_scale=0.01)) == pytest.approx(
            pushed * 1e-4 * 9 / 10, rel=1e-9
        )
        assert float(disturbance(1.0)) == pytest.approx(pushed * s**2 / (1 + s**2), rel=1e-9)
        for unbounded in ({"disturbance_scale": float("inf")}, {"smooth": False}):
            assert float(disturbance(0.5, **unbounded)) == pytest.approx(pushed * 0.25, rel=1e-9)
        s = cost_module.SMOOTH_GAP_SCALE
        assert float(reach(s)) == pytest.approx(s**2 / 2, rel=1e-9)
        assert float(reach(0.03, gap_scale=0.01)) == pytest.approx(1e-4 * 9 / 10, rel=1e-9)
        assert float(reach(1.0)) == pytest.approx(s**2 / (1 + s**2), rel=1e-9)
        for unbounded in ({"gap_scale": float("inf")}, {"smooth": False}):
            assert float(reach(0.5, **unbounded)) == pytest.approx(0.25, rel=1e-9)
        for term in (disturbance, reach):
            values = np.array([float(term(d)) for d in (0.001, 0.01, 0.1, 1.0, 10.0)])
            assert np.all(np.diff(values) > 0) and np.all(values < s**2), term.__name__
            for d in (0.003, 0.05, 0.5):  # a pull at every distance, fading far away
                g = float(jax.grad(term)(d))
                fd = (float(term(d + 1e-7)) - float(term(d - 1e-7))) / 2e-7
                assert g > 0 and g == pytest.approx(fd, rel=1e-6), (term.__name__, d)
        # A diverged element: about two drops with smooth, 1e3 without, or as given.
        diverged = out._replace(diverged=jnp.ones(1, bool))
        for options, penalty in (
            ({}, 20.0),
            ({"smooth": False}, 1e3),
            ({"diverged_penalty": 7.0}, 7.0),
        ):
            total = cost_module.grasp_cost(
                planned, diverged, jnp.zeros((1, F, 3)), **{"smooth": True, **options}
            ).total
            np.testing.assert_array_equal(total, [penalty])
        for name in ("disturbance_scale", "gap_scale"):
            for bad in (0.0, -0.01, float("nan")):
                with pytest.raises(
                    ValueError, match=rf"{name} = {bad} must be (> 0.0|finite) \[m\]"
                ):
                    reach(0.01, **{name: bad})


# ---------------------------------------------------------------- the search space and methods


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), kind=st.sampled_from(["full", "2d", "3d"]))
def test_space_decodes_every_point_of_the_box_to_a_feasible_plan(hand, seed, kind):
    task = mjx_hand.pick_task(hand)
    space = search.Space(task.points, task.durations, kind)
    rng = np.random.default_rng(seed)
    u = rng.uniform(size=(16, space.dims))
    u[0], u[1] = 0.0, 1.0  # the box's corners
    durations, accels = space.decode(u)
    planned = lspb_jax.plan(np.broadcast_to(task.points, accels.shape), durations, accels)
    assert bool(jnp.all(planned.feasible))
    low, high = space.duration_range
    assert np.all(np.asarray(durations) >= task.durations * low * (1 - 1e-6))
    assert np.all(np.asarray(durations) <= task.durations * high * (1 + 1e-6))


def test_2d_and_3d_spaces_are_the_full_space_with_tied_coordinates(hand):
    """2d: one time scale, one blend factor; 3d: the same with the last segment's (the
    lift's) time scale apart."""
    task = mjx_hand.pick_task(hand)
    two, three, full = (search.Space(task.points, task.durations, k) for k in ("2d", "3d", "full"))
    assert (two.dims, three.dims) == (2, 3)
    for space, u, times in (
        (two, [0.3, 0.8], [0.3] * 3),
        (three, [0.3, 0.8, 0.9], [0.3, 0.3, 0.9]),
    ):
        tied = np.concatenate([times, np.full(full.dims - 3, 0.8)])[None]
        for a, b in zip(space.decode(np.array([u])), full.decode(tied), strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-6)
    np.testing.assert_allclose(
        three.decode(three.encode_start()[None])[0][0], task.durations, rtol=1e-6
    )
    with pytest.raises(ValueError, match="kind '3d' times the last segment .* n >= 3"):
        search.Space(task.points[:2], task.durations[:1], "3d").check()


def _quadratic(u):
    return np.sum(np.square(np.asarray(u) - 0.3), axis=-1)


def test_sampling_methods_are_seeded_and_cem_beats_random_on_a_bowl():
    space = search.Space(
        np.zeros((3, 2)) + np.array([[0.0], [1.0], [2.0]]), np.array([0.5, 0.5]), "full"
    )
    a = search.random_search(_quadratic, space, 5, 256, seed=1)
    b = search.random_search(_quadratic, space, 5, 256, seed=1)
    np.testing.assert_array_equal(a.best, b.best)
    np.testing.assert_allclose(_quadratic(a.best_u), a.best[:, -1])  # each seed's best point
    cem = search.cross_entropy(_quadratic, space, 5, 256, population=16, seed=1)
    assert np.median(cem.best[:, -1]) < 0.5 * np.median(a.best[:, -1])
    np.testing.assert_allclose(_quadratic(cem.best_u), cem.best[:, -1])


def test_gradient_descent_converges_each_start_on_its_own():
    """Adam on logit(u) of a bowl whose minimum is inside the box, per start; one start's huge
    gradient (a steep bowl) does not slow the others (per-element clipping)."""
    space = search.Space(
        np.zeros((3, 1)) + np.array([[0.0], [1.0], [2.0]]), np.array([0.5, 0.5]), "full"
    )
    scale = jnp.asarray([1.0, 1.0, 1e6])

    def loss(durations, accels):
        del accels
        return scale * jnp.sum(jnp.square(durations - 0.4), axis=-1)

    starts = np.array(
        [[0.9, 0.9, 0.5, 0.5, 0.5], [0.1, 0.2, 0.5, 0.5, 0.5], [0.9, 0.9, 0.5, 0.5, 0.5]]
    )
    result = search.gradient_descent(loss, space, starts, 100, learning_rate=0.2)
    start_values = np.asarray(loss(*space.decode(starts)))
    assert np.all(result.best[:, -1] < 1e-3 * start_values)
    # Elements 0 and 2 start alike; clipping each on its own lets both converge alike.
    durations = np.asarray(space.decode(result.best_u)[0])
    np.testing.assert_allclose(durations, 0.4, atol=1e-2)
    assert result.extra["zeroed"].sum() == 0


def test_perturbations_smooth_a_ripple_that_traps_the_plain_gradient():
    """A bowl under a ripple whose slope is steeper than the bowl's everywhere: plain Adam
    stops in a trough near its start; with antithetic perturbations wider than the ripple
    the averaged gradient is the bowl's, and each start reaches the global trough.
    What it records is a setting it evaluated (its loss, recomputed, is the recorded best),
    and the perturbations are seeded."""
    space = search.Space(
        np.zeros((3, 1)) + np.array([[0.0], [1.0], [2.0]]), np.array([0.5, 0.5]), "full"
    )
    omega, amplitude = 2 * np.pi / 0.05, 8e-3  # ripple slope 1.0 > the bowl's 0.7 at most

    def loss(durations, accels):
        del accels
        bowl = jnp.sum(jnp.square(durations - 0.4), axis=-1)
        return bowl + amplitude * jnp.sum(jnp.sin(omega * durations), axis=-1)

    starts = np.array([[0.9, 0.9, 0.5, 0.5, 0.5], [0.1, 0.2, 0.5, 0.5, 0.5]])
    plain = search.gradient_descent(loss, space, starts, 200, learning_rate=0.1)
    run = functools.partial(
        search.gradient_descent, loss, space, starts, 200, learning_rate=0.1,
        perturbations=8, sigma=0.6,
    )  # fmt: skip
    smoothed = run(seed=3)
    plain_at = np.asarray(space.decode(plain.best_u)[0])
    smoothed_at = np.asarray(space.decode(smoothed.best_u)[0])
    start_at = np.asarray(space.decode(starts)[0])
    assert np.all(np.abs(plain_at - start_at) < 0.05)  # trapped within a ripple of its start
    # The global minimum is the ripple's trough at 0.3875 (sin(omega d) = -1 nearest 0.4):
    # 2 * 0.0125^2 - 2 * 8e-3 = -0.0157; the next troughs (0.3375, 0.4375) are above -0.0133.
    np.testing.assert_allclose(smoothed_at, 0.3875, atol=8e-3)
    assert np.all(smoothed.best[:, -1] < -0.014)
    recomputed = np.asarray(loss(*space.decode(jnp.asarray(smoothed.best_u, jnp.float32))))
    np.testing.assert_allclose(recomputed, smoothed.best[:, -1], rtol=1e-5, atol=1e-7)
    # Step 0 records the lowest of its 8 evaluated settings: rebuilt from the same noise.
    z0 = np.log(starts) - np.log1p(-starts)
    noise = perturbation_noise({"z": z0}, ["z"], 8, 3, 0)["z"]  # (S, K, D)
    around = 1 / (1 + np.exp(-(z0[:, None] + 0.6 * noise)))
    values = np.asarray(loss(*space.decode(jnp.asarray(around.reshape(-1, 5), jnp.float32))))
    np.testing.assert_allclose(smoothed.best[:, 0], values.reshape(2, 8).min(1), rtol=1e-5)
    np.testing.assert_array_equal(run(seed=3).best, smoothed.best)
    assert not np.array_equal(run(seed=4).best, smoothed.best)
    with pytest.raises(ValueError, match=r"perturbations = 3 must be even"):
        search.gradient_descent(loss, space, starts, 2, perturbations=3)
    with pytest.raises(ValueError, match=r"perturbations need method='adam' \(got 'lbfgs'\)"):
        search.gradient_descent(loss, space, starts, 2, perturbations=2, method="lbfgs")
    with pytest.raises(ValueError, match=r"sigma = 0.0 must be > 0"):
        search.gradient_descent(loss, space, starts, 2, perturbations=2, sigma=0.0)


def test_lbfgs_converges_each_start_on_its_own_state():
    """L-BFGS per element: on an ill-conditioned bowl each start converges, and a start's
    iterates are the same alone as in a batch (its curvature pairs are its own; a shared
    L-BFGS would mix every start's gradients into one direction)."""
    space = search.Space(
        np.zeros((3, 1)) + np.array([[0.0], [1.0], [2.0]]), np.array([0.5, 0.5]), "full"
    )
    weight = jnp.asarray([[1.0, 30.0]])  # the two durations, condition 30

    def loss(durations, accels):
        return jnp.sum(weight * jnp.square(durations - 0.4), -1) + 1e-3 * jnp.sum(
            jnp.square(jnp.log(accels)), (-2, -1)
        )

    starts = np.array(
        [[0.9, 0.8, 0.5, 0.5, 0.5], [0.1, 0.2, 0.3, 0.6, 0.5], [0.7, 0.1, 0.5, 0.2, 0.9]]
    )
    run = functools.partial(search.gradient_descent, loss, space, steps=40, method="lbfgs")
    batch = run(starts)
    start_values = np.asarray(loss(*space.decode(starts)))
    assert np.all(batch.best[:, -1] < 0.2 * start_values)
    np.testing.assert_allclose(np.asarray(space.decode(batch.best_u)[0]), 0.4, atol=5e-2)
    alone = run(starts[:1])
    # The same iterates (float32 rounding differs by batch size and grows once converged).
    np.testing.assert_allclose(alone.best[0, :20], batch.best[0, :20], rtol=1e-5)
    np.testing.assert_allclose(alone.best[0, -1], batch.best[0, -1], rtol=2e-2)
    with pytest.raises(ValueError, match=r"method must be 'adam' or 'lbfgs'; got 'sgd'"):
        search.gradient_descent(loss, space, starts, 2, method="sgd")


def test_softening_anneals_to_the_model_as_it_is_and_scores_without_it():
    """With ``softening`` the gradient comes from ``loss(..., factor)``, the factor follows
    the annealing schedule (known answers) down to exactly 1, and the values recorded are
    ``forward``'s (the unsoftened cost) at each iterate, not the softened loss."""
    space = search.Space(
        np.zeros((3, 1)) + np.array([[0.0], [1.0], [2.0]]), np.array([0.5, 0.5]), "full"
    )

    def loss(durations, accels, factor=1.0):  # the optimum moves with the factor
        del accels
        return jnp.sum(jnp.square(durations - 0.3 * factor), axis=-1)

    nominal_calls = []

    def forward(u):
        nominal_calls.append(np.array(u))
        return np.asarray(loss(*space.decode(jnp.asarray(u, jnp.float32))))

    starts = np.array([[0.9, 0.9, 0.5, 0.5, 0.5], [0.2, 0.7, 0.5, 0.5, 0.5]])
    steps, start = 60, 1.6
    schedule = search.annealed_softening(start)
    result = search.gradient_descent(
        loss, space, starts, steps, learning_rate=0.5, forward=forward, softening=schedule
    )
    factors = result.extra["softening"]
    expected = np.array([start ** max(1 - (k / steps) / 0.75, 0.0) for k in range(steps)])
    np.testing.assert_allclose(factors, expected, rtol=1e-6)  # float32 factors
    assert factors[0] == pytest.approx(start) and np.all(factors[45:] == 1.0)
    # Every recorded value is the unsoftened cost at the iterate that step started from.
    assert len(nominal_calls) == steps
    scored = list(nominal_calls)
    values = np.stack([forward(u) for u in scored], axis=1)
    np.testing.assert_array_equal(result.best, np.minimum.accumulate(values, axis=1))
    # Early on the softened optimum (0.3 * 1.6 = 0.48, nominal cost 0.065) pulls; the last
    # quarter is nominal and ends near its optimum.
    assert np.all(result.best[:, -1] < 2e-3)
    np.testing.assert_allclose(np.asarray(space.decode(result.best_u)[0]), 0.3, atol=2e-2)
    with pytest.raises(ValueError, match=r"softening needs forward"):
        search.gradient_descent(loss, space, starts, 2, softening=schedule)
    with pytest.raises(ValueError, match=r"start must be >= 1 \(1: no softening\); got 0.5"):
        search.annealed_softening(0.5)
    with pytest.raises(ValueError, match=r"fraction must be in \(0, 1\]; got 0"):
        search.annealed_softening(2.0, fraction=0)


def test_bootstrap_median_known_answers():
    constant = np.full((10, 3), 2.0)
    median, low, high = search.bootstrap_median(constant)
    np.testing.assert_array_equal(median, 2.0)
    np.testing.assert_array_equal(low, 2.0)
    np.testing.assert_array_equal(high, 2.0)
    samples = np.random.default_rng(0).normal(size=(200, 1))
    median, low, high = search.bootstrap_median(samples)
    assert low[0] < median[0] < high[0] and high[0] - low[0] < 0.5 and abs(median[0]) < 0.2


def test_perturbed_starts_begin_at_the_start_and_are_seeded():
    space = search.Space(np.zeros((3, 2)) + np.arange(2), np.array([0.4, 0.3]), "full")
    starts = search.perturbed_starts(space, 5, seed=3)
    assert starts.shape == (5, space.dims)
    np.testing.assert_allclose(starts[0], space.encode_start(), atol=1e-9)
    assert np.all((starts > 0) & (starts < 1))
    assert len({tuple(np.round(s, 9)) for s in starts}) == 5  # every start its own
    np.testing.assert_array_equal(starts, search.perturbed_starts(space, 5, seed=3))
    assert not np.allclose(starts[1:], search.perturbed_starts(space, 5, seed=4)[1:])
    # The spread is in logit(u): 0 gives the start five times.
    np.testing.assert_allclose(
        search.perturbed_starts(space, 5, spread=0.0), np.tile(space.encode_start(), (5, 1)),
        atol=1e-9,
    )  # fmt: skip
