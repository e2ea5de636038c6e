"""Frames the IK and the default task work in: keyframe 0's mocap pose, the object's geom.

Rollouts start the palm at keyframe 0's mocap pose (``Hand.mocap_pos0``,
``mocap_quat0``), so the IK (both backends, and its ``to_world`` frames) and
:func:`mjx_hand.default_task` must solve there, not at the mocap bodies'
``body_pos``/``body_quat``; and the task's grasp centres on the object's geom,
not on its body's origin. Reference: C MuJoCo's forward kinematics with the
keyframe's mocap pose set on the data, and the same model with the geom's
offset moved into its body's position.
"""

import os

import mujoco
import numpy as np
import pytest

import mjx_hand
from mjx_hand.ik import fingertip_positions, to_world
from mjx_hand.objects import object_models, start_qpos

# One finger on a mocap palm; keyframe 0 turns the palm 90 deg about z and moves it.
TURNED_PALM = os.path.join(os.path.dirname(__file__), "models", "turned_palm.xml")

# The two-finger gripper (tests/models/two_finger_gripper.xml) around a 6 cm cube; ``palm``
# makes the base a mocap body, ``key`` adds a keyframe, ``cube_pos`` / ``geom_pos`` place the
# cube's body and its geom in the body, ``shape`` replaces the cube. A free body: at qpos0 its centre is held at the
# fingertips' height, 3.5 cm above the floor by default, where the fingers reach its sides.
GRIPPER_FILE = os.path.join(os.path.dirname(__file__), "models", "two_finger_gripper.xml")


def gripper(
    cube_pos="0 0 0.035",
    geom_pos="0 0 0",
    palm="",
    key="",
    shape='type="box" size="0.03 0.03 0.03"',
    **load,
):
    text = open(GRIPPER_FILE).read()
    cube = text[
        text.index('<body name="cube"') : text.index("</body>", text.index('<body name="cube"'))
    ]
    text = text.replace(
        cube,
        f'<body name="cube" pos="{cube_pos}">\n      <freejoint name="cube_free"/>\n'
        f'      <geom name="cube_geom" {shape} pos="{geom_pos}" '
        'mass="0.05" contype="1" conaffinity="3" friction="1 0.01 0.001"/>\n    ',
    )
    text = text.replace(
        '<body name="base" pos="0 0 0.12">', f'<body name="base" pos="0 0 0.12" {palm}>'
    )
    return mjx_hand.Hand.load(text.replace("</mujoco>", f"{key}\n</mujoco>"), **load)


def keyframe_data(hand, q=None):
    """Independent C MuJoCo forward kinematics at qpos0 (``q`` on the actuated joints) with
    the mocap bodies at keyframe 0's pose, read from the model's keyframe itself."""
    m = hand.mj_model
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, 0)
    if q is not None:
        d.qpos[hand.qpos_ids] = q
    mujoco.mj_forward(m, d)
    return d


@pytest.fixture(scope="module")
def turned():
    return mjx_hand.Hand.load(TURNED_PALM)


def test_ik_solves_at_the_keyframes_mocap_pose_on_c_mujoco(turned):
    target = keyframe_data(turned, [0.3]).site_xpos[turned.fingertip_site_ids].copy()
    solved = mjx_hand.solve_ik(turned, target, backend="mujoco", iterations=100)
    reached = keyframe_data(turned, solved.q).site_xpos[turned.fingertip_site_ids]
    assert np.linalg.norm(reached - target, axis=-1).max() < 1e-3
    np.testing.assert_allclose(solved.fingertips, reached, atol=1e-12)
    assert solved.residual.max() < 1e-3
    np.testing.assert_allclose(solved.q, [0.3], atol=1e-3)  # the one reaching angle


def test_palm_frame_targets_use_the_keyframes_mocap_pose_on_c_mujoco(turned):
    d = keyframe_data(turned, [0.3])
    palm = turned.palm_body_id
    target = d.site_xpos[turned.fingertip_site_ids]
    local = (target - d.xpos[palm]) @ d.xmat[palm].reshape(3, 3)  # the target in the palm frame
    solved = mjx_hand.solve_ik(turned, local, frame="palm", backend="mujoco", iterations=100)
    reached = keyframe_data(turned, solved.q).site_xpos[turned.fingertip_site_ids]
    assert np.linalg.norm(reached - target, axis=-1).max() < 1e-3
    # The fingertips it reports are where they are in the world, at the keyframe's pose.
    assert np.linalg.norm(solved.fingertips - target, axis=-1).max() < 1e-3


