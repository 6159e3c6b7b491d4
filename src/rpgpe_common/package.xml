<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>rpgpe_common</name>
  <version>0.1.0</version>
  <description>What the project's ROS nodes share: read-only parameters described by their params file, the latched drop counter, the liveliness heartbeat, main(), and the joint-command contract (trajectory.py).</description>
  <maintainer email="maintainers@rpgpe.dev">rpgpe maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
