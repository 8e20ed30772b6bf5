<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>msbs_bag</name>
  <version>0.1.0</version>
  <description>rosbag2 bags of the MSBS graph on the rosbags library (no rclpy): writing, reading, recovery scanning, message types, numpy series and the run's metadata.</description>
  <maintainer email="msbs@example.com">msbs maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- The .msg files of msbs_interfaces build the typestore (msgtypes.py): read from its
       share directory, not imported. -->
  <exec_depend>msbs_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- rosbags has no rosdep key: it comes from PyPI, pinned in requirements.txt. -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
