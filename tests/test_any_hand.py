"""Hands as their authors ship them: two 4-finger, 16-joint test hands, bare and in a scene.

tests/hands/allegro_style.xml marks its fingertips with bodies (``ff_tip``...,
capsules, no sites) and drives its joints with ``position`` actuators without
kv; tests/hands/leap_style.xml marks them with geoms (``if_tip``...) and uses
``general`` position servos, elliptic cones and ``implicitfast``. Both have
a fixed base and no object, table or mocap body.

MJX compiles slowly on a CPU, so each hand compiles two MJX programs here:
one IK solver (iterations=100, the one :func:`mjx_hand.default_task` uses)
and one batched rollout. Every other check uses C MuJoCo.
"""

import os

import jax
import mujoco
import numpy as np
import pytest

import lspb_jax
import mjx_hand

HANDS = os.path.join(os.path.dirname(__file__), "hands")
ALLEGRO = os.path.join(HANDS, "allegro_style.xml")
LEAP = os.path.join(HANDS, "leap_style.xml")
CTRL_DT, STRIDE = 0.01, 5
IK_ITERATIONS = 100  # what default_task uses: one IK program per hand
AGREEMENT = 1e-3  # MJX (float32) vs C MuJoCo (float64) through contact [rad, m]

pytestmark = pytest.mark.timeout(900)


def body(m, name):
    return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)


def collide(m, a, b):
    """Whether geoms a and b may collide by their collision bits."""
    return bool(m.geom_contype[a] & m.geom_conaffinity[b]) or bool(
        m.geom_contype[b] & m.geom_conaffinity[a]
    )


def forward(hand, qpos=None):
    m = hand.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = hand.qpos0 if qpos is None else qpos
    mujoco.mj_forward(m, d)
    return d


@pytest.fixture(scope="module")
def scenes():
    """The two hands in their default scenes (module-scoped: each compiles its own MJX programs)."""
    return {
        "allegro": mjx_hand.Hand.load(mjx_hand.scene(ALLEGRO)),
        "leap": mjx_hand.Hand.load(mjx_hand.scene(LEAP)),
    }


@pytest.fixture(scope="module")
def tasks(scenes):
    """name -> default_task of that hand's scene, solved when first asked for."""
    cache = {}

    def get(name):
        if name not in cache:
            cache[name] = mjx_hand.default_task(scenes[name])
        return cache[name]

    return get


# --------------------------------------------------------------------- loading, C MuJoCo only


def test_bare_hands_load_as_shipped():
    allegro = mjx_hand.Hand.load(ALLEGRO)
    assert allegro.num_joints == 16 and allegro.joint_names[:4] == ("ffj0", "ffj1", "ffj2", "ffj3")
    assert allegro.fingertip_names == ("ff_tip", "mf_tip", "rf_tip", "th_tip")
    m = allegro.mj_model
    assert [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b) for b in allegro.fingertip_body_ids] == [
        "ff_tip", "mf_tip", "rf_tip", "th_tip",
    ]  # fmt: skip
    # The added site is at the capsule's far end: 8 mm cylinder + 11 mm cap along +z.
    np.testing.assert_allclose(m.site_pos[allegro.fingertip_site_ids[0]], [0, 0, 0.019], atol=1e-12)
    assert allegro.object_body_id is None and allegro.palm_mocap_id is None
    assert allegro.palm_body_id == body(m, "palm")

    leap = mjx_hand.Hand.load(LEAP)
    assert leap.num_joints == 16 and leap.joint_names[:4] == (
        "if_mcp",
        "if_rot",
        "if_pip",
        "if_dip",
    )
    assert leap.fingertip_names == ("if_tip", "mf_tip", "rf_tip", "th_tip")
    m = leap.mj_model
    assert m.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b) for b in leap.fingertip_body_ids] == [
        "if_ds", "mf_ds", "rf_ds", "th_ds",
    ]  # fmt: skip
    # The sphere's far end, away from its body's origin: centre + radius along it.
    centre = np.array([0.0, 0.026, -0.002])
    np.testing.assert_allclose(
        m.site_pos[leap.fingertip_site_ids[0]],
        centre + 0.011 * centre / np.linalg.norm(centre),
        atol=1e-12,
    )
    # The general actuators' gains are read as position servos.
    np.testing.assert_allclose(-m.actuator_biasprm[leap.actuator_ids[:2], 1], [16.0, 8.0])


