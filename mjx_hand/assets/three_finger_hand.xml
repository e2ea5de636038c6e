<!--
  three_finger_hand.xml: the default hand model of mjx_hand.
  Original work, written for this project. Licensed under Apache-2.0 (see LICENSE
  in this folder).

  A three-finger dexterous hand with its palm facing down (-z), above a table, and
  a free object resting on the table under the palm. Units: m, kg, s, rad.

  Kinematic tree
    palm        mocap body: the hand's pose target. Set data.mocap_pos / mocap_quat
                to carry the hand (e.g. lift it after a grasp).
    hand_base   the wrist flange. It has a free joint (hand_free) and is welded to
                palm by the equality constraint hand_to_palm, so it follows the
                mocap body with real velocities. A hand that is the child of a
                mocap body has zero velocity in MuJoCo, so friction cannot carry a
                grasped object when the mocap body moves (the fingers slide past
                it); the weld avoids that. When placing the hand at reset, set
                both data.mocap_pos/mocap_quat and qpos of hand_free.
      hand      joint wrist_rot (about the palm normal, z); palm plate, palm pad,
                site palm_center (centre of the palm's underside).
        f1_base   joint f1_abd (outer finger, +y side)
          f1_proximal, f1_middle, f1_distal: joints f1_prox, f1_mid, f1_dist
        f2_base   (middle finger, opposes f1 and f3; no abduction)
          f2_proximal, f2_middle, f2_distal: joints f2_prox, f2_mid, f2_dist
        f3_base   joint f3_abd (outer finger, -y side)
          f3_proximal, f3_middle, f3_distal: joints f3_prox, f3_mid, f3_dist
    object      free body (joint object_free, geom object_geom): sphere r = 3 cm,
                0.1 kg, resting on the table at (0, 0, 0.03), centred under the palm.
  qpos layout: hand_free 0:7, the 12 hand joints 7:19 (order as listed in the
  actuator section), object_free 19:26. Look joints up by name.

  Abduction turns a finger about the palm normal at its knuckle. Positive f1_abd
  turns f1's closing direction toward +y and positive f3_abd turns f3's toward -y
  (away from each other: the flexed fingertips spread apart); negative converges.

  All hand joints at 0: the hand is open, each finger straight and splayed 0.6 rad
  outward from vertical. Positive flexion (prox, mid, dist) curls a finger inward,
  toward the palm axis, and down onto the object. The fingertip sites f*_tip lie
  at the centre of the fingertip pads: on the inner (flexion) side of each
  distal link's rounded tip, 20 deg from the side toward the tip, which is where
  the fingertips touch the object in the default fingertip grasp.

  Dimensions: palm plate 8 x 8 x 2 cm; links 4.5 / 3.5 / 3.0 cm (distal length
  includes its round tip); link masses 40 / 30 / 20 g; palm 0.3 kg.

  Actuation: one position actuator per joint, act_<joint>, ctrlrange equal to the
  joint range. f2 opposes two fingers, so its joints have twice the gain, force
  range and damping of f1/f3 (a grasp with equal targets is then balanced).
  Tracking a 0 -> 0.8 rad cosine ramp in 0.5 s (peak 2.5 rad/s): lag <= 0.02 rad.

  Collisions: bit 1 only. object_geom has contype 1, conaffinity 0; finger links,
  the palm pad and the table have contype 0, conaffinity 1. So the only possible
  contacts are object-finger, object-palm and object-table (11 pairs); fingers,
  palm and table never collide with each other. Visual-only geoms (group 1) have
  contype = conaffinity = 0. Every contact-capable hand geom is a capsule and the
  table is a plane, so sphere, box and cylinder objects all work in MJX.

  Tendon-driven variant: the distal joints and their actuators are separate
  elements, so a caller can couple f*_dist to f*_mid with mujoco.MjSpec (fixed
  tendon or joint equality) and delete act_f*_dist. There is no keyframe, so
  changing the number of actuators does not invalidate anything here.
-->
<mujoco model="three_finger_hand">
  <compiler angle="radian" autolimits="true"/>

  <option timestep="0.002" integrator="implicitfast" solver="Newton" iterations="4"
          ls_iterations="6" cone="pyramidal"/>

  <default>
    <!-- contact parameters shared by every geom: friction 1.0; stiff contacts
         (time constant 5 ms = 2.5 timesteps), so grasp forces of several N
         penetrate under 0.1 mm; high impedance (solimp 0.985-0.997), so that a
         held object creeps little under friction (measured with the default
         grasp, 8 cm lift in 0.5 s: a 0.2 kg sphere moves 1 mm relative to the
         palm within 2 s of the lift's start, 5 mm within 6 s; with solimp
         0.95-0.99 it moved 6 mm within 2 s and fell out by 4 s). Higher impedance (0.99-0.999)
         creeps less but the 4-iteration Newton solver then fails to converge at
         impacts and off-centre boxes get squeezed out. -->
    <geom contype="0" conaffinity="0" condim="3" friction="1 0.005 0.0001"
          solref="0.005 1" solimp="0.985 0.997 0.001"/>
    <default class="visual">
      <geom group="1" contype="0" conaffinity="0" rgba="0.35 0.35 0.4 1"/>
    </default>
    <default class="phalanx">
      <geom type="capsule" group="0" contype="0" conaffinity="1" rgba="0.85 0.6 0.45 1"/>
    </default>
    <default class="wrist">
      <joint axis="0 0 1" damping="1" armature="0.005"/>
      <position kp="100" forcerange="-5 5"/>
    </default>
    <default class="abd">
      <joint damping="0.08" armature="0.001"/>
      <position kp="10" forcerange="-0.7 0.7"/>
    </default>
    <!-- flexion: proximal, middle, distal. Axis -y in each finger frame, so that
         positive angles curl the finger toward its local +x (inward). -->
    <default class="flex1">
      <joint axis="0 -1 0" damping="0.08" armature="0.001"/>
      <position kp="10" forcerange="-0.7 0.7"/>
    </default>
    <default class="flex2">
      <joint axis="0 -1 0" damping="0.04" armature="0.0005"/>
      <position kp="6" forcerange="-0.45 0.45"/>
    </default>
    <default class="flex3">
      <joint axis="0 -1 0" damping="0.02" armature="0.0003"/>
      <position kp="4" forcerange="-0.3 0.3"/>
    </default>
  </default>

  <visual>
    <global offwidth="640" offheight="480"/>
  </visual>

  <worldbody>
    <light pos="0 0 1.0" dir="0 0 -1" directional="true"/>
    <!-- table top at z = 0 -->
    <geom name="table" type="plane" size="0.3 0.3 0.01" contype="0" conaffinity="1"
          rgba="0.6 0.5 0.4 1"/>

    <!-- the hand's pose target: move data.mocap_pos / data.mocap_quat -->
    <body name="palm" mocap="true" pos="0 0 0.15">
      <geom name="palm_target" class="visual" type="sphere" size="0.005" rgba="0.9 0.2 0.2 0.3"/>
    </body>

    <!-- wrist flange, welded to palm (equality hand_to_palm) -->
    <body name="hand_base" pos="0 0 0.15">
      <freejoint name="hand_free"/>
      <geom name="wrist_housing" class="visual" type="cylinder" size="0.025 0.015" pos="0 0 0.025" mass="0.2"/>

      <body name="hand">
        <joint name="wrist_rot" class="wrist" range="-1.5 1.5"/>
        <geom name="palm_plate" class="visual" type="box" size="0.04 0.04 0.01" mass="0.3"/>
        <!-- palm contact pad: a capsule under the palm centre -->
        <geom name="palm_geom" class="phalanx" fromto="-0.02 0 -0.01 0.02 0 -0.01" size="0.008"
              mass="0.01" rgba="0.3 0.3 0.35 1"/>
        <site name="palm_center" pos="0 0 -0.01"/>

        <!-- finger 1: outer finger, +y side, with abduction. Its frame is turned
             180 deg about z, so its local +x (inward) points to world -x. -->
        <body name="f1_base" pos="0.04 0.022 -0.01" quat="0 0 0 1">
          <joint name="f1_abd" class="abd" axis="0 0 -1" range="-0.4 0.4"/>
          <geom name="f1_knuckle" class="visual" type="cylinder" size="0.011 0.006" pos="0 0 -0.006" mass="0.015"/>
          <body name="f1_proximal" pos="0 0 -0.012" axisangle="0 1 0 0.6">
            <joint name="f1_prox" class="flex1" range="0 1.6"/>
            <geom name="f1_prox_geom" class="phalanx" fromto="0 0 0 0 0 -0.045" size="0.01" mass="0.04"/>
            <body name="f1_middle" pos="0 0 -0.045">
              <joint name="f1_mid" class="flex2" range="0 1.6"/>
              <geom name="f1_mid_geom" class="phalanx" fromto="0 0 0 0 0 -0.035" size="0.009" mass="0.03"/>
              <body name="f1_distal" pos="0 0 -0.035">
                <joint name="f1_dist" class="flex3" range="0 1.6"/>
                <geom name="f1_dist_geom" class="phalanx" fromto="0 0 0 0 0 -0.022" size="0.008" mass="0.02"/>
                <site name="f1_tip" pos="0.0075 0 -0.0247"/>
              </body>
            </body>
          </body>
        </body>

        <!-- finger 2: middle finger, -x side, opposes f1 and f3; no abduction.
             Twice the damping (here) and gains (actuators) of f1/f3. -->
        <body name="f2_base" pos="-0.04 0 -0.01">
          <geom name="f2_knuckle" class="visual" type="cylinder" size="0.011 0.006" pos="0 0 -0.006" mass="0.015"/>
          <body name="f2_proximal" pos="0 0 -0.012" axisangle="0 1 0 0.6">
            <joint name="f2_prox" class="flex1" range="0 1.6" damping="0.16"/>
            <geom name="f2_prox_geom" class="phalanx" fromto="0 0 0 0 0 -0.045" size="0.01" mass="0.04"/>
            <body name="f2_middle" pos="0 0 -0.045">
              <joint name="f2_mid" class="flex2" range="0 1.6" damping="0.08"/>
              <geom name="f2_mid_geom" class="phalanx" fromto="0 0 0 0 0 -0.035" size="0.009" mass="0.03"/>
              <body name="f2_distal" pos="0 0 -0.035">
                <joint name="f2_dist" class="flex3" range="0 1.6" damping="0.04"/>
                <geom name="f2_dist_geom" class="phalanx" fromto="0 0 0 0 0 -0.022" size="0.008" mass="0.02"/>
                <site name="f2_tip" pos="0.0075 0 -0.0247"/>
              </body>
            </body>
          </body>
        </body>

        <!-- finger 3: outer finger, -y side, with abduction (mirror of f1) -->
        <body name="f3_base" pos="0.04 -0.022 -0.01" quat="0 0 0 1">
          <joint name="f3_abd" class="abd" axis="0 0 1" range="-0.4 0.4"/>
          <geom name="f3_knuckle" class="visual" type="cylinder" size="0.011 0.006" pos="0 0 -0.006" mass="0.015"/>
          <body name="f3_proximal" pos="0 0 -0.012" axisangle="0 1 0 0.6">
            <joint name="f3_prox" class="flex1" range="0 1.6"/>
            <geom name="f3_prox_geom" class="phalanx" fromto="0 0 0 0 0 -0.045" size="0.01" mass="0.04"/>
            <body name="f3_middle" pos="0 0 -0.045">
              <joint name="f3_mid" class="flex2" range="0 1.6"/>
              <geom name="f3_mid_geom" class="phalanx" fromto="0 0 0 0 0 -0.035" size="0.009" mass="0.03"/>
              <body name="f3_distal" pos="0 0 -0.035">
                <joint name="f3_dist" class="flex3" range="0 1.6"/>
                <geom name="f3_dist_geom" class="phalanx" fromto="0 0 0 0 0 -0.022" size="0.008" mass="0.02"/>
                <site name="f3_tip" pos="0.0075 0 -0.0247"/>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>

    <body name="object" pos="0 0 0.03">
      <freejoint name="object_free"/>
      <geom name="object_geom" type="sphere" size="0.03" mass="0.1" contype="1" conaffinity="0"
            rgba="0.2 0.6 0.9 1"/>
    </body>
  </worldbody>

  <equality>
    <!-- hand_base follows the palm mocap body; relative pose taken from the
         model's reference configuration (both at the same pose) -->
    <weld name="hand_to_palm" body1="palm" body2="hand_base" solref="0.005 1"/>
  </equality>

  <actuator>
    <position name="act_wrist_rot" class="wrist" joint="wrist_rot" ctrlrange="-1.5 1.5"/>
    <position name="act_f1_abd" class="abd" joint="f1_abd" ctrlrange="-0.4 0.4"/>
    <position name="act_f1_prox" class="flex1" joint="f1_prox" ctrlrange="0 1.6"/>
    <position name="act_f1_mid" class="flex2" joint="f1_mid" ctrlrange="0 1.6"/>
    <position name="act_f1_dist" class="flex3" joint="f1_dist" ctrlrange="0 1.6"/>
    <position name="act_f2_prox" class="flex1" joint="f2_prox" ctrlrange="0 1.6" kp="20" forcerange="-1.4 1.4"/>
    <position name="act_f2_mid" class="flex2" joint="f2_mid" ctrlrange="0 1.6" kp="12" forcerange="-0.9 0.9"/>
    <position name="act_f2_dist" class="flex3" joint="f2_dist" ctrlrange="0 1.6" kp="8" forcerange="-0.6 0.6"/>
    <position name="act_f3_abd" class="abd" joint="f3_abd" ctrlrange="-0.4 0.4"/>
    <position name="act_f3_prox" class="flex1" joint="f3_prox" ctrlrange="0 1.6"/>
    <position name="act_f3_mid" class="flex2" joint="f3_mid" ctrlrange="0 1.6"/>
    <position name="act_f3_dist" class="flex3" joint="f3_dist" ctrlrange="0 1.6"/>
  </actuator>
</mujoco>
