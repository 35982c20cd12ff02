<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>sfc_foxglove</name>
  <version>0.1.0</version>
  <description>Watch the sfc node graph live in Foxglove: a bridge node serving every topic (raw CDR with the bags' ros2msg schemas), the connection graph and the nodes' parameters (read-only) over the Foxglove WebSocket protocol, built on foxglove-sdk; and a Foxglove layout of the plant</description>
  <maintainer email="sfc@example.com">sfc developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>sfc_interfaces</exec_depend>
  <exec_depend>sfc_contract</exec_depend>
  <exec_depend>sfc_ros</exec_depend>
  <!-- sfc_bags: msgdefs (the bags' message definitions), rosutil (type import, QoS adaptation), simtime (/clock's time) -->
  <exec_depend>sfc_bags</exec_depend>
  <!-- PyPI: foxglove-sdk (module foxglove: the WebSocket server) and websockets (sfc_foxglove.wsclient),
       pinned in requirements.txt / constraints.txt -->
  <exec_depend>python3-foxglove-sdk</exec_depend>
  <exec_depend>python3-websockets</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
