<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>nerfdyn_perception</name>
  <version>0.1.0</version>
  <description>nerfdyn: color-threshold object masks, calibration, multi-view synchronizer, mask_node.</description>
  <maintainer email="nerfdyn@example.com">nerfdyn developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>nerfdyn_common</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- hsv_tool reads bags with the pip package `rosbags` (no rosdep key; pinned in requirements.txt) -->

  <test_depend>python3-pytest</test_depend>
  <!-- tests render frames and write calibrations with the sim; the library never imports it -->
  <test_depend>nerfdyn_sim</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
