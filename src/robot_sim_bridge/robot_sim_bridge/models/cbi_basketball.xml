<!-- Basketball scene (Sugimoto et al. 2016, Fig. 9): the CB-i upper body, a 0.5 kg /
     0.11 m ball resting by contact in the cupped right hand, a visual-only goal ring at
     (0, 2) 0.9 m high (radius 0.23 m), a floor, and a rectified stereo pair on the robot's
     right side looking along -x so the whole flight is in view of both cameras.
     Collision bits: ball contype 1 / conaffinity 3, cup contype 2 / conaffinity 0,
     floor contype 1 / conaffinity 0: the ball touches the cup and the floor, nothing else
     touches anything.  The ball's body comes after the robot so qpos[:15] are the joints. -->
<mujoco model="cbi_basketball">
  <include file="cbi_robot.xml"/>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.55 0.55 0.55" rgb2="0.45 0.45 0.45"
             width="256" height="256"/>
    <material name="floor" texture="grid" texrepeat="8 8"/>
  </asset>
  <worldbody>
    <light name="key" pos="1.5 -1.0 3.0" dir="-0.4 0.4 -1" castshadow="false" diffuse="0.8 0.8 0.8"/>
    <light name="fill" pos="-1.5 2.0 3.0" dir="0.3 -0.3 -1" castshadow="false" diffuse="0.4 0.4 0.4"/>
    <geom name="floor" type="plane" size="5 5 0.1" material="floor" contype="1" conaffinity="0"/>

    <!-- the ball: hollow-shell inertia 2/3 m r^2; placed in the cup by sim.py at reset -->
    <body name="ball" pos="0.3 0.4 1.2">
      <freejoint name="ball"/>
      <inertial pos="0 0 0" mass="0.5" diaginertia="0.0040333 0.0040333 0.0040333"/>
      <geom name="ball" type="sphere" size="0.11" rgba="1 0.45 0.0 1" contype="1" conaffinity="3"
            friction="1.0 0.005 0.0001" solref="0.004 1" solimp="0.95 0.99 0.001"/>
    </body>

    <!-- goal: ring of radius 0.23 m (inner radius of an 18-inch hoop) at (0, 2, 0.9),
         16 capsules, visual only -->
    <body name="goal" pos="0 2 0.9">
      <site name="goal_centre" pos="0 0 0" size="0.01" rgba="1 0 0 1" group="4"/>
      <geom name="goal_ring_00" type="capsule" fromto="0.2300 0.0000 0 0.2125 0.0880 0" size="0.008" contype="0" conaffinity="0" rgba="0.9 0.1 0.1 1"/>
      <geom name="goal_ring_01" type="capsule" fromto="0.2125 0.0880 0 0.1626 0.1626 0" size="0.008" contype="0" conaffinity="0" rgba="0.9 0.1 0.1 1"/>
      <geom name="goal_ring_02" type="capsule" fromto="0.1626 0.1626 0 0.0880 0.2125 0" size="0.008" contype="0" conaffinity="0" rgba="0.9 0.1 0.1 1"/>
      <geom name="goal_ring_03" type="capsule" fromto="0.0880 0.2125 0 0.0000 0.2300 0" size="0.008" contype="0" conaffinity="0" rgba="0.9 0.1 0.1 1"/>
      <geom name="goal_ring_04" type="capsule" fromto="0.0000 0.2300 0 -0.0880 0.2125 0" size="0.008" contype="0" conaffinity="0" rgba="0.9 0.1 0.1 1"/>
      <geom name="goal_ring_05" type="capsule" fromto="-0.0880 0.2125 0 -0.1626 0.1626 0" size="0.008" contype="0" conaffinity="0" rgba="0.9 0.1 0.1 1"/>
      <geom name="goal_ring_06" type="capsule" fromto="-0.1626 0.1626 0 -0.2125 0.0880 0" size="0.008" contype="0" conaffinity="0" rgba="0.9 0.1 0.1 1"/>
      <geom name="goal_ring_07" type="capsule" fromto="-0.2125 0.0880 0 -0.2300 0.0000 0" size="0.008" contype="0" conaffinity="0" rgba="0.9 0.1 0.1 1"/>
      <geom name="goal_ring_08" type="capsule" fromto="-0.2300 0.0000 0 -0.2125 -0.0880 0" size="0.008" contype="0" conaffinity="0" rgba="0.9 0.1 0.1 1"/>
      <geom name="goal_ring_09" type="capsule" fromto="-0.2125 -0.0880 0 -0.1626 -0.1626 0" size="0.008" contype="0" conaffinity="0" rgba="0.9 0.1 0.1 1"/>
      <geom name="goal_ring_10" type="capsule" fromto="-0.1626 -0.1626 0 -0.0880 -0.2125 0" size="0.008" contype="0" conaffinity="0" rgba="0.9 0.1 0.1 1"/>
      <geom name="goal_ring_11" type="capsule" fromto="-0.0880 -0.2125 0 0.0000 -0.2300 0" size="0.008" contype="0" conaffinity="0" rgba="0.9 0.1 0.1 1"/>
      <geom name="goal_ring_12" type="capsule" fromto="0.0000 -0.2300 0 0.0880 -0.2125 0" size="0.008" contype="0" conaffinity="0" rgba="0.9 0.1 0.1 1"/>
      <geom name="goal_ring_13" type="capsule" fromto="0.0880 -0.2125 0 0.1626 -0.1626 0" size="0.008" contype="0" conaffinity="0" rgba="0.9 0.1 0.1 1"/>
      <geom name="goal_ring_14" type="capsule" fromto="0.1626 -0.1626 0 0.2125 -0.0880 0" size="0.008" contype="0" conaffinity="0" rgba="0.9 0.1 0.1 1"/>
      <geom name="goal_ring_15" type="capsule" fromto="0.2125 -0.0880 0 0.2300 0.0000 0" size="0.008" contype="0" conaffinity="0" rgba="0.9 0.1 0.1 1"/>
      <geom name="goal_post" type="cylinder" fromto="0 0.26 -0.9 0 0.26 -0.02" size="0.02" contype="0" conaffinity="0" rgba="0.4 0.4 0.4 1"/>
    </body>

    <!-- stereo pair: parallel optical axes along -x, image x (camera x) = world +y, so the
         right camera sits 0.30 m along +y of the left one; fovy 45 deg -->
    <camera name="stereo_left" pos="2.7 0.95 1.35" xyaxes="0 1 0 0 0 1" fovy="45"/>
    <camera name="stereo_right" pos="2.7 1.25 1.35" xyaxes="0 1 0 0 0 1" fovy="45"/>
  </worldbody>
</mujoco>