def test_a_pathlib_path_loads():
    import pathlib

    hand = mjx_hand.Hand.load(pathlib.Path(ALLEGRO))
    assert hand.num_joints == 16  # it was refused: "must be a path ...; got PosixPath"
    from_path, from_text = mjx_hand.scene(pathlib.Path(ALLEGRO)), mjx_hand.scene(ALLEGRO)
    assert from_path.to_xml() == from_text.to_xml()


def test_fingertips_by_name_site_body_or_geom():
    leap = mjx_hand.Hand.load(LEAP, fingertips=("if_ds", "mf_tip", "rf_ds", "th_tip"))
    m = leap.mj_model
    assert leap.fingertip_names == ("if_ds", "mf_tip", "rf_ds", "th_tip")
    # A body fingertip's point: the far end of its collision geoms along its own
    # direction (capsule 0..20 mm, r 8 mm, and the tip sphere), so on the sphere.
    assert m.site_pos[leap.fingertip_site_ids[0]][1] > 0.03
    allegro = mjx_hand.Hand.load(ALLEGRO)
    # Sites win over bodies: the sites the loader added are found by name next time.
    again = mjx_hand.Hand.load(mjx_hand.scene(ALLEGRO), fingertips=("ff_tip", "th_tip"))
    assert again.fingertip_names == ("ff_tip", "th_tip")
    assert again.num_fingertips == 2 and allegro.num_fingertips == 4
    with pytest.raises(ValueError, match=r"a sequence of names, not the string 'ff_tip'"):
        mjx_hand.Hand.load(ALLEGRO, fingertips="ff_tip")
    # Nested tip bodies: the deepest is the fingertip; a sphere centred on its
    # body's origin has its far end away from the parent (+z here).
    pad = '<body name="ff_tip_pad" pos="0 0 0.01"><geom type="sphere" size="0.005"/></body>'
    tip_geom = '<geom class="tip" fromto="0 0 0 0 0 0.008" size="0.011" mass="0.01"/>'
    nested = mjx_hand.Hand.load(open(ALLEGRO).read().replace(tip_geom, tip_geom + pad, 1))
    assert nested.fingertip_names == ("ff_tip_pad", "mf_tip", "rf_tip", "th_tip")
    np.testing.assert_allclose(
        nested.mj_model.site_pos[nested.fingertip_site_ids[0]], [0, 0, 0.005], atol=1e-12
    )


def _object_contacts(hand, m, tips):
    """{other geom: (dim, friction (5,), solref, solimp)} of the object's contacts at
    qpos0 with the object moved onto fingertip geom ``tips[0]``'s centre (C MuJoCo)."""
    d = mujoco.MjData(m)
    d.qpos[:] = hand.qpos0
    mujoco.mj_kinematics(m, d)
    o = hand.object_qpos_address
    d.qpos[o : o + 3] = d.geom_xpos[tips[0]]
    mujoco.mj_forward(m, d)
    g = int(m.body_geomadr[hand.object_body_id])
    out = {}
    for i in range(d.ncon):
        c = d.contact[i]
        if g in (c.geom1, c.geom2):
            other = int(c.geom2 if c.geom1 == g else c.geom1)
            out[other] = (int(c.dim), np.array(c.friction), np.array(c.solref), np.array(c.solimp))
    return out


def test_object_variants_change_only_the_sliding_friction(scenes):
    """The LEAP-style fingertips have condim 4 (the object 3): a variant's object contacts
    keep MuJoCo's own mixing of the nominal model (condim 4 at the fingertips, the same
    torsional and rolling friction, solref and solimp), with the variant's sliding friction.
    The variant's geom priority made them condim 3 (no torsional friction) before."""
    from mjx_hand.objects import Objects, object_models

    hand = scenes["leap"]
    m = hand.mj_model
    tips = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, n) for n in ("if_tip", "mf_tip")]
    assert all(t >= 0 and m.geom_condim[t] == 4 for t in tips)
    variant = Objects(np.ones(1), np.ones(1), np.array([0.55]), np.zeros((1, 2)))
    nominal = _object_contacts(hand, m, tips)
    edited = _object_contacts(hand, object_models(hand, variant)[0], tips)
    assert set(nominal) == set(edited) and tips[0] in nominal and len(nominal) > 1
    for other, (dim, friction, solref, solimp) in nominal.items():
        got = edited[other]
        assert got[0] == dim, mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, other)
        np.testing.assert_array_equal(got[1], [0.55, 0.55, *friction[2:]])
        np.testing.assert_array_equal(got[2], solref)
        np.testing.assert_array_equal(got[3], solimp)
    assert nominal[tips[0]][0] == 4


