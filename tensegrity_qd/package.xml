<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>tensegrity_qd</name>
  <version>0.1.0</version>
  <description>Behavior descriptor, MAP-Elites planner, per-trial MCAP recorder and experiment reports.</description>
  <maintainer email="tensegrity-qd@example.org">Tensegrity QD developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>tensegrity_common</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>tensegrity_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-ruamel.yaml</exec_depend>
  <!-- Python packages without a rosdep key, installed with pip from requirements/python.txt:
       ribs (pyribs, the MAP-Elites grid), rosbags (rosbag2 MCAP writer and reader),
       mcap and mcap-ros2-support (independent MCAP reader). -->
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
