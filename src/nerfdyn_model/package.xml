<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>nerfdyn_model</name>
  <version>0.1.0</version>
  <description>nerfdyn: object encoder, compositional NeRF decoder, GNN dynamics, training, model_node.</description>
  <maintainer email="nerfdyn@example.com">nerfdyn developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>nerfdyn_common</exec_depend>
  <exec_depend>nerfdyn_perception</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <!-- tests generate data with the simulator; the library reads bags with nerfdyn_common -->
  <test_depend>nerfdyn_sim</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
