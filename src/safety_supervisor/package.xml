<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>safety_supervisor</name>
  <version>0.1.0</version>
  <description>Independent safety supervisor of the ACC command path: kinematic margin, limits, watchdog.</description>
  <maintainer email="acc-maintainers@example.com">ACC stack maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>acc_common</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <!-- test_barrier.py checks the barrier filter's closed form against OSQP -->
  <test_depend>python3-osqp</test_depend>
  <test_depend>python3-scipy</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
