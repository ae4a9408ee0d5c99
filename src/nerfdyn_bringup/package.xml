<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>nerfdyn_bringup</name>
  <version>0.1.0</version>
  <description>nerfdyn: launch files for the simulated and the real cell, and a launcher for them without ros2 launch.</description>
  <maintainer email="nerfdyn@example.com">nerfdyn developers</maintainer>
  <license>Apache-2.0</license>

  <!-- ros2launch (launch_ros + the YAML frontend) runs these files on a full ROS 2 install;
       the pip environment has none of it and uses this package's `launch` executable instead. -->
  <exec_depend>ros2launch</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>nerfdyn_common</exec_depend>
  <exec_depend>nerfdyn_sim</exec_depend>
  <exec_depend>nerfdyn_perception</exec_depend>
  <exec_depend>nerfdyn_model</exec_depend>
  <exec_depend>nerfdyn_planner</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
