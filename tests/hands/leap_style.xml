<!--
  leap_style.xml: a 4-finger, 16-joint test hand written for mjx_hand's tests in
  the conventions of LEAP-type models: fingertips are *geoms* named if_tip,
  mf_tip, rf_tip, th_tip on the distal links (no tip bodies, no sites),
  `general` actuators with a position-servo bias (gain kp, bias 0 -kp -kv),
  elliptic friction cones, the implicitfast integrator, and no object, table or
  mocap body: a bare hand as a hand's authors ship it.
  Original work for this project (Apache-2.0, like the rest of it).

  Palm frame: the fingers point along +y, the palm faces -z (positive flexion
  curls the fingers toward -z), +x is the index (if) side. The thumb (th) sits
  at the palm's near edge, points along -y and curls toward -z. Joint order per
  finger as on LEAP-type hands: mcp (flexion), rot (abduction), pip, dip; the
  thumb: cmc, axl, mcp, ipl.
-->
<mujoco model="leap_style_hand">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast" cone="elliptic" impratio="10"/>

  <default>
    <default class="leap">
      <joint damping="0.01" armature="0.001" frictionloss="0.001"/>
      <geom contype="0" conaffinity="0" group="2" rgba="0.15 0.15 0.15 1"/>
      <general biastype="affine" gainprm="8" biasprm="0 -8 -0.04" forcerange="-1.35 1.35"/>
      <default class="collide">
        <geom contype="1" conaffinity="1" group="3" condim="3" friction="1 0.005 0.0001"
              solref="0.005 1" solimp="0.985 0.997 0.001"/>
        <default class="tip">
          <geom type="sphere" size="0.011" condim="4" rgba="0.8 0.8 0.8 1"/>
        </default>
      </default>
      <default class="mcp"><joint axis="-1 0 0" range="-0.3 1.8"/></default>
      <default class="rot"><joint axis="0 0 1" range="-0.5 0.5"/></default>
      <default class="pip"><joint axis="-1 0 0" range="-0.3 1.7"/></default>
      <default class="dip"><joint axis="-1 0 0" range="-0.3 1.6"/></default>
    </default>
  </default>

  <worldbody>
    <body name="palm" childclass="leap" pos="0 0 0.3">
      <geom name="palm_visual" type="box" size="0.05 0.05 0.012" mass="0.35"/>
      <geom name="palm_collision" class="collide" type="box" size="0.045 0.045 0.006" pos="0 0 -0.006" mass="0.01"/>

      <body name="if_bs" pos="0.04 0.05 0">
        <joint name="if_mcp" class="mcp"/>
        <geom class="collide" type="capsule" fromto="0 0 0 0 0.012 0" size="0.01" mass="0.02"/>
        <body name="if_px" pos="0 0.012 0">
          <joint name="if_rot" class="rot"/>
          <geom class="collide" type="capsule" fromto="0 0 0 0 0.045 0" size="0.009" mass="0.04"/>
          <body name="if_md" pos="0 0.045 0">
            <joint name="if_pip" class="pip"/>
            <geom class="collide" type="capsule" fromto="0 0 0 0 0.035 0" size="0.0085" mass="0.03"/>
            <body name="if_ds" pos="0 0.035 0">
              <joint name="if_dip" class="dip"/>
              <geom class="collide" type="capsule" fromto="0 0 0 0 0.02 0" size="0.008" mass="0.015"/>
              <geom name="if_tip" class="tip" pos="0 0.026 -0.002" mass="0.01"/>
            </body>
          </body>
        </body>
      </body>

      <body name="mf_bs" pos="0 0.05 0">
        <joint name="mf_mcp" class="mcp"/>
        <geom class="collide" type="capsule" fromto="0 0 0 0 0.012 0" size="0.01" mass="0.02"/>
        <body name="mf_px" pos="0 0.012 0">
          <joint name="mf_rot" class="rot"/>
          <geom class="collide" type="capsule" fromto="0 0 0 0 0.045 0" size="0.009" mass="0.04"/>
          <body name="mf_md" pos="0 0.045 0">
            <joint name="mf_pip" class="pip"/>
            <geom class="collide" type="capsule" fromto="0 0 0 0 0.035 0" size="0.0085" mass="0.03"/>
            <body name="mf_ds" pos="0 0.035 0">
              <joint name="mf_dip" class="dip"/>
              <geom class="collide" type="capsule" fromto="0 0 0 0 0.02 0" size="0.008" mass="0.015"/>
              <geom name="mf_tip" class="tip" pos="0 0.026 -0.002" mass="0.01"/>
            </body>
          </body>
        </body>
      </body>

      <body name="rf_bs" pos="-0.04 0.05 0">
        <joint name="rf_mcp" class="mcp"/>
        <geom class="collide" type="capsule" fromto="0 0 0 0 0.012 0" size="0.01" mass="0.02"/>
        <body name="rf_px" pos="0 0.012 0">
          <joint name="rf_rot" class="rot"/>
          <geom class="collide" type="capsule" fromto="0 0 0 0 0.045 0" size="0.009" mass="0.04"/>
          <body name="rf_md" pos="0 0.045 0">
            <joint name="rf_pip" class="pip"/>
            <geom class="collide" type="capsule" fromto="0 0 0 0 0.035 0" size="0.0085" mass="0.03"/>
            <body name="rf_ds" pos="0 0.035 0">
              <joint name="rf_dip" class="dip"/>
              <geom class="collide" type="capsule" fromto="0 0 0 0 0.02 0" size="0.008" mass="0.015"/>
              <geom name="rf_tip" class="tip" pos="0 0.026 -0.002" mass="0.01"/>
            </body>
          </body>
        </body>
      </body>

      <body name="th_mp" pos="0 -0.035 0">
        <joint name="th_cmc" axis="0 0 1" range="-0.6 0.6"/>
        <geom class="collide" type="capsule" fromto="0 0 0 0 -0.012 0" size="0.011" mass="0.02"/>
        <body name="th_bs" pos="0 -0.012 0">
          <joint name="th_axl" axis="0 1 0" range="-0.8 0.8"/>
          <geom class="collide" type="capsule" fromto="0 0 0 0 -0.018 0" size="0.011" mass="0.03"/>
          <body name="th_px" pos="0 -0.018 0">
            <joint name="th_mcp" axis="1 0 0" range="-0.3 1.8"/>
            <geom class="collide" type="capsule" fromto="0 0 0 0 -0.045 0" size="0.0105" mass="0.04"/>
            <body name="th_ds" pos="0 -0.045 0">
              <joint name="th_ipl" axis="1 0 0" range="-0.3 1.6"/>
              <geom class="collide" type="capsule" fromto="0 0 0 0 -0.025 0" size="0.0095" mass="0.02"/>
              <geom name="th_tip" class="tip" pos="0 -0.031 -0.002" size="0.012" mass="0.01"/>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <contact>
    <exclude body1="th_mp" body2="th_px"/>
    <exclude body1="palm" body2="th_bs"/>
  </contact>

  <actuator>
    <general name="if_mcp" class="leap" joint="if_mcp" ctrlrange="-0.3 1.8" gainprm="16" biasprm="0 -16 -0.08" forcerange="-2.25 2.25"/>
    <general name="if_rot" class="leap" joint="if_rot" ctrlrange="-0.5 0.5"/>
    <general name="if_pip" class="leap" joint="if_pip" ctrlrange="-0.3 1.7"/>
    <general name="if_dip" class="leap" joint="if_dip" ctrlrange="-0.3 1.6" gainprm="6" biasprm="0 -6 -0.024" forcerange="-0.75 0.75"/>
    <general name="mf_mcp" class="leap" joint="mf_mcp" ctrlrange="-0.3 1.8" gainprm="16" biasprm="0 -16 -0.08" forcerange="-2.25 2.25"/>
    <general name="mf_rot" class="leap" joint="mf_rot" ctrlrange="-0.5 0.5"/>
    <general name="mf_pip" class="leap" joint="mf_pip" ctrlrange="-0.3 1.7"/>
    <general name="mf_dip" class="leap" joint="mf_dip" ctrlrange="-0.3 1.6" gainprm="6" biasprm="0 -6 -0.024" forcerange="-0.75 0.75"/>
    <general name="rf_mcp" class="leap" joint="rf_mcp" ctrlrange="-0.3 1.8" gainprm="16" biasprm="0 -16 -0.08" forcerange="-2.25 2.25"/>
    <general name="rf_rot" class="leap" joint="rf_rot" ctrlrange="-0.5 0.5"/>
    <general name="rf_pip" class="leap" joint="rf_pip" ctrlrange="-0.3 1.7"/>
    <general name="rf_dip" class="leap" joint="rf_dip" ctrlrange="-0.3 1.6" gainprm="6" biasprm="0 -6 -0.024" forcerange="-0.75 0.75"/>
    <general name="th_cmc" class="leap" joint="th_cmc" ctrlrange="-0.6 0.6" gainprm="20" biasprm="0 -20 -0.08" forcerange="-3 3"/>
    <general name="th_axl" class="leap" joint="th_axl" ctrlrange="-0.8 0.8"/>
    <general name="th_mcp" class="leap" joint="th_mcp" ctrlrange="-0.3 1.8" gainprm="24" biasprm="0 -24 -0.12" forcerange="-3.75 3.75"/>
    <general name="th_ipl" class="leap" joint="th_ipl" ctrlrange="-0.3 1.6" gainprm="12" biasprm="0 -12 -0.048" forcerange="-1.5 1.5"/>
  </actuator>
</mujoco>
