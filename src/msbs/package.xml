<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>msbs</name>
  <version>0.1.0</version>
  <description>The pure library of msbs (no rclpy, no ROS messages): parameters, the plant, sensors and disturbances, the estimators, the controllers, the loop (lockstep, simulator, linearisation and check), analysis, the balance, the 6-DOF system and real-time helpers.</description>
  <maintainer email="msbs@example.com">msbs maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