def test_scene_places_the_palm_over_the_object(scenes):
    for name, palm_normal in (("allegro", [1.0, 0.0, 0.0]), ("leap", [0.0, 0.0, -1.0])):
        hand = scenes[name]
        m = hand.mj_model
        d = forward(hand)
        palm = body(m, "palm")
        # The palm's normal points down at the object (inferred from the fingertips'
        # plane at rest, which is the palm's to 0.2 mrad on the LEAP-style hand).
        np.testing.assert_allclose(d.xmat[palm].reshape(3, 3) @ palm_normal, [0, 0, -1], atol=1e-3)
        centre = d.xpos[hand.object_body_id]
        np.testing.assert_allclose(d.xpos[palm][:2], centre[:2], atol=1e-9)
        np.testing.assert_allclose(centre, [0, 0, 0.04], atol=1e-9)
        # The palm's collision geoms end the clearance (10 mm) above the object's top.
        pads = [g for g in range(m.ngeom) if m.geom_bodyid[g] == palm and m.geom_conaffinity[g]]
        lowest = min(
            d.geom_xpos[g][2] - np.abs(d.geom_xmat[g].reshape(3, 3)[2]) @ m.geom_size[g]
            for g in pads
        )
        np.testing.assert_allclose(lowest, 0.08 + 0.01, atol=1e-9)
        # The mocap mount and its weld; the palm moves with the mount.
        assert hand.palm_mocap_id == 0 and m.body(hand.palm_body_id).name == "mount"
        assert m.eq(0).name == "hand_to_mount" and m.eq_type[0] == mujoco.mjtEq.mjEQ_WELD
        np.testing.assert_array_equal(m.eq_data[0, :3], 0.0)  # anchored at the mount
        held = mujoco.MjData(m)
        held.qpos[:] = hand.qpos0
        held.ctrl[hand.actuator_ids] = hand.qpos0[hand.qpos_ids]
        mujoco.mj_step(m, held, nstep=100)  # 0.2 s: the weld holds the hand up
        assert abs(held.xpos[palm][2] - d.xpos[palm][2]) < 1e-4
        for _ in range(100):  # the mount rises 5 cm in 0.2 s; the palm follows it
            held.mocap_pos[hand.palm_mocap_id, 2] += 0.0005
            mujoco.mj_step(m, held)
        mujoco.mj_step(m, held, nstep=100)
        assert abs(held.xpos[palm][2] - d.xpos[palm][2] - 0.05) < 1e-3
        # At rest, only the object touches anything (the table).
        assert {(m.geom(c.geom1).name, m.geom(c.geom2).name) for c in d.contact[: d.ncon]} == {
            ("table", "object_geom")
        }
        # Contact filtering: the table never collides with the hand; the object does.
        table, obj = m.geom("table").id, m.geom("object_geom").id

        hand_geoms = [g for g in range(m.ngeom) if g not in (table, obj) and m.geom_bodyid[g] != 0]
        colliding = [g for g in hand_geoms if m.geom_contype[g] or m.geom_conaffinity[g]]
        assert colliding and not any(collide(m, g, table) for g in hand_geoms)
        assert not any(
            collide(m, a, b) for a in hand_geoms for b in hand_geoms
        )  # self_collision=False
        assert all(collide(m, g, obj) for g in colliding) and collide(m, obj, table)


def test_scene_keeps_the_hands_physics_options(scenes):
    leap = scenes["leap"].mj_model
    assert leap.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC
    assert leap.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert leap.opt.impratio == 10.0
    assert scenes["allegro"].mj_model.opt.cone == mujoco.mjtCone.mjCONE_PYRAMIDAL


