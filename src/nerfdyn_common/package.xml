<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>nerfdyn_common</name>
  <version>0.1.0</version>
  <description>nerfdyn: what every node shares (the node runner with a clean stop, shutdown-safe publishing).</description>
  <maintainer email="nerfdyn@example.com">nerfdyn developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>std_msgs</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
