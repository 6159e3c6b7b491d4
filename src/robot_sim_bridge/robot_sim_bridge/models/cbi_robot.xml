<!--
  CB-i upper body (fixed pelvis, torso yaw, two 7-DOF arms), sized and weighted like a
  1.55 m / 90 kg human.  Every number is explained in docs/robot_model.md.

  World: z up, the robot faces +y, its right side is +x.  Zero posture: arms hanging,
  palms facing the body (thumbs forward).  Positive joint angles, both arms alike:
    shoulder_pitch + = flexion (arm forward/up)    shoulder_roll + = abduction (arm out)
    shoulder_yaw   + = internal rotation           elbow          + = flexion
    wrist_yaw      + = pronation                   wrist_pitch    + = flexion (to the palm)
    wrist_roll     + = radial deviation (towards the thumb)
  The left arm mirrors the right arm's axes so the signs mean the same motion on both sides.

  Actuators: one per joint, the Table-2 PD controller written as a MuJoCo "general"
  actuator: force = ctrl - kp*q - kd*qdot, with ctrl = kp*q_des + kd*qdot_des set by
  robot_sim_bridge.sim; forcerange = the torque limit.  The kp/kd in biasprm are the
  defaults (sim.py may override them).  This file is included by the scene files.
-->
<mujoco model="cbi_robot">
  <compiler angle="radian" autolimits="true" inertiafromgeom="false" fusestatic="true"/>
  <option timestep="0.002" integrator="implicitfast">
    <flag energy="disable"/>
  </option>
  <visual>
    <quality shadowsize="0" offsamples="0" numslices="16" numstacks="12"/>
    <global offwidth="640" offheight="480"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.5 0.5 0.5" specular="0.1 0.1 0.1"/>
  </visual>

  <default>
    <default class="robot">
      <joint type="hinge" limited="true" damping="0.1" armature="0.01"/>
      <!-- Robot geoms collide with nothing (no self-collision; see docs). -->
      <geom contype="0" conaffinity="0" rgba="0.75 0.75 0.78 1" group="1"/>
      <general gaintype="fixed" biastype="affine" gainprm="1" ctrllimited="false"
               forcelimited="true"/>
      <default class="shoulder">
        <joint armature="0.02"/>
      </default>
      <default class="wrist">
        <joint armature="0.005" damping="0.02"/>
      </default>
      <!-- The cup of the right hand: collides with the ball (ball conaffinity has bit 2). -->
      <default class="cup">
        <geom contype="2" conaffinity="0" rgba="0.35 0.35 0.4 1" friction="1.0 0.005 0.0001"
              solref="0.004 1" solimp="0.95 0.99 0.001"/>
      </default>
    </default>
  </default>

  <worldbody>
    <!-- fixed pelvis (lower trunk) on a stand; waist (torso yaw axis) at z = 0.93 m -->
    <body name="pelvis" pos="0 0 0.93" childclass="robot">
      <inertial pos="0 0 -0.05" mass="12.78" diaginertia="0.12 0.10 0.12"/>
      <geom name="pelvis" type="box" size="0.15 0.10 0.07" pos="0 0 -0.06"/>
      <geom name="stand" type="cylinder" size="0.04 0.43" pos="0 0 -0.5" rgba="0.3 0.3 0.3 1"/>
      <body name="torso">
        <joint name="torso_yaw" axis="0 0 1" range="-0.7854 0.7854" armature="0.05" damping="0.5"/>
        <!-- thorax + abdomen + head/neck: 0.436 x 90 kg; box 0.36 x 0.22 x 0.60 m -->
        <inertial pos="0 0 0.29" mass="39.24" diaginertia="1.3355 1.6010 0.5821"/>
        <geom name="torso" type="box" size="0.15 0.10 0.22" pos="0 0 0.22"/>
        <geom name="chest" type="capsule" fromto="-0.16 0 0.33 0.16 0 0.33" size="0.06"/>
        <geom name="neck" type="capsule" fromto="0 0 0.40 0 0 0.46" size="0.045"/>
        <geom name="head" type="sphere" size="0.10" pos="0 0.01 0.56" rgba="0.8 0.8 0.82 1"/>

        <!-- ======================= LEFT ARM (-x) ======================= -->
        <body name="l_upper_arm" pos="-0.18 0 0.34">
          <joint name="l_shoulder_pitch" class="shoulder" axis="1 0 0" range="-1.0472 3.1416"/>
          <joint name="l_shoulder_roll" class="shoulder" axis="0 1 0" range="-0.5236 3.1416"/>
          <joint name="l_shoulder_yaw" class="shoulder" axis="0 0 -1" range="-1.5708 1.2217"/>
          <inertial pos="0 0 -0.1264" mass="2.52" diaginertia="0.02197 0.02197 0.00549"/>
          <geom name="l_upper_arm" type="capsule" fromto="0 0 0 0 0 -0.29" size="0.045"/>
          <body name="l_forearm" pos="0 0 -0.29">
            <joint name="l_elbow" axis="1 0 0" range="0 2.618"/>
            <inertial pos="0 0 -0.0989" mass="1.44" diaginertia="0.00699 0.00699 0.00175"/>
            <geom name="l_forearm" type="capsule" fromto="0 0 0 0 0 -0.23" size="0.035"/>
            <body name="l_hand" pos="0 0 -0.23">
              <joint name="l_wrist_yaw" class="wrist" axis="0 0 -1" range="-1.3963 1.3963"/>
              <joint name="l_wrist_pitch" class="wrist" axis="0 -1 0" range="-1.2217 1.3963"/>
              <joint name="l_wrist_roll" class="wrist" axis="1 0 0" range="-0.5236 0.3491"/>
              <inertial pos="0 0 -0.086" mass="0.54" diaginertia="0.00138 0.00138 0.00034"/>
              <geom name="l_hand" type="box" size="0.025 0.045 0.06" pos="0 0 -0.07"/>
              <!-- PS Move (145 g, 200 mm x 46 mm) held rigidly in a fist grip: its long axis
                   along the thumb (+y of the hand), the button face towards the wrist (+z). -->
              <body name="psmove" pos="0.02 0.03 -0.09">
                <inertial pos="0 0 0" mass="0.145" diaginertia="0.0000384 0.0005025 0.0005025"
                          quat="0.7071068 0 0 0.7071068"/>
                <geom name="psmove_body" type="cylinder" fromto="0 -0.1 0 0 0.0775 0" size="0.023"
                      rgba="0.1 0.1 0.12 1"/>
                <geom name="psmove_sphere" type="sphere" size="0.0225" pos="0 0.0775 0"
                      rgba="0.9 0.2 0.9 1"/>
                <!-- gyro frame: x = long axis towards the sphere, z = button face normal,
                     y = z cross x.  "pitch" = rotation about y. -->
                <site name="psmove_imu" pos="0 0 0" xyaxes="0 1 0 -1 0 0" size="0.008"
                      rgba="0 1 0 1" group="4"/>
              </body>
            </body>
          </body>
        </body>
        <!-- ======================= RIGHT ARM (+x) ======================= -->
        <body name="r_upper_arm" pos="0.18 0 0.34">
          <joint name="r_shoulder_pitch" class="shoulder" axis="1 0 0" range="-1.0472 3.1416"/>
          <joint name="r_shoulder_roll" class="shoulder" axis="0 -1 0" range="-0.5236 3.1416"/>
          <joint name="r_shoulder_yaw" class="shoulder" axis="0 0 1" range="-1.5708 1.2217"/>
          <inertial pos="0 0 -0.1264" mass="2.52" diaginertia="0.02197 0.02197 0.00549"/>
          <geom name="r_upper_arm" type="capsule" fromto="0 0 0 0 0 -0.29" size="0.045"/>
          <body name="r_forearm" pos="0 0 -0.29">
            <joint name="r_elbow" axis="1 0 0" range="0 2.618"/>
            <inertial pos="0 0 -0.0989" mass="1.44" diaginertia="0.00699 0.00699 0.00175"/>
            <geom name="r_forearm" type="capsule" fromto="0 0 0 0 0 -0.23" size="0.035"/>
            <body name="r_hand" pos="0 0 -0.23">
              <joint name="r_wrist_yaw" class="wrist" axis="0 0 1" range="-1.3963 1.3963"/>
              <joint name="r_wrist_pitch" class="wrist" axis="0 1 0" range="-1.2217 1.3963"/>
              <joint name="r_wrist_roll" class="wrist" axis="1 0 0" range="-0.5236 0.3491"/>
              <inertial pos="0 0 -0.086" mass="0.54" diaginertia="0.00138 0.00138 0.00034"/>
              <!-- palm faces -x (medially) in the zero posture; the cup opens towards -x -->
              <geom name="r_palm" class="cup" type="box" size="0.012 0.05 0.08" pos="-0.012 0 -0.09"/>
              <geom name="r_rim_proximal" class="cup" type="capsule" size="0.012"
                    fromto="-0.045 -0.06 -0.03 -0.045 0.06 -0.03"/>
              <geom name="r_rim_distal" class="cup" type="capsule" size="0.012"
                    fromto="-0.045 -0.06 -0.15 -0.045 0.06 -0.15"/>
              <geom name="r_rim_thumb" class="cup" type="capsule" size="0.012"
                    fromto="-0.045 0.06 -0.03 -0.045 0.06 -0.15"/>
              <geom name="r_rim_little" class="cup" type="capsule" size="0.012"
                    fromto="-0.045 -0.06 -0.03 -0.045 -0.06 -0.15"/>
              <!-- where the ball centre sits in the cup (used to place the ball at reset) -->
              <site name="r_cup_seat" pos="-0.151 0 -0.09" size="0.01" rgba="1 0 0 0.3" group="4"/>
            </body>
          </body>
        </body>

      </body>
    </body>
  </worldbody>

  <actuator>
    <!-- biasprm = "0 -kp -kd" (defaults, see docs/robot_model.md); forcerange = torque limit -->
    <general class="robot" name="torso_yaw" joint="torso_yaw" biasprm="0 -2000 -120" forcerange="-150 150"/>
    <general class="robot" name="l_shoulder_pitch" joint="l_shoulder_pitch" biasprm="0 -600 -30" forcerange="-100 100"/>
    <general class="robot" name="l_shoulder_roll" joint="l_shoulder_roll" biasprm="0 -600 -30" forcerange="-100 100"/>
    <general class="robot" name="l_shoulder_yaw" joint="l_shoulder_yaw" biasprm="0 -200 -8" forcerange="-50 50"/>
    <general class="robot" name="l_elbow" joint="l_elbow" biasprm="0 -300 -12" forcerange="-70 70"/>
    <general class="robot" name="l_wrist_yaw" joint="l_wrist_yaw" biasprm="0 -30 -1" forcerange="-15 15"/>
    <general class="robot" name="l_wrist_pitch" joint="l_wrist_pitch" biasprm="0 -40 -1.2" forcerange="-15 15"/>
    <general class="robot" name="l_wrist_roll" joint="l_wrist_roll" biasprm="0 -40 -1.2" forcerange="-15 15"/>
    <general class="robot" name="r_shoulder_pitch" joint="r_shoulder_pitch" biasprm="0 -600 -30" forcerange="-100 100"/>
    <general class="robot" name="r_shoulder_roll" joint="r_shoulder_roll" biasprm="0 -600 -30" forcerange="-100 100"/>
    <general class="robot" name="r_shoulder_yaw" joint="r_shoulder_yaw" biasprm="0 -200 -8" forcerange="-50 50"/>
    <general class="robot" name="r_elbow" joint="r_elbow" biasprm="0 -300 -12" forcerange="-70 70"/>
    <general class="robot" name="r_wrist_yaw" joint="r_wrist_yaw" biasprm="0 -30 -1" forcerange="-15 15"/>
    <general class="robot" name="r_wrist_pitch" joint="r_wrist_pitch" biasprm="0 -40 -1.2" forcerange="-15 15"/>
    <general class="robot" name="r_wrist_roll" joint="r_wrist_roll" biasprm="0 -40 -1.2" forcerange="-15 15"/>
  </actuator>

  <sensor>
    <gyro name="psmove_gyro" site="psmove_imu"/>
  </sensor>
</mujoco>