def test_mjx_ik_and_frames_use_the_keyframes_mocap_pose(turned):
    d = keyframe_data(turned, [0.3])
    target = d.site_xpos[turned.fingertip_site_ids].copy()
    solved = mjx_hand.solve_ik(turned, target.astype(np.float32), iterations=40)
    reached = keyframe_data(turned, np.asarray(solved.q, np.float64)).site_xpos
    assert np.linalg.norm(reached[turned.fingertip_site_ids] - target, axis=-1).max() < 1e-3
    np.testing.assert_allclose(
        fingertip_positions(turned, np.asarray([0.3], np.float32)), target, atol=1e-5
    )
    palm = turned.palm_body_id
    local = np.array([[0.01, 0.02, -0.03]])
    expected = d.xpos[palm] + d.xmat[palm].reshape(3, 3) @ local[0]
    np.testing.assert_allclose(to_world(turned, local, "palm")[0], expected, atol=1e-6)


def test_default_task_grasps_at_the_keyframes_mocap_pose():
    """The palm's keyframe moves it 1 cm sideways and turns it 10 degrees, over the cube: the
    targets follow the fingers' roots there, and the grasp pose reaches them there."""
    key = '<keyframe><key mpos="0.01 0.005 0.12" mquat="0.9961947 0 0 0.0871557"/></keyframe>'
    hand = gripper(cube_pos="0.01 0.005 0.035", palm='mocap="true"', key=key)
    task = mjx_hand.default_task(hand)
    reached = keyframe_data(hand, task.points[2].astype(np.float64)).site_xpos
    assert np.linalg.norm(reached[hand.fingertip_site_ids] - task.targets, axis=-1).max() < 1e-3
    # The targets lie on the horizontal rays from the cube's centre towards the fingers'
    # roots (left, right: the palm's turn shows in their direction), 2 mm inside the
    # face the ray meets (the cube's half-size 3 cm over the ray's larger component).
    start = keyframe_data(hand)
    cube = start.geom_xpos[int(hand.mj_model.body_geomadr[hand.object_body_id])]
    for target, root in zip(task.targets, ("left", "right"), strict=True):
        ray = start.body(root).xpos[:2] - cube[:2]
        towards = target[:2] - cube[:2]
        assert abs(ray[0] * towards[1] - ray[1] * towards[0]) < 1e-12 and ray @ towards > 0
        face = 0.03 / np.max(np.abs(towards / np.linalg.norm(towards)))
        np.testing.assert_allclose(np.linalg.norm(towards), face - 0.002, atol=1e-12)
    assert abs(task.targets[0, 1] - task.targets[1, 1]) > 1e-3  # turned off the x axis


def test_default_task_aims_at_the_geom_not_the_body_origin():
    """The same cube 2.5 cm above its body's origin (geom pos) or at it (body pos)."""
    offset = gripper(cube_pos="0 0 0.01", geom_pos="0 0 0.025")
    moved = gripper(cube_pos="0 0 0.035", geom_pos="0 0 0")
    a, b = mjx_hand.default_task(offset), mjx_hand.default_task(moved)
    np.testing.assert_allclose(a.targets, b.targets, atol=1e-12)
    np.testing.assert_allclose(a.points, b.points, atol=1e-5)
    # On the cube's sides, press = 2 mm inside, at the height of its centre.
    np.testing.assert_allclose(a.targets[:, 2], 0.035, atol=1e-12)
    np.testing.assert_allclose(np.abs(a.targets[:, 0]), 0.03 - 0.002, atol=1e-12)
    # The grasp pose reaches them (C MuJoCo's forward kinematics).
    reached = keyframe_data(offset, a.points[2].astype(np.float64)).site_xpos
    assert np.linalg.norm(reached[offset.fingertip_site_ids] - a.targets, axis=-1).max() < 1e-3


def test_default_task_aims_at_a_sideways_offset_geom():
    offset = gripper(cube_pos="0.01 0 0.015", geom_pos="-0.007 0 0.02")
    moved = gripper(cube_pos="0.003 0 0.035")
    a, b = mjx_hand.default_task(offset), mjx_hand.default_task(moved)
    np.testing.assert_allclose(a.targets, b.targets, atol=1e-12)
    np.testing.assert_allclose(a.points, b.points, atol=1e-5)
    np.testing.assert_allclose(a.targets[:, 0], [0.003 - 0.028, 0.003 + 0.028], atol=1e-12)