def test_scene_options_and_errors():
    fixed = mjx_hand.Hand.load(
        mjx_hand.scene(ALLEGRO, object="box", object_size=(0.03, 0.02, 0.025), mount="fixed")
    )
    m = fixed.mj_model
    assert fixed.palm_mocap_id is None and m.nmocap == 0 and m.neq == 0
    assert m.nq == 16 + 7  # hand joints and the object's free joint only
    np.testing.assert_allclose(m.geom("object_geom").size, [0.03, 0.02, 0.025])
    assert forward(fixed).xpos[fixed.object_body_id][2] == pytest.approx(0.025)
    # Placement given by the caller: the hand model's world frame at hand_pos / hand_quat.
    placed = mjx_hand.scene(ALLEGRO, hand_pos=(0.0, 0.1, 0.2), hand_quat=(1.0, 0.0, 0.0, 0.0))
    placed_hand = mjx_hand.Hand.load(placed)
    np.testing.assert_allclose(
        forward(placed_hand).xpos[body(placed_hand.mj_model, "palm")], [0, 0.1, 0.5]
    )
    bare = mjx_hand.Hand.load(
        mjx_hand.scene(LEAP, object=None, table=False, mount=None, self_collision=True)
    )
    assert bare.object_body_id is None and bare.mj_model.nq == 16
    authored = mjx_hand.Hand.load(LEAP).mj_model
    np.testing.assert_array_equal(bare.mj_model.geom_contype, authored.geom_contype)
    np.testing.assert_array_equal(bare.mj_model.geom_conaffinity, authored.geom_conaffinity)
    with pytest.raises(ValueError, match=r"mount 'rail' must be one of"):
        mjx_hand.scene(ALLEGRO, mount="rail")
    with pytest.raises(ValueError, match=r"object 'cone' must be one of"):
        mjx_hand.scene(ALLEGRO, object="cone")
    with pytest.raises(ValueError, match=r"object_size for a cylinder must be 2 positive"):
        mjx_hand.scene(ALLEGRO, object="cylinder", object_size=0.03)
    taken = open(ALLEGRO).read().replace('name="palm"', 'name="mount"')
    with pytest.raises(ValueError, match=r"the hand has a body named 'mount'"):
        mjx_hand.scene(taken)
    for kwargs, message in [  # accepted before, into a scene with a NaN or impossible pose
        ({"object_friction": -1.0}, r"object_friction = -1.0 must be > 0.0"),
        ({"object_mass": 0.0}, r"object_mass = 0.0 must be > 0.0 \[kg\]"),
        ({"clearance": float("nan")}, r"clearance = nan must be finite \[m\]"),
        ({"palm_normal": (0, 0, float("nan"))}, r"palm_normal\[2\] = nan is not finite"),
        ({"hand_pos": (0, float("nan"), 0)}, r"hand_pos\[1\] = nan is not finite"),
        ({"hand_quat": (0, 0, 0, 0)}, r"hand_quat = \(0, 0, 0, 0\) must not be zero"),
    ]:
        with pytest.raises(ValueError, match=message):
            mjx_hand.scene(ALLEGRO, **kwargs)


def test_scene_of_a_floating_base_and_a_keyframe():
    text = (
        open(LEAP)
        .read()
        .replace(
            '<body name="palm" childclass="leap" pos="0 0 0.3">',
            '<body name="palm" childclass="leap" pos="0 0 0.3"><freejoint name="root"/>',
        )
    )
    home = " ".join(["0.3"] * 16)
    text = text.replace(
        "</mujoco>",
        f'<keyframe><key name="home" qpos="0 0 0.3 1 0 0 0 {home}"/></keyframe></mujoco>',
    )
    floating = mjx_hand.Hand.load(text)
    assert floating.object_body_id is None  # the free palm is the hand's, not an object
    assert floating.palm_body_id == body(floating.mj_model, "palm")
    hand = mjx_hand.Hand.load(mjx_hand.scene(text))
    m = hand.mj_model
    free = [j for j in range(m.njnt) if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE]
    assert [m.joint(j).name for j in free] == ["root", "object_free"]  # no second one added
    assert m.nkey == 1 and m.key(0).name == "home"
    np.testing.assert_allclose(hand.qpos0[hand.qpos_ids], 0.3)  # carried over by name
    d = forward(hand)
    np.testing.assert_allclose(
        d.xpos[body(m, "palm")][:2], d.xpos[hand.object_body_id][:2], atol=1e-9
    )


def test_couplings_by_joint_equality_and_tendon():
    text = open(ALLEGRO).read()
    without = "\n".join(line for line in text.splitlines() if 'name="ffa3"' not in line)
    coupled = without.replace(
        "</mujoco>",
        '<equality><joint joint1="ffj3" joint2="ffj2" polycoef="0 0.8 0 0 0"/></equality></mujoco>',
    )
    assert coupled != text
    hand = mjx_hand.Hand.load(coupled)
    m = hand.mj_model
    assert hand.num_joints == 15 and "ffj3" not in hand.joint_names
    target, source = m.joint("ffj3").qposadr[0], m.joint("ffj2").qposadr[0]
    assert hand.coupled == ((target, source, 0.8),)
    q = np.linspace(0.1, 0.5, 15)
    qpos = np.asarray(hand.full_qpos(q))
    assert qpos[target] == pytest.approx(0.8 * qpos[source])

    lines = open(LEAP).read().splitlines()
    tendon = "\n".join(line for line in lines if 'joint="if_dip"' not in line)  # its actuator
    tendon = tendon.replace(
        "</mujoco>",
        '<tendon><fixed name="if_link"><joint joint="if_pip" coef="1"/><joint joint="if_dip" coef="-1"/></fixed></tendon>'
        '<equality><tendon tendon1="if_link"/></equality></mujoco>',
    )
    hand = mjx_hand.Hand.load(tendon)
    m = hand.mj_model
    assert hand.num_joints == 15 and "if_dip" not in hand.joint_names
    assert hand.coupled == ((m.joint("if_dip").qposadr[0], m.joint("if_pip").qposadr[0], 1.0),)


