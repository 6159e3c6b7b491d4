<?xml version="1.0"?>
<!-- bridge_node: the PS Move's gyro (psmove/imu) drives the virtual cart-pole
     (cartpole/joint_states). Alone, beside a real PS Move driver:
       ros2 launch psmove_bridge bridge_node.launch.xml qos_depth:=10 imu_reliability:=best_effort
     Included by rpgpe_learner's cartpole.launch.xml. -->
<launch>
  <arg name="qos_depth" default="1000"
       description="depth of psmove/imu and cartpole/joint_states (bridge_node's default: a 500 Hz stream without drops)"/>
  <arg name="imu_reliability" default="reliable"
       description="psmove/imu's subscription: reliable (lockstep simulation) | best_effort (a PS Move driver's sensor-data QoS; matches reliable publishers too)"/>
  <arg name="use_sim_time" default="false" description="stamps from /clock (true) or the wall clock"/>
  <node pkg="psmove_bridge" exec="bridge_node" name="bridge_node" output="screen">
    <param name="ros.qos_depth" value="$(var qos_depth)"/>
    <param name="ros.imu_reliability" value="$(var imu_reliability)"/>
    <param name="use_sim_time" value="$(var use_sim_time)"/>
  </node>
</launch>