def test_default_task_presses_a_box_on_the_face_each_ray_meets():
    """A box object on the default hand (three fingers around it): each target is on its
    finger's ray, ``press`` inside where the ray meets the box, by the box's own geometry
    (the distance to the face along the ray, computed here in the box's frame). Before,
    every ray used the x half-size, 3-4 mm too deep off the x axis."""
    sizes = np.array([0.03, 0.02, 0.025])
    hand = mjx_hand.Hand.load(object_shape="box", object_size=tuple(sizes))
    press = 0.002
    task = mjx_hand.default_task(hand, press=press)
    m, d = hand.mj_model, keyframe_data(hand, hand.qpos0[hand.qpos_ids])
    geom = int(np.flatnonzero(m.geom_bodyid == hand.object_body_id)[0])
    centre, frame = d.geom_xpos[geom], d.geom_xmat[geom].reshape(3, 3)
    oblique = 0
    for target in task.targets:
        ray = target - centre
        assert abs(ray[2]) < 1e-12  # horizontal
        reach = np.linalg.norm(ray)
        local = frame.T @ (ray / reach)
        face = np.min(sizes[np.abs(local) > 1e-12] / np.abs(local[np.abs(local) > 1e-12]))
        np.testing.assert_allclose(reach, face - press, atol=1e-9)
        oblique += abs(face - sizes[0]) > 1e-3
    assert oblique >= 1  # a ray that meets a face other than x's


def test_object_variants_rest_at_the_keyframes_orientation_of_the_object():
    """Keyframe 0 lays the object, a cylinder, on its side, away from the fingers. A
    variant's start (:func:`~mjx_hand.objects.start_qpos`, where both backends start it)
    keeps its lowest point on the floor at that orientation, with its offset, against
    MuJoCo's signed distance from the cylinder to the floor. Before, its height for its
    size came from qpos0's upright cylinder: 3 mm above the floor at x1.2, 3 mm inside it
    at x0.8."""
    c = float(np.sqrt(0.5))
    key = f'<keyframe><key qpos="0 0 0 0 0.15 0 0.02 {c!r} {c!r} 0 0"/></keyframe>'
    hand = gripper(cube_pos="0.15 0 0.035", key=key, shape='type="cylinder" size="0.02 0.035"')
    m0 = hand.mj_model
    floor, cube = (
        mujoco.mj_name2id(m0, mujoco.mjtObj.mjOBJ_GEOM, n) for n in ("floor", "cube_geom")
    )
    variants = mjx_hand.Objects(
        radius_scale=np.array([1.2, 0.8]), mass_scale=np.ones(2), friction=np.ones(2),
        offset=np.array([[0.005, -0.003], [0.0, 0.004]]),
    )  # fmt: skip
    o = hand.object_qpos_address
    for i, model in enumerate(object_models(hand, variants)):
        qpos = start_qpos(hand, model)
        d = mujoco.MjData(model)
        d.qpos[:] = qpos
        mujoco.mj_forward(model, d)
        assert mujoco.mj_geomDistance(model, d, cube, floor, 1.0, None) == pytest.approx(
            0.0, abs=1e-12
        )
        np.testing.assert_allclose(qpos[o : o + 2], [0.15, 0.0] + variants.offset[i], atol=1e-15)
        np.testing.assert_allclose(qpos[o + 3 : o + 7], [c, c, 0.0, 0.0], atol=1e-15)
        d.ctrl[:] = hand.ctrl0
        # 0.2 s: it stays where it was laid down, but for soft contact's 0.2 mm.
        mujoco.mj_step(model, d, nstep=100)
        np.testing.assert_allclose(d.qpos[o : o + 3], qpos[o : o + 3], atol=5e-4)
    # Hand.load's object_size keeps it resting at the keyframe's orientation too (before:
    # 6 mm and 10 mm inside the floor, moved as the upright cylinder's half-height changed).
    for size in ((0.026, 0.035), (0.015, 0.02)):
        resized = gripper(key=key, shape='type="cylinder" size="0.02 0.035"', object_size=size)
        m = resized.mj_model
        d = mujoco.MjData(m)
        d.qpos[:] = resized.qpos0
        mujoco.mj_forward(m, d)
        assert mujoco.mj_geomDistance(m, d, cube, floor, 1.0, None) == pytest.approx(0.0, abs=1e-12)