def _equality_violations(hand, q) -> np.ndarray:
    """MuJoCo's own residuals (efc_pos) of the model's equality rows at full_qpos(q)."""
    m = hand.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = np.asarray(hand.full_qpos(q), np.float64)
    mujoco.mj_forward(m, d)
    rows = np.flatnonzero(d.efc_type == mujoco.mjtConstraint.mjCNSTR_EQUALITY)
    return d.efc_pos[rows]


def test_couplings_follow_mujocos_equalities():
    """Coupled joints as MuJoCo's constraint wants them (its efc_pos is the reference): a
    joint equality's constant term and the joints' reference positions, a tendon equality
    with the actuated joint listed second and a nonzero length, an equality that names the
    actuated joint as joint1; inactive equalities and higher degrees."""
    text = open(ALLEGRO).read()
    without = "\n".join(line for line in text.splitlines() if 'name="ffa3"' not in line)
    ref = without.replace('name="ffj3"', 'name="ffj3" ref="0.1"').replace(
        'name="ffj2"', 'name="ffj2" ref="0.05"'
    )
    assert 'ref="0.1"' in ref and 'ref="0.05"' in ref
    q = np.linspace(0.1, 0.5, 15)
    for equality in (
        '<joint joint1="ffj3" joint2="ffj2" polycoef="0.2 0.5 0 0 0"/>',
        '<joint joint1="ffj2" joint2="ffj3" polycoef="-0.1 2 0 0 0"/>',  # ffj2 is actuated
    ):
        hand = mjx_hand.Hand.load(
            ref.replace("</mujoco>", f"<equality>{equality}</equality></mujoco>")
        )
        assert "ffj3" not in hand.joint_names and len(hand.coupled) == 1
        violation = _equality_violations(hand, q)
        assert violation.size == 1
        np.testing.assert_allclose(violation, 0.0, atol=1e-6)  # full_qpos: float32

    lines = open(LEAP).read().splitlines()
    tendon = "\n".join(line for line in lines if 'joint="if_dip"' not in line)
    tendon = tendon.replace(
        "</mujoco>",
        '<tendon><fixed name="if_link"><joint joint="if_dip" coef="-0.7"/>'
        '<joint joint="if_pip" coef="1"/></fixed></tendon>'
        '<equality><tendon tendon1="if_link" polycoef="0.05 0 0 0 0"/></equality></mujoco>',
    )
    hand = mjx_hand.Hand.load(tendon)
    m = hand.mj_model
    assert "if_dip" not in hand.joint_names and "if_pip" in hand.joint_names
    assert [c[0] for c in hand.coupled] == [m.joint("if_dip").qposadr[0]]  # the follower
    np.testing.assert_allclose(_equality_violations(hand, q), 0.0, atol=1e-6)

    inactive = without.replace(
        "</mujoco>",
        '<equality><joint joint1="ffj3" joint2="ffj2" polycoef="0 0.8 0 0 0" active="false"/>'
        "</equality></mujoco>",
    )
    assert mjx_hand.Hand.load(inactive).coupled == ()
    cubic = without.replace(
        "</mujoco>",
        '<equality><joint name="curl" joint1="ffj3" joint2="ffj2" polycoef="0 1 0 0.3 0"/>'
        "</equality></mujoco>",
    )
    with pytest.raises(ValueError, match=r"equality 'curl' couples joint 'ffj3' to 'ffj2'"):
        mjx_hand.Hand.load(cubic)


# --------------------------------------------------------------------- errors


