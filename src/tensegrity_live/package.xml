<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>tensegrity_live</name>
  <version>0.1.0</version>
  <description>Live view of the Tensegrity QD graph: a Foxglove WebSocket server over every topic (live_view), standard visualisation topics of the robot and the archive (viz_publisher), and a Foxglove/Lichtblick layout.</description>
  <maintainer email="tensegrity-qd@example.org">Tensegrity QD developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>tensegrity_common</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>tensegrity_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-pil</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- foxglove-sdk (PyPI, pinned in requirements/python.txt): no rosdep key -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
