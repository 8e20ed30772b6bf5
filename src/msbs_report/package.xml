<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>msbs_report</name>
  <version>0.1.0</version>
  <description>What a run of the MSBS did (no rclpy): reports of bags and simulations, verdicts, run summaries and plots.</description>
  <maintainer email="msbs@example.com">msbs maintainers</maintainer>
  <license>Apache-2.0</license>

  <depend>msbs</depend>
  <depend>msbs_bag</depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
