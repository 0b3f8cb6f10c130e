<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>acc_bringup</name>
  <version>0.1.0</version>
  <description>Starts the ACC graph in lockstep (a drive or a platoon), records it, summarises it, and re-runs a recording with other parameters (what-if).</description>
  <maintainer email="acc-maintainers@example.com">ACC stack maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>acc_common</exec_depend>
  <exec_depend>acc_studies</exec_depend>
  <exec_depend>acc_recordings</exec_depend>
  <exec_depend>vehicle_sim</exec_depend>
  <exec_depend>acc_outer</exec_depend>
  <exec_depend>adaptive_inner</exec_depend>
  <exec_depend>rls_monitor</exec_depend>
  <exec_depend>safety_supervisor</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-mcap</exec_depend>
  <!-- the live view (acc-live, and acc-run with its live option): the Foxglove SDK from PyPI -->
  <exec_depend>python3-foxglove-sdk-pip</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
