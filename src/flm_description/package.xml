<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>flm_description</name>
  <version>0.1.0</version>
  <description>Robot description of the Quanser SRV02 flexible-link rig: URDF (base, hub, flexible link drawn bent by its deflection, strain gauge; joints hub and link as flm/joint_states names them), an RViz config and a Foxglove layout.</description>
  <maintainer email="flm-ros@example.com">flm_ros maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- launch/view.launch.py (flm.launch.py rviz:=true), on a full ROS install. -->
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>robot_state_publisher</exec_depend>
  <exec_depend>rviz2</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
