<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>acc_recordings</name>
  <version>0.1.0</version>
  <description>The ACC stack's recordings: the MCAP writer, reading back, recovery, replay and analysis.</description>
  <maintainer email="acc-maintainers@example.com">ACC stack maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>acc_common</exec_depend>
  <exec_depend>acc_studies</exec_depend>
  <exec_depend>vehicle_sim</exec_depend>
  <exec_depend>acc_outer</exec_depend>
  <exec_depend>safety_supervisor</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-mcap</exec_depend>
  <exec_depend>python3-mcap-ros2-support</exec_depend>
  <exec_depend>python3-zstandard</exec_depend>
  <exec_depend>python3-lz4</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
