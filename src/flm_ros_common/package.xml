<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>flm_ros_common</name>
  <version>0.1.0</version>
  <description>Shared ROS 2 plumbing of the flm_ros nodes: topics and QoS, message conversion, the hot-path executor and node main loop, parameter declaration from the core's specs.</description>
  <maintainer email="flm-ros@example.com">flm_ros maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>flm_core</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
