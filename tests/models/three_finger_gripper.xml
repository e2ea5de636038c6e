<!-- The two-finger gripper (two_finger_gripper.xml) with a second finger beside the
     left one: two fingertips come at the cube from the same side, so the default
     task spreads them apart by their pads' width. -->
<mujoco model="three_finger_gripper">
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
      <geom type="box" size="0.04 0.03 0.01"/>
      <body name="la" pos="-0.03 0.011 -0.01">
        <joint name="la_swing" type="hinge" axis="0 1 0" range="-0.8 0.8"/>
        <geom type="capsule" fromto="0 0 0 0 0 -0.04" size="0.007"/>
        <body name="la_outer" pos="0 0 -0.04">
          <joint name="la_bend" type="hinge" axis="0 1 0" range="-0.2 1.2"/>
          <geom name="la_pad" type="capsule" fromto="0 0 0 0 0 -0.035" size="0.007" contype="2" conaffinity="1"/>
          <site name="la_fingertip" pos="0 0 -0.035" size="0.004"/>
        </body>
      </body>
      <body name="lb" pos="-0.03 -0.011 -0.01">
        <joint name="lb_swing" type="hinge" axis="0 1 0" range="-0.8 0.8"/>
        <geom type="capsule" fromto="0 0 0 0 0 -0.04" size="0.007"/>
        <body name="lb_outer" pos="0 0 -0.04">
          <joint name="lb_bend" type="hinge" axis="0 1 0" range="-0.2 1.2"/>
          <geom name="lb_pad" type="capsule" fromto="0 0 0 0 0 -0.035" size="0.007" contype="2" conaffinity="1"/>
          <site name="lb_fingertip" pos="0 0 -0.035" size="0.004"/>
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
    <position name="m_la_swing" joint="la_swing" ctrlrange="-0.8 0.8"/><position name="m_la_bend" joint="la_bend" ctrlrange="-0.2 1.2"/>
    <position name="m_lb_swing" joint="lb_swing" ctrlrange="-0.8 0.8"/><position name="m_lb_bend" joint="lb_bend" ctrlrange="-0.2 1.2"/>
    <position name="m_rf_swing" joint="rf_swing" ctrlrange="-0.8 0.8"/>
    <position name="m_rf_bend" joint="rf_bend" ctrlrange="-0.2 1.2"/>
  </actuator>
</mujoco>
