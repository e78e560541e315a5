<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>tensegrity_bringup</name>
  <version>0.1.0</version>
  <description>Bring-up of the Tensegrity QD graph: configs, launch files and a launcher for machines without the ros2 CLI.</description>
  <maintainer email="tensegrity-qd@example.org">Tensegrity QD developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>tensegrity_driver</exec_depend>
  <exec_depend>mocap_bridge</exec_depend>
  <exec_depend>tensegrity_qd</exec_depend>
  <exec_depend>tensegrity_sim</exec_depend>
  <exec_depend>tensegrity_live</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
