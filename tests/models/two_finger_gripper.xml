<!-- A small two-finger gripper with names unlike the default hand's: the loader
     must find its actuated joints, fingertips and object by itself. -->
<mujoco model="two_finger_gripper">
  <compiler angle="radian"/>
  <option timestep="0.002" iterations="4" ls_iterations="6" cone="pyramidal"/>
  <default>
    <joint damping="0.05" armature="0.001"/>
    <geom contype="0" conaffinity="0" density="600"/>
    <position kp="4" kv="0.1" forcerange="-2 2"/>
  </default>
  <worldbody>
    <geom name="floor" type="plane" size="0.3 0.3 0.01" contype="1" conaffinity="2"/>
    <body name="base" pos="0 0 0.12">
      <geom type="box" size="0.04 0.02 0.01"/>
      <body name="left" pos="-0.03 0 -0.01">
        <joint name="lf_swing" type="hinge" axis="0 1 0" range="-0.8 0.8"/>
        <geom type="capsule" fromto="0 0 0 0 0 -0.04" size="0.007"/>
        <body name="left_outer" pos="0 0 -0.04">
          <joint name="lf_bend" type="hinge" axis="0 1 0" range="-0.2 1.2"/>
          <geom name="left_pad" type="capsule" fromto="0 0 0 0 0 -0.035" size="0.007" contype="2" conaffinity="1"/>
          <site name="lf_fingertip" pos="0 0 -0.035" size="0.004"/>
        </body>
      </body>
      <body name="right" pos="0.03 0 -0.01">
        <joint name="rf_swing" type="hinge" axis="0 -1 0" range="-0.8 0.8"/>
        <geom type="capsule" fromto="0 0 0 0 0 -0.04" size="0.007"/>
        <body name="right_outer" pos="0 0 -0.04">
          <joint name="rf_bend" type="hinge" axis="0 -1 0" range="-0.2 1.2"/>
          <geom name="right_pad" type="capsule" fromto="0 0 0 0 0 -0.035" size="0.007" contype="2" conaffinity="1"/>
          <site name="rf_fingertip" pos="0 0 -0.035" size="0.004"/>
        </body>
      </body>
    </body>
    <body name="cube" pos="0 0 0.02">
      <freejoint name="cube_free"/>
      <geom name="cube_geom" type="box" size="0.02 0.02 0.02" mass="0.05" contype="1" conaffinity="3" friction="1 0.01 0.001"/>
    </body>
  </worldbody>
  <actuator>
    <position name="m_lf_swing" joint="lf_swing" ctrlrange="-0.8 0.8"/>
    <position name="m_lf_bend" joint="lf_bend" ctrlrange="-0.2 1.2"/>
    <position name="m_rf_swing" joint="rf_swing" ctrlrange="-0.8 0.8"/>
    <position name="m_rf_bend" joint="rf_bend" ctrlrange="-0.2 1.2"/>
  </actuator>
</mujoco>
