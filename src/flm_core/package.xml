<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>flm_core</name>
  <version>0.1.0</version>
  <description>The pure numerical core of flm_ros (no ROS): parameters, the flexible-link model and exact stepper, sensors, the sliding-mode laws, damping, observers, references, the closed-loop simulator, the batch sweep, metrics and the paper's tables.</description>
  <maintainer email="flm-ros@example.com">flm_ros maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-pymoo-pip</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
