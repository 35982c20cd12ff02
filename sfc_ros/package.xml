<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>sfc_ros</name>
  <version>0.1.0</version>
  <description>Shared ROS 2 plumbing of the sfc nodes: parameter descriptors, the main loop, time messages, topic names and QoS, and the one process launcher (private domains, typed --ros-args)</description>
  <maintainer email="sfc@example.com">sfc developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>rosidl_parser</exec_depend>
  <exec_depend>sfc_contract</exec_depend>
  <!-- the controller base (sfc_ros.controller) speaks the loop's messages -->
  <exec_depend>sfc_interfaces</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
