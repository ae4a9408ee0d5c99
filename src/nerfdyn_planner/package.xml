<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>nerfdyn_planner</name>
  <version>0.1.0</version>
  <description>nerfdyn: latent-space RRT, MPC, safety envelope, planner_node.</description>
  <maintainer email="nerfdyn@example.com">nerfdyn developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>nerfdyn_common</exec_depend>
  <exec_depend>nerfdyn_model</exec_depend>
  <exec_depend>nerfdyn_perception</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <!-- tests (and plan_benchmark, which says so when it is missing) drive the simulator -->
  <test_depend>nerfdyn_sim</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