def test_no_fingertips_lists_the_candidates():
    text = open(ALLEGRO).read().replace("_tip", "_end")
    with pytest.raises(ValueError) as error:
        mjx_hand.Hand.load(text)
    message = str(error.value)
    assert "no fingertip sites found" in message and "pass fingertips=" in message
    assert "leaf bodies: [ff_end, mf_end, rf_end, th_end]" in message, message
    assert "sites: []" in message and "geoms: [palm_shell, palm_pad]" in message, message
    with pytest.raises(
        ValueError, match=r"fingertip site 'ff_nail' is not in the model.*leaf bodies: \[ff_end"
    ):
        mjx_hand.Hand.load(text, fingertips=("ff_nail",))
    with pytest.raises(ValueError, match=r"no fingertip sites found"):
        mjx_hand.scene(text)


@pytest.mark.parametrize(
    "actuator, reason",
    [
        ('<motor name="ffa1" joint="ffj1" ctrlrange="-1 1"/>', r"biastype is mjBIAS_NONE"),
        (
            '<velocity name="ffa1" joint="ffj1" kv="1"/>',
            r"gainprm\[0\] = 1 and biasprm\[:3\] = \[0.0, 0.0, -1.0\] are not kp and \[0, -kp, -kv\]",
        ),
        ('<position name="ffa1" joint="ffj1" kp="6" gear="2"/>', r"gear is 2, not 1"),
        (
            '<position name="ffa1" joint="ffj1" kp="6" timeconst="0.01"/>',
            r"it has activation dynamics \(mjDYN_FILTEREXACT\)",
        ),
    ],
)
def test_an_actuator_that_is_not_a_position_servo_is_named(actuator, reason):
    text = open(ALLEGRO).read()
    bad = text.replace('<position name="ffa1" joint="ffj1" ctrlrange="-0.2 1.6"/>', actuator)
    assert bad != text
    with pytest.raises(
        ValueError, match=r"actuator 'ffa1' of joint 'ffj1' is not a position servo: " + reason
    ):
        mjx_hand.Hand.load(bad)


def test_general_actuator_without_a_servo_bias_is_named():
    text = open(LEAP).read()
    bad = text.replace(
        '<general name="th_axl" class="leap" joint="th_axl" ctrlrange="-0.8 0.8"/>',
        '<general name="th_axl" class="leap" joint="th_axl" ctrlrange="-0.8 0.8" biastype="none"/>',
    )
    assert bad != text
    with pytest.raises(
        ValueError,
        match=r"actuator 'th_axl' of joint 'th_axl' is not a position servo: biastype is mjBIAS_NONE",
    ):
        mjx_hand.Hand.load(bad)


TETRAHEDRON = "v 0 0 0\nv 0.02 0 0\nv 0 0.02 0\nv 0 0 0.02\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n"


def test_meshes_load_beside_the_file_and_a_missing_one_is_named(tmp_path):
    text = (
        open(LEAP)
        .read()
        .replace(
            "<worldbody>", '<asset><mesh name="shell" file="parts/shell.obj"/></asset><worldbody>'
        )
        .replace(
            '<geom name="palm_visual" type="box" size="0.05 0.05 0.012" mass="0.35"/>',
            '<geom name="palm_visual" type="mesh" mesh="shell" mass="0.35"/>',
        )
    )
    (tmp_path / "parts").mkdir()
    (tmp_path / "parts" / "shell.obj").write_text(TETRAHEDRON)
    path = tmp_path / "meshed_hand.xml"
    path.write_text(text)
    hand = mjx_hand.Hand.load(str(path))
    assert hand.mj_model.nmesh == 1 and hand.num_fingertips == 4
    in_scene = mjx_hand.Hand.load(mjx_hand.scene(str(path)))
    assert in_scene.mj_model.nmesh == 1 and in_scene.object_body_id is not None
    os.remove(tmp_path / "parts" / "shell.obj")
    for load in (lambda: mjx_hand.Hand.load(str(path)), lambda: mjx_hand.scene(str(path))):
        with pytest.raises(
            ValueError,
            match=r"mesh 'shell': file 'parts/shell.obj' not found \(looked for .*parts/shell.obj\)",
        ):
            load()


# --------------------------------------------------------------------- MJX: IK and rollouts


