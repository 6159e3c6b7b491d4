<?xml version="1.0"?>
<!-- tracker_node: the stereo ball tracker (stereo/*/image_raw, camera_info, left pose in;
     ball/position and ball/crossing out). Alone, beside a real stereo driver:
       ros2 launch ball_tracker tracker_node.launch.xml
     Included by rpgpe_learner's basketball.launch.xml. -->
<launch>
  <arg name="use_sim_time" default="false" description="stamps from /clock (true) or the wall clock"/>
  <node pkg="ball_tracker" exec="tracker_node" name="tracker_node" output="screen">
    <param name="use_sim_time" value="$(var use_sim_time)"/>
  </node>
</launch>
