<?xml version="1.0"?>
<!-- tracker_node: the stereo ball tracker (stereo/*/image_raw, camera_info, left pose in;
     ball/position and ball/crossing out). Alone, beside a real stereo driver:
       ros2 launch ball_tracker tracker_node.launch.xml image_reliability:=best_effort
     Included by rpgpe_learner's basketball.launch.xml. -->
<launch>
  <arg name="image_reliability" default="reliable"
       description="the stereo images' and camera_info's subscriptions: reliable (lockstep simulation) | best_effort (a camera driver's sensor-data QoS; matches reliable publishers too)"/>
  <arg name="use_sim_time" default="false" description="stamps from /clock (true) or the wall clock"/>
  <node pkg="ball_tracker" exec="tracker_node" name="tracker_node" output="screen">
    <param name="ros.image_reliability" value="$(var image_reliability)"/>
    <param name="use_sim_time" value="$(var use_sim_time)"/>
  </node>
</launch>
