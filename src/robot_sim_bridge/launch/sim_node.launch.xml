<?xml version="1.0"?>
<!-- sim_node: the simulated CB-i humanoid with its joint PD controller (MuJoCo), speaking the
     robot's topics (docs/ros_protocol.md). Alone:
       ros2 launch robot_sim_bridge sim_node.launch.xml scene:=basketball
     Included by rpgpe_learner's cartpole.launch.xml and basketball.launch.xml, which
     rpgpe learn over ROS (transport "ros") reads itself (rpgpe_learner/launch_xml.py). -->
<launch>
  <arg name="scene" default="cartpole" description="cartpole | basketball: the MJCF scene"/>
  <arg name="mode" default="lockstep"
       description="lockstep: one control step per command (the learner drives it) | realtime: 500 Hz by the wall clock"/>
  <arg name="qos_depth" default="1"
       description="depth of the per-step topics (sim_node's default; the basketball's free-running throw keeps 2000)"/>
  <arg name="use_sim_time" default="false"
       description="its own log times from its /clock (its timers run on the steady clock either way)"/>
  <node pkg="robot_sim_bridge" exec="sim_node" name="sim_node" output="screen">
    <param name="use_sim_time" value="$(var use_sim_time)"/>
    <param name="scene" value="$(var scene)"/>
    <param name="ros.mode" value="$(var mode)"/>
    <param name="ros.qos_depth" value="$(var qos_depth)"/>
  </node>
</launch>
