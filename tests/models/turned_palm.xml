<!-- One finger hanging from a mocap palm; keyframe 0 moves the palm and turns it 90 degrees
     about z (tests of the start pose: IK, the C MuJoCo rollout). -->
<mujoco model="turned_palm">
  <compiler angle="radian"/>
  <option timestep="0.002"/>
  <worldbody>
    <body name="palm" mocap="true" pos="0 0 0.2">
      <geom type="box" size="0.03 0.03 0.01" contype="0" conaffinity="0"/>
      <body name="finger" pos="0.05 0 0">
        <joint name="bend" type="hinge" axis="0 1 0" range="-1 1" damping="0.05"
               armature="0.001"/>
        <geom type="capsule" fromto="0 0 0 0 0 -0.05" size="0.007" contype="0" conaffinity="0"/>
        <site name="f_tip" pos="0 0 -0.05"/>
      </body>
    </body>
  </worldbody>
  <actuator><position name="bend_servo" joint="bend" kp="5" kv="0.1"/></actuator>
  <keyframe>
    <key name="home" qpos="0" mpos="0.02 -0.03 0.25" mquat="0.7071068 0 0 0.7071068"/>
  </keyframe>
</mujoco>