@pytest.mark.parametrize("name", ["allegro", "leap"])
def test_ik_reaches_reachable_targets(scenes, name):
    hand = scenes[name]
    m = hand.mj_model
    rng = np.random.default_rng(1)
    lower, upper = hand.joint_ranges[:, 0], hand.joint_ranges[:, 1]
    # Batch 2 (approach and grasp, as default_task solves them with C MuJoCo).
    q_true = rng.uniform(lower + 0.2 * (upper - lower), upper - 0.2 * (upper - lower), (2, 16))
    d = mujoco.MjData(m)
    targets = []
    for q in q_true:
        d.qpos[:] = np.asarray(hand.full_qpos(q))
        mujoco.mj_kinematics(m, d)
        targets.append(d.site_xpos[hand.fingertip_site_ids].copy())
    result = mjx_hand.solve_ik(hand, np.stack(targets), iterations=IK_ITERATIONS)
    assert result.residual.shape == (2, 4)
    assert np.all(np.asarray(result.residual) < 1e-3), result.residual  # under 1 mm
    q = np.asarray(result.q)
    assert np.all((q >= lower - 1e-6) & (q <= upper + 1e-6))


@pytest.mark.parametrize("name", ["allegro", "leap"])
def test_default_task_puts_a_fingertip_on_the_object_each(scenes, tasks, name):
    hand, task = scenes[name], tasks(name)
    assert task.points.shape == (3, 16) and task.targets.shape == (4, 3)
    assert np.all(np.asarray(task.residual[1]) < 1e-3), task.residual  # the grasp pose: < 1 mm
    d = forward(hand)
    centre = d.xpos[hand.object_body_id]
    np.testing.assert_allclose(
        np.linalg.norm(task.targets - centre, axis=1), 0.04 - 0.002, atol=1e-6
    )
    # Spread over the surface: no two targets closer than a fingertip's width.
    gaps = np.linalg.norm(task.targets[:, None] - task.targets[None], axis=-1)
    assert np.min(gaps[~np.eye(4, dtype=bool)]) > 0.022


def test_default_task_with_one_fingertip():
    """One fingertip (its body is the fingertips' common root): the task approaches the
    object from that fingertip's side (it looped forever looking for the finger's root)."""
    hand = mjx_hand.Hand.load(fingertips=("f2_tip",))
    task = mjx_hand.default_task(hand)
    assert task.targets.shape == (1, 3) and np.all(np.asarray(task.residual) < 1e-3)
    d = forward(hand)
    centre, tip = d.xpos[hand.object_body_id], d.site_xpos[hand.fingertip_site_ids[0]]
    side = (task.targets[0] - centre)[:2]
    towards = (tip - centre)[:2]
    assert side @ towards / np.linalg.norm(side) / np.linalg.norm(towards) > 0.999


def task_plans(task):
    """A batch of two plans: the default task's, and one 20% slower."""
    points = np.stack([task.points, task.points])
    durations = np.stack([task.durations, 1.2 * task.durations])
    accels = np.stack([task.accels, task.accels])
    return lspb_jax.plan(points, durations, accels)


@pytest.fixture(scope="module")
def rolled(scenes, tasks):
    """name -> (plans, horizon, rollout), each hand's rollout compiled when first asked for."""
    cache = {}

    def get(name):
        if name not in cache:
            plans = task_plans(tasks(name))
            frame = STRIDE * CTRL_DT  # the horizon: whole frames, 0.1 s past the slower plan
            horizon = frame * int(
                np.ceil((float(np.max(np.asarray(plans.duration))) + 0.1) / frame)
            )
            out = mjx_hand.rollout(
                scenes[name], plans, ctrl_dt=CTRL_DT, horizon=horizon, stride=STRIDE
            )
            cache[name] = (plans, horizon, out)
        return cache[name]

    return get


@pytest.mark.parametrize("name", ["allegro", "leap"])
def test_rollout_tracks_its_plan_and_grasps(scenes, rolled, name):
    plans, horizon, out = rolled(name)
    assert out.q.shape == (2, int(round(horizon / CTRL_DT / STRIDE)), 16)
    assert not np.any(out.diverged)
    # In free motion (before any fingertip touches the object) within 0.05 rad...
    force = np.asarray(out.contact_force)  # (2, K, F)
    for b in range(2):
        free = ~np.logical_or.accumulate(np.any(force[b] > 0, axis=-1))
        assert 5 <= np.sum(free) and np.max(np.asarray(out.tracking_error)[b, free]) < 0.05
    # ... and at the end each fingertip pushes on the object, which stops the
    # fingers short of the grasp pose (its targets lie 2 mm inside the object).
    np.testing.assert_allclose(out.q[:, -1], np.asarray(plans.points[:, -1]), atol=0.15)
    force = np.asarray(out.contact_force[:, -1])  # (2, F) at the end: every fingertip pushes
    assert np.all(force > 0.0), force


