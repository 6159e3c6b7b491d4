<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>rpgpe_learner</name>
  <version>0.1.0</version>
  <description>Recursive importance-weighted PGPE learner (R-IW-PGPE), its policies, runner and learner node.</description>
  <maintainer email="maintainers@rpgpe.dev">rpgpe maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rpgpe_common</exec_depend>
  <exec_depend>robot_sim_bridge</exec_depend>
  <exec_depend>psmove_bridge</exec_depend>
  <exec_depend>ball_tracker</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-pil</exec_depend>
  <exec_depend>python3-mujoco-pip</exec_depend>
  <exec_depend>python3-rosbags-pip</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <!-- no rosdep key in rosdistro for these (pip install -r requirements.txt pins them):
       mcap and mcap_ros2 (mcap, mcap-ros2-support), zstandard, cma, foxglove (foxglove-sdk),
       imageio_ffmpeg (imageio-ffmpeg), threadpoolctl, ray (only for rpgpe reproduce on a Ray cluster)
  -->
  <exec_depend>ament_index_python</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
