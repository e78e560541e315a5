<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>tensegrity_nav</name>
  <version>0.1.0</version>
  <description>Navigator: drives the tensegrity robot to goal positions with the elites of a MAP-Elites repertoire and adapts to damage with Gaussian processes (Reset-free / Intelligent Trial and Error).</description>
  <maintainer email="tensegrity-qd@example.org">Tensegrity QD developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>tensegrity_msgs</exec_depend>
  <exec_depend>tensegrity_qd</exec_depend>
  <exec_depend>tensegrity_live</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-sklearn</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-yaml</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>tensegrity_sim</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
