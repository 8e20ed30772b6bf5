<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>msbs_estimator</name>
  <version>0.1.0</version>
  <description>Disturbance estimator of the MSBS axial axis (tracking differentiator of the paper, or an extended state observer).</description>
  <maintainer email="msbs@example.com">msbs maintainers</maintainer>
  <license>Apache-2.0</license>

  <depend>rclpy</depend>
  <depend>std_msgs</depend>
  <depend>diagnostic_msgs</depend>
  <depend>std_srvs</depend>
  <depend>msbs_interfaces</depend>
  <depend>msbs</depend>
  <depend>msbs_graph</depend>
  <exec_depend>python3-numpy</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
