<!-- One "finger" whose fingertip body carries two box pads, pressed flat onto a box:
     each pad-box face contact has 4 points, so the fingertip touches the object at 8,
     more than the C MuJoCo recorder's first CONTACT_SLOTS. -->
<mujoco model="two_pad_presser">
  <option timestep="0.002" iterations="20" cone="pyramidal"/>
  <worldbody>
    <geom name="floor" type="plane" size="0.3 0.3 0.01"/>
    <body name="finger" pos="0 0 0.1">
      <joint name="press" type="slide" axis="0 0 1" range="-0.08 0.02" damping="1"/>
      <geom name="pad_a" type="box" pos="-0.01 0 0" size="0.008 0.015 0.005" mass="0.05"/>
      <geom name="pad_b" type="box" pos="0.01 0 0" size="0.008 0.015 0.005" mass="0.05"/>
      <site name="press_tip" pos="0 0 -0.005" size="0.003"/>
    </body>
    <body name="block" pos="0 0 0.02">
      <freejoint/>
      <geom name="block" type="box" size="0.03 0.03 0.02" mass="0.2"/>
    </body>
  </worldbody>
  <actuator>
    <position name="press" joint="press" kp="200" kv="5" ctrlrange="-0.08 0.02"/>
  </actuator>
</mujoco>
