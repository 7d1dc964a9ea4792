<!--
  Unitree A1: a second description, written by hand for the agile project, independent of
  the generator in robot/a1.py. It is what the robot option of `agile evaluate` is tested
  with, and the README's example of that option.

  Same public figures for masses and inertias (../shared/reference/a1_facts.md), but the
  modelling choices a description made elsewhere would make, not the training model's:
  - collision shapes after Unitree's URDF: a 0.267 x 0.194 x 0.114 m trunk box with rounded
    front and rear ends, hip cylinders r 0.046, thigh boxes 0.2 x 0.0245 x 0.034, calf boxes
    0.2 x 0.016 x 0.016, and the foot sphere (r 0.02) inside the calf body;
  - joint damping 2 N m s/rad (abduction 1), friction loss 0.2 N m, armature 0.01, as listed
    for the Menagerie model; the training model has damping 0.1 and no friction loss;
  - elliptic friction cones with impratio 100, condim 6 feet with a softer contact, 2 ms steps;
  - joints named FR_hip_joint etc. and the legs written left before right (FL, FR, RL, RR):
    the loader matches joints by name and orders the legs itself;
  - position actuators with kp 100 and a "home" keyframe, which the loader replaces by the
    controller's drive and drops.
-->
<mujoco model="a1_independent">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" cone="elliptic" impratio="100"/>

  <default>
    <default class="a1">
      <joint damping="2" armature="0.01" frictionloss="0.2"/>
      <position kp="100" forcerange="-33.5 33.5"/>
      <default class="abduction">
        <joint axis="1 0 0" damping="1" range="-0.802851 0.802851"/>
      </default>
      <default class="thigh">
        <joint axis="0 1 0" range="-1.0472 4.18879"/>
      </default>
      <default class="knee">
        <joint axis="0 1 0" range="-2.69653 -0.916298"/>
      </default>
      <default class="shape">
        <geom group="3" contype="1" conaffinity="0" condim="3"/>
        <default class="foot">
          <geom type="sphere" size="0.02" condim="6" friction="0.8 0.02 0.01" solimp="0.015 1 0.031"/>
        </default>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="trunk" pos="0 0 0.3" childclass="a1">
      <freejoint/>
      <inertial pos="0 0.0041 -0.0005" mass="4.713"
                fullinertia="0.0158533 0.0377999 0.0456542 -3.66e-05 -6.11e-05 -2.75e-05"/>
      <geom class="shape" type="box" size="0.1335 0.097 0.057"/>
      <geom class="shape" type="cylinder" size="0.057 0.097" pos="0.1335 0 0" zaxis="0 1 0"/>
      <geom class="shape" type="cylinder" size="0.057 0.097" pos="-0.1335 0 0" zaxis="0 1 0"/>

      <body name="FL_hip" pos="0.183 0.047 0">
        <inertial pos="-0.003311 0.000635 3.1e-05" mass="0.696" diaginertia="0.000807752 0.00055293 0.000468983"/>
        <joint name="FL_hip_joint" class="abduction"/>
        <geom class="shape" type="cylinder" size="0.046 0.02" pos="0 0.055 0" zaxis="0 1 0"/>
        <body name="FL_thigh" pos="0 0.08505 0">
          <inertial pos="-0.003237 -0.022327 -0.027326" mass="1.013" diaginertia="0.00555739 0.00513936 0.00133944"/>
          <joint name="FL_thigh_joint" class="thigh"/>
          <geom class="shape" type="box" size="0.1 0.01225 0.017" pos="0 0 -0.1" zaxis="1 0 0"/>
          <body name="FL_calf" pos="0 0 -0.2">
            <inertial pos="0.00472659 0 -0.131975" mass="0.226" diaginertia="0.00340344 0.00339393 3.54834e-05"/>
            <joint name="FL_calf_joint" class="knee"/>
            <geom class="shape" type="box" size="0.1 0.008 0.008" pos="0 0 -0.1" zaxis="1 0 0"/>
            <geom name="FL" class="foot" pos="0 0 -0.2"/>
          </body>
        </body>
      </body>

      <body name="FR_hip" pos="0.183 -0.047 0">
        <inertial pos="-0.003311 -0.000635 3.1e-05" mass="0.696" diaginertia="0.000807752 0.00055293 0.000468983"/>
        <joint name="FR_hip_joint" class="abduction"/>
        <geom class="shape" type="cylinder" size="0.046 0.02" pos="0 -0.055 0" zaxis="0 1 0"/>
        <body name="FR_thigh" pos="0 -0.08505 0">
          <inertial pos="-0.003237 0.022327 -0.027326" mass="1.013" diaginertia="0.00555739 0.00513936 0.00133944"/>
          <joint name="FR_thigh_joint" class="thigh"/>
          <geom class="shape" type="box" size="0.1 0.01225 0.017" pos="0 0 -0.1" zaxis="1 0 0"/>
          <body name="FR_calf" pos="0 0 -0.2">
            <inertial pos="0.00472659 0 -0.131975" mass="0.226" diaginertia="0.00340344 0.00339393 3.54834e-05"/>
            <joint name="FR_calf_joint" class="knee"/>
            <geom class="shape" type="box" size="0.1 0.008 0.008" pos="0 0 -0.1" zaxis="1 0 0"/>
            <geom name="FR" class="foot" pos="0 0 -0.2"/>
          </body>
        </body>
      </body>

      <body name="RL_hip" pos="-0.183 0.047 0">
        <inertial pos="0.003311 0.000635 3.1e-05" mass="0.696" diaginertia="0.000807752 0.00055293 0.000468983"/>
        <joint name="RL_hip_joint" class="abduction"/>
        <geom class="shape" type="cylinder" size="0.046 0.02" pos="0 0.055 0" zaxis="0 1 0"/>
        <body name="RL_thigh" pos="0 0.08505 0">
          <inertial pos="-0.003237 -0.022327 -0.027326" mass="1.013" diaginertia="0.00555739 0.00513936 0.00133944"/>
          <joint name="RL_thigh_joint" class="thigh"/>
          <geom class="shape" type="box" size="0.1 0.01225 0.017" pos="0 0 -0.1" zaxis="1 0 0"/>
          <body name="RL_calf" pos="0 0 -0.2">
            <inertial pos="0.00472659 0 -0.131975" mass="0.226" diaginertia="0.00340344 0.00339393 3.54834e-05"/>
            <joint name="RL_calf_joint" class="knee"/>
            <geom class="shape" type="box" size="0.1 0.008 0.008" pos="0 0 -0.1" zaxis="1 0 0"/>
            <geom name="RL" class="foot" pos="0 0 -0.2"/>
          </body>
        </body>
      </body>

      <body name="RR_hip" pos="-0.183 -0.047 0">
        <inertial pos="0.003311 -0.000635 3.1e-05" mass="0.696" diaginertia="0.000807752 0.00055293 0.000468983"/>
        <joint name="RR_hip_joint" class="abduction"/>
        <geom class="shape" type="cylinder" size="0.046 0.02" pos="0 -0.055 0" zaxis="0 1 0"/>
        <body name="RR_thigh" pos="0 -0.08505 0">
          <inertial pos="-0.003237 0.022327 -0.027326" mass="1.013" diaginertia="0.00555739 0.00513936 0.00133944"/>
          <joint name="RR_thigh_joint" class="thigh"/>
          <geom class="shape" type="box" size="0.1 0.01225 0.017" pos="0 0 -0.1" zaxis="1 0 0"/>
          <body name="RR_calf" pos="0 0 -0.2">
            <inertial pos="0.00472659 0 -0.131975" mass="0.226" diaginertia="0.00340344 0.00339393 3.54834e-05"/>
            <joint name="RR_calf_joint" class="knee"/>
            <geom class="shape" type="box" size="0.1 0.008 0.008" pos="0 0 -0.1" zaxis="1 0 0"/>
            <geom name="RR" class="foot" pos="0 0 -0.2"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <position class="a1" name="FL_hip" joint="FL_hip_joint"/>
    <position class="a1" name="FL_thigh" joint="FL_thigh_joint"/>
    <position class="a1" name="FL_calf" joint="FL_calf_joint"/>
    <position class="a1" name="FR_hip" joint="FR_hip_joint"/>
    <position class="a1" name="FR_thigh" joint="FR_thigh_joint"/>
    <position class="a1" name="FR_calf" joint="FR_calf_joint"/>
    <position class="a1" name="RL_hip" joint="RL_hip_joint"/>
    <position class="a1" name="RL_thigh" joint="RL_thigh_joint"/>
    <position class="a1" name="RL_calf" joint="RL_calf_joint"/>
    <position class="a1" name="RR_hip" joint="RR_hip_joint"/>
    <position class="a1" name="RR_thigh" joint="RR_thigh_joint"/>
    <position class="a1" name="RR_calf" joint="RR_calf_joint"/>
  </actuator>

  <keyframe>
    <key name="home" qpos="0 0 0.27 1 0 0 0  0 0.9 -1.8  0 0.9 -1.8  0 0.9 -1.8  0 0.9 -1.8"
         ctrl="0 0.9 -1.8  0 0.9 -1.8  0 0.9 -1.8  0 0.9 -1.8"/>
  </keyframe>
</mujoco>
