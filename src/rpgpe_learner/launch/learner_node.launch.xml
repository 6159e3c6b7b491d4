<?xml version="1.0"?>
<!-- learner_node: R-IW-PGPE over ROS (one trial at a time; records every episode to MCAP).
     Included by cartpole.launch.xml and basketball.launch.xml. -->
<launch>
  <arg name="task" default="cartpole" description="cartpole | basketball"/>
  <arg name="run_dir" description="output directory (summary.json, episodes/)"/>
  <arg name="method" default="riwpgpe" description="reinforce | pgpe | iwpgpe | riwpgpe | cmaes | model"/>
  <arg name="iterations" default="100" description="iterations of N trials (learner_node.yaml)"/>
  <arg name="seed" default="0" description="seed of the run"/>
  <arg name="record" default="true" description="write one rosbag2/MCAP bag per trial"/>
  <arg name="overrides" default="{}" description="JSON object of task parameters (rpgpe learn --set)"/>
  <arg name="resume" default="false" description="continue the run in run_dir from its episode bags"/>
  <arg name="mode" default="lockstep" description="lockstep (simulation) | realtime (hardware drivers)"/>
  <arg name="reset_sim" default="true" description="call sim/reset before each trial (false: no simulator)"/>
  <arg name="step_timeout" default="5.0" description="s without an awaited message before a trial is retried"/>
  <arg name="sensor_reliability" default="reliable" description="how the sensor streams (psmove/imu, the stereo images) are subscribed to for recording: reliable | best_effort"/>
  <arg name="heartbeat_lease" default="1.0" description="s without a node's heartbeat before it is reported hung and the run stops (>= 1)"/>
  <arg name="home_speed" default="0.0" description="rad/s of the homing trajectory before each trial (0: none; hardware: 0.5)"/>
  <arg name="home_settle" default="0.5" description="s held at home before a trial"/>
  <arg name="home_tolerance" default="0.05" description="rad from home still accepted after homing"/>
  <arg name="use_sim_time" default="false" description="stamps from /clock (true) or the wall clock"/>
  <node pkg="rpgpe_learner" exec="learner_node" name="learner_node" output="screen" on_exit="shutdown">
    <param name="task" value="$(var task)"/>
    <param name="run_dir" value="$(var run_dir)" type="str"/>
    <param name="method" value="$(var method)"/>
    <param name="iterations" value="$(var iterations)"/>
    <param name="seed" value="$(var seed)"/>
    <param name="record" value="$(var record)"/>
    <param name="overrides" value="$(var overrides)" type="str"/>
    <param name="resume" value="$(var resume)"/>
    <param name="ros.mode" value="$(var mode)"/>
    <param name="ros.reset_sim" value="$(var reset_sim)"/>
    <param name="ros.step_timeout" value="$(var step_timeout)"/>
    <param name="ros.sensor_reliability" value="$(var sensor_reliability)"/>
    <param name="ros.heartbeat_lease" value="$(var heartbeat_lease)"/>
    <param name="ros.home_speed" value="$(var home_speed)"/>
    <param name="ros.home_settle" value="$(var home_settle)"/>
    <param name="ros.home_tolerance" value="$(var home_tolerance)"/>
    <param name="use_sim_time" value="$(var use_sim_time)"/>
  </node>
</launch>