@pytest.mark.parametrize("name", ["allegro", "leap"])
def test_rollout_matches_cpu_mujoco_through_contact(scenes, rolled, name):
    hand = scenes[name]
    plans, horizon, out = rolled(name)
    m = hand.mj_model
    substeps = int(round(CTRL_DT / m.opt.timestep))
    for b in range(2):
        plan_b = jax.tree.map(lambda x, b=b: x[b], plans)
        reference = lspb_jax.realtime_stream(plan_b, CTRL_DT, out.q.shape[1] * STRIDE)
        d = mujoco.MjData(m)
        d.qpos[:] = np.asarray(hand.full_qpos(np.asarray(plan_b.points[0])))
        d.ctrl[hand.actuator_ids] = np.asarray(plan_b.points[0])
        mujoco.mj_forward(m, d)
        recorded, touching = [], 0
        for k in range(reference.q.shape[0]):
            d.ctrl[hand.actuator_ids] = np.asarray(reference.q[k])
            for _ in range(substeps):
                mujoco.mj_step(m, d)
            touching = max(
                touching,
                sum(
                    hand.object_body_id in (m.geom_bodyid[c.geom1], m.geom_bodyid[c.geom2])
                    for c in d.contact[: d.ncon]
                ),
            )
            if (k + 1) % STRIDE == 0:
                recorded.append(
                    (
                        d.qpos[hand.qpos_ids].copy(),
                        d.site_xpos[hand.fingertip_site_ids].copy(),
                        d.qpos[hand.object_qpos_address : hand.object_qpos_address + 3].copy(),
                    )
                )
        assert touching >= 4  # the table and the fingertips: through contact
        for i, field in enumerate(("q", "fingertips", "object_pos")):
            cpu = np.array([r[i] for r in recorded])
            np.testing.assert_allclose(
                getattr(out, field)[b], cpu, atol=AGREEMENT, err_msg=f"{name} {field} {b}"
            )


@pytest.mark.parametrize("name", ["allegro", "leap"])
def test_cpu_backend_on_any_hand(scenes, tasks, rolled, name):
    """The C MuJoCo backend on both test hands: the rollout against MJX's (every recorded
    field the cost reads, and the grasp cost of each), and the objective's forward call
    against the public pieces it is made of (its plans rolled out by cpu_rollout on its
    schedule, scored by grasp_cost with its weights and arrival time)."""
    hand = scenes[name]
    plans, horizon, out = rolled(name)
    cpu = mjx_hand.cpu_rollout(hand, plans, ctrl_dt=CTRL_DT, horizon=horizon, stride=STRIDE)
    assert not np.any(cpu.diverged)
    for field in ("q", "fingertips", "object_pos", "palm_pos"):
        np.testing.assert_allclose(
            getattr(cpu, field), getattr(out, field), atol=AGREEMENT, err_msg=f"{name} {field}"
        )
    np.testing.assert_allclose(cpu.contact_force, out.contact_force, atol=0.15)  # [N]
    task = tasks(name)
    targets = np.broadcast_to(task.targets, (2, *task.targets.shape)).astype(np.float32)
    cpu32 = cpu._replace(**{f: np.asarray(getattr(cpu, f), np.float32) for f in cpu._fields[:-1]})
    np.testing.assert_allclose(
        mjx_hand.grasp_cost(plans, cpu32, targets).total,
        mjx_hand.grasp_cost(plans, out, targets).total,
        rtol=1e-2,
    )
    # The objective's forward call on this backend: planned, rolled out and scored.
    objective = mjx_hand.Objective.create(hand, task, backend="mujoco")
    evaluation = objective(np.asarray(plans.durations), np.stack([task.accels, task.accels]))
    assert np.all(np.asarray(evaluation.feasible)) and not np.any(evaluation.diverged)
    planned = lspb_jax.plan(objective.points, plans.durations, np.stack([task.accels] * 2))
    rolled_here = mjx_hand.cpu_rollout(
        hand, planned, ctrl_dt=objective.ctrl_dt, stride=objective.stride,
        horizon=objective.horizon, lift_height=objective.lift_height,
        lift_start=objective.lift_start, lift_duration=objective.lift_duration,
    )  # fmt: skip
    here32 = rolled_here._replace(
        **{f: np.asarray(getattr(rolled_here, f), np.float32) for f in rolled_here._fields[:-1]}
    )
    expected = mjx_hand.grasp_cost(
        planned, here32, np.broadcast_to(objective.targets, (2, *objective.targets.shape)),
        weights=objective.weights, arrival_time=planned.duration,
    )  # fmt: skip
    np.testing.assert_allclose(evaluation.cost.total, expected.total, rtol=1e-5)
