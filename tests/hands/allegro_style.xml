<!--
  allegro_style.xml: a 4-finger, 16-joint test hand written for mjx_hand's tests in
  the naming conventions of Allegro-type models: fingertips are *bodies* named
  ff_tip, mf_tip, rf_tip, th_tip (each with a capsule), the model has no sites,
  one `position` actuator per joint (kp, no kv; the damping is the joints'),
  pyramidal cones, a fixed base (the palm is welded to the world), and no object,
  table or mocap body: a bare hand as a hand's authors ship it.
  Original work for this project (Apache-2.0, like the rest of it).

  Palm frame: the fingers point along +z, the palm faces +x (positive flexion
  curls the fingers toward +x), +y is the index (ff) side. The thumb (th) sits
  at the palm's lower edge, points along -z and curls toward +x, opposing the
  three fingers. Joints j0: abduction (about the palm normal; for the thumb a
  rotation about its own long axis first), j1..j3: flexion.
-->
<mujoco model="allegro_style_hand">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002"/>

  <default>
    <joint damping="0.03" armature="0.002"/>
    <geom contype="1" conaffinity="1" condim="3" friction="1 0.005 0.0001"
          solref="0.005 1" solimp="0.985 0.997 0.001" rgba="0.2 0.2 0.2 1"/>
    <position kp="10" forcerange="-1.5 1.5"/>
    <default class="visual">
      <geom group="1" contype="0" conaffinity="0"/>
    </default>
    <default class="link">
      <geom type="capsule" group="3" rgba="0.25 0.25 0.3 1"/>
    </default>
    <default class="tip">
      <geom type="capsule" group="3" rgba="0.9 0.9 0.9 1"/>
    </default>
    <default class="abduct">
      <joint axis="1 0 0" range="-0.6 0.6"/>
    </default>
    <default class="flex">
      <joint axis="0 1 0" range="-0.2 1.6"/>
    </default>
    <default class="thumb_flex">
      <joint axis="0 -1 0" range="-0.2 1.6"/>
    </default>
  </default>

  <worldbody>
    <body name="palm" pos="0 0 0.3">
      <geom name="palm_shell" class="visual" type="box" size="0.01 0.05 0.05" mass="0.3"/>
      <geom name="palm_pad" class="link" type="box" size="0.008 0.045 0.045" pos="0.003 0 0" mass="0.01"/>

      <body name="ff_base" pos="0 0.04 0.05">
        <joint name="ffj0" class="abduct"/>
        <geom class="link" fromto="0 0 0 0 0 0.016" size="0.01" mass="0.02"/>
        <body name="ff_proximal" pos="0 0 0.016">
          <joint name="ffj1" class="flex"/>
          <geom class="link" fromto="0 0 0 0 0 0.05" size="0.01" mass="0.04"/>
          <body name="ff_medial" pos="0 0 0.05">
            <joint name="ffj2" class="flex"/>
            <geom class="link" fromto="0 0 0 0 0 0.035" size="0.0095" mass="0.03"/>
            <body name="ff_distal" pos="0 0 0.035">
              <joint name="ffj3" class="flex"/>
              <geom class="link" fromto="0 0 0 0 0 0.025" size="0.009" mass="0.02"/>
              <body name="ff_tip" pos="0 0 0.025">
                <geom class="tip" fromto="0 0 0 0 0 0.008" size="0.011" mass="0.01"/>
              </body>
            </body>
          </body>
        </body>
      </body>

      <body name="mf_base" pos="0 0 0.05">
        <joint name="mfj0" class="abduct"/>
        <geom class="link" fromto="0 0 0 0 0 0.016" size="0.01" mass="0.02"/>
        <body name="mf_proximal" pos="0 0 0.016">
          <joint name="mfj1" class="flex"/>
          <geom class="link" fromto="0 0 0 0 0 0.05" size="0.01" mass="0.04"/>
          <body name="mf_medial" pos="0 0 0.05">
            <joint name="mfj2" class="flex"/>
            <geom class="link" fromto="0 0 0 0 0 0.035" size="0.0095" mass="0.03"/>
            <body name="mf_distal" pos="0 0 0.035">
              <joint name="mfj3" class="flex"/>
              <geom class="link" fromto="0 0 0 0 0 0.025" size="0.009" mass="0.02"/>
              <body name="mf_tip" pos="0 0 0.025">
                <geom class="tip" fromto="0 0 0 0 0 0.008" size="0.011" mass="0.01"/>
              </body>
            </body>
          </body>
        </body>
      </body>

      <body name="rf_base" pos="0 -0.04 0.05">
        <joint name="rfj0" class="abduct"/>
        <geom class="link" fromto="0 0 0 0 0 0.016" size="0.01" mass="0.02"/>
        <body name="rf_proximal" pos="0 0 0.016">
          <joint name="rfj1" class="flex"/>
          <geom class="link" fromto="0 0 0 0 0 0.05" size="0.01" mass="0.04"/>
          <body name="rf_medial" pos="0 0 0.05">
            <joint name="rfj2" class="flex"/>
            <geom class="link" fromto="0 0 0 0 0 0.035" size="0.0095" mass="0.03"/>
            <body name="rf_distal" pos="0 0 0.035">
              <joint name="rfj3" class="flex"/>
              <geom class="link" fromto="0 0 0 0 0 0.025" size="0.009" mass="0.02"/>
              <body name="rf_tip" pos="0 0 0.025">
                <geom class="tip" fromto="0 0 0 0 0 0.008" size="0.011" mass="0.01"/>
              </body>
            </body>
          </body>
        </body>
      </body>

      <body name="th_base" pos="0 0 -0.04">
        <joint name="thj0" class="abduct" range="-0.6 0.6"/>
        <geom class="link" fromto="0 0 0 0 0 -0.01" size="0.011" mass="0.02"/>
        <body name="th_proximal" pos="0 0 -0.01">
          <joint name="thj1" axis="0 0 1" range="-0.8 0.8"/>
          <geom class="link" fromto="0 0 0 0 0 -0.015" size="0.011" mass="0.03"/>
          <body name="th_medial" pos="0 0 -0.015">
            <joint name="thj2" class="thumb_flex"/>
            <geom class="link" fromto="0 0 0 0 0 -0.045" size="0.0105" mass="0.04"/>
            <body name="th_distal" pos="0 0 -0.045">
              <joint name="thj3" class="thumb_flex" range="-0.2 1.8"/>
              <geom class="link" fromto="0 0 0 0 0 -0.035" size="0.0095" mass="0.03"/>
              <body name="th_tip" pos="0 0 -0.035">
                <geom class="tip" fromto="0 0 0 0 0 -0.008" size="0.012" mass="0.01"/>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <contact>
    <!-- the thumb's short proximal link: its neighbours' capsules overlap -->
    <exclude body1="th_base" body2="th_medial"/>
    <exclude body1="palm" body2="th_proximal"/>
  </contact>

  <actuator>
    <position name="ffa0" joint="ffj0" ctrlrange="-0.6 0.6"/>
    <position name="ffa1" joint="ffj1" ctrlrange="-0.2 1.6"/>
    <position name="ffa2" joint="ffj2" ctrlrange="-0.2 1.6" kp="6" forcerange="-0.9 0.9"/>
    <position name="ffa3" joint="ffj3" ctrlrange="-0.2 1.6" kp="4" forcerange="-0.6 0.6"/>
    <position name="mfa0" joint="mfj0" ctrlrange="-0.6 0.6"/>
    <position name="mfa1" joint="mfj1" ctrlrange="-0.2 1.6"/>
    <position name="mfa2" joint="mfj2" ctrlrange="-0.2 1.6" kp="6" forcerange="-0.9 0.9"/>
    <position name="mfa3" joint="mfj3" ctrlrange="-0.2 1.6" kp="4" forcerange="-0.6 0.6"/>
    <position name="rfa0" joint="rfj0" ctrlrange="-0.6 0.6"/>
    <position name="rfa1" joint="rfj1" ctrlrange="-0.2 1.6"/>
    <position name="rfa2" joint="rfj2" ctrlrange="-0.2 1.6" kp="6" forcerange="-0.9 0.9"/>
    <position name="rfa3" joint="rfj3" ctrlrange="-0.2 1.6" kp="4" forcerange="-0.6 0.6"/>
    <position name="tha0" joint="thj0" ctrlrange="-0.6 0.6" kp="15" forcerange="-3 3"/>
    <position name="tha1" joint="thj1" ctrlrange="-0.8 0.8"/>
    <position name="tha2" joint="thj2" ctrlrange="-0.2 1.6" kp="15" forcerange="-3 3"/>
    <position name="tha3" joint="thj3" ctrlrange="-0.2 1.8" kp="10" forcerange="-1.5 1.5"/>
  </actuator>
</mujoco>
