<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>sfc_pid_controller</name>
  <version>0.1.0</version>
  <description>An example controller for the sfc loop: a PI controller on d90 (sfc_ros.controller.ControllerNode)</description>
  <maintainer email="sfc@example.com">sfc developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>sfc_interfaces</exec_depend>
  <exec_depend>sfc_contract</exec_depend>
  <exec_depend>sfc_ros</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
