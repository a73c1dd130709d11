<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>flm_controller</name>
  <version>0.1.0</version>
  <description>Sliding-mode hub-angle controllers for the rotary flexible link (C-SMC and I-SMC of Kumar and Ohri, plus observers and damping variants) as ROS 2 nodes publishing motor voltage.</description>
  <maintainer email="flm-ros@example.com">flm_ros maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>flm_core</exec_depend>
  <exec_depend>flm_ros_common</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
