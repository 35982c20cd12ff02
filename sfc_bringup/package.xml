<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>sfc_bringup</name>
  <version>0.1.0</version>
  <description>Launch files, node parameter files and experiment scenarios of the sfc node graph</description>
  <maintainer email="sfc@example.com">sfc developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>sfc_contract</exec_depend>
  <exec_depend>sfc_plant</exec_depend>
  <exec_depend>sfc_estimator</exec_depend>
  <exec_depend>sfc_mpc_node</exec_depend>
  <exec_depend>sfc_bags</exec_depend>
  <exec_depend>sfc_foxglove</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>python3-yaml</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
