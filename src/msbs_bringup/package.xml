<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>msbs_bringup</name>
  <version>0.1.0</version>
  <description>Cross-package pieces of the MSBS workspace: launch files, parameter YAML, runner CLI, bag recorder and reports.</description>
  <maintainer email="msbs@example.com">msbs maintainers</maintainer>
  <license>Apache-2.0</license>

  <depend>rclpy</depend>
  <depend>std_msgs</depend>
  <depend>diagnostic_msgs</depend>
  <depend>geometry_msgs</depend>
  <depend>std_srvs</depend>
  <depend>rosgraph_msgs</depend>
  <depend>rcl_interfaces</depend>
  <depend>lifecycle_msgs</depend>
  <depend>msbs_interfaces</depend>
  <depend>msbs</depend>
  <depend>msbs_graph</depend>
  <depend>msbs_plant</depend>
  <depend>msbs_rig</depend>
  <depend>msbs_estimator</depend>
  <depend>msbs_controller</depend>
  <depend>msbs_balance</depend>
  <depend>msbs_bag</depend>
  <depend>msbs_report</depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <!-- rosbags (bag writing/reading) and foxglove-sdk (the live view's Foxglove
       WebSocket server) have no rosdep key: they come from PyPI, pinned in the
       workspace requirements.txt. -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
