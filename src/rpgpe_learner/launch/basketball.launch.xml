<?xml version="1.0"?>
<!-- The whole system of the basketball shot with the 7-DOF right arm, scored by the stereo ball tracker.
     On a ROS 2 install:
       ros2 launch rpgpe_learner basketball.launch.xml run_dir:=/tmp/run
     With the hardware drivers instead of the simulator (config/hardware.yaml):
       ros2 launch rpgpe_learner basketball.launch.xml run_dir:=/tmp/run sim:=false mode:=realtime use_sim_time:=false reset_sim:=false step_timeout:=0.5 sensor_reliability:=best_effort home_speed:=0.5
     rpgpe learn over ROS (transport "ros") reads this file itself (rpgpe_learner/launch_xml.py) and
     starts the same nodes with the same parameters under its supervisor. -->
<launch>
  <arg name="run_dir" description="output directory (summary.json, episodes/)"/>
  <arg name="method" default="riwpgpe" description="reinforce | pgpe | iwpgpe | riwpgpe | cmaes"/>
  <arg name="iterations" default="100" description="iterations of N trials"/>
  <arg name="seed" default="0" description="seed of the run"/>
  <arg name="record" default="true" description="write one rosbag2/MCAP bag per trial"/>
  <arg name="overrides" default="{}" description="JSON object of task parameters (rpgpe learn --set)"/>
  <arg name="resume" default="false" description="continue the run in run_dir from its episode bags"/>
  <arg name="sim" default="true" description="start sim_node (false: the hardware drivers' topics)"/>
  <arg name="mode" default="lockstep" description="lockstep (simulation) | realtime (hardware drivers)"/>
  <arg name="reset_sim" default="true" description="the learner calls sim/reset before each trial"/>
  <arg name="step_timeout" default="5.0" description="s without an awaited message before a trial is retried"/>
  <arg name="use_sim_time" default="true" description="every node on sim_node's /clock (lockstep); false with mode:=realtime (the drivers' wall clock)"/>
  <arg name="sensor_reliability" default="reliable" description="how tracker_node and the learner subscribe to the stereo images: reliable (simulation) | best_effort (a camera driver's QoS; hardware.yaml)"/>
  <arg name="heartbeat_lease" default="1.0" description="s without a node's heartbeat before it is reported hung and the run stops (>= 1; hardware.yaml)"/>
  <arg name="home_speed" default="0.0" description="rad/s of the learner's homing trajectory before each trial (0: none, sim/reset homes the simulator; hardware.yaml: 0.5)"/>
  <arg name="home_settle" default="0.5" description="s held at home before a trial (hardware.yaml)"/>
  <arg name="home_tolerance" default="0.05" description="rad from home still accepted after homing (hardware.yaml)"/>
  <include file="$(find-pkg-share robot_sim_bridge)/launch/sim_node.launch.xml" if="$(var sim)">
    <arg name="scene" value="basketball"/>
    <arg name="mode" value="$(var mode)"/>
    <arg name="qos_depth" value="2000"/>
    <arg name="use_sim_time" value="$(var use_sim_time)"/>
  </include>
  <include file="$(find-pkg-share ball_tracker)/launch/tracker_node.launch.xml">
    <arg name="image_reliability" value="$(var sensor_reliability)"/>
    <arg name="use_sim_time" value="$(var use_sim_time)"/>
  </include>
  <include file="$(find-pkg-share rpgpe_learner)/launch/learner_node.launch.xml">
    <arg name="task" value="basketball"/>
    <arg name="run_dir" value="$(var run_dir)"/>
    <arg name="method" value="$(var method)"/>
    <arg name="iterations" value="$(var iterations)"/>
    <arg name="seed" value="$(var seed)"/>
    <arg name="record" value="$(var record)"/>
    <arg name="overrides" value="$(var overrides)"/>
    <arg name="resume" value="$(var resume)"/>
    <arg name="mode" value="$(var mode)"/>
    <arg name="reset_sim" value="$(var reset_sim)"/>
    <arg name="step_timeout" value="$(var step_timeout)"/>
    <arg name="sensor_reliability" value="$(var sensor_reliability)"/>
    <arg name="heartbeat_lease" value="$(var heartbeat_lease)"/>
    <arg name="home_speed" value="$(var home_speed)"/>
    <arg name="home_settle" value="$(var home_settle)"/>
    <arg name="home_tolerance" value="$(var home_tolerance)"/>
    <arg name="use_sim_time" value="$(var use_sim_time)"/>
  </include>
</launch>
