<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>nerfdyn_common</name>
  <version>0.1.0</version>
  <description>nerfdyn: the cell's contracts (topics, frames, constants, calibration, commands, status) and the node kit; no torch, no pybullet.</description>
  <maintainer email="nerfdyn@example.com">nerfdyn developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- the bag reader and writer use the pip packages `rosbags` and `mcap` (no rosdep keys; requirements.txt) -->

  <test_depend>python3-pytest</test_depend>
  <test_depend>std_msgs</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
