cmake_minimum_required(VERSION 3.16)
project(tensegrity_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(std_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)
find_package(action_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/ArchiveStatus.msg"
  "msg/Behavior.msg"
  "msg/Elite.msg"
  "msg/MotorCommand.msg"
  "msg/MotorState.msg"
  "msg/RigidBody.msg"
  "msg/RigidBodyArray.msg"
  "msg/StrutTelemetry.msg"
  "msg/TrialRecord.msg"
  "srv/ComputeBehavior.srv"
  "srv/QueryArchive.srv"
  "srv/RecordTrial.srv"
  "action/DriveMotors.action"
  "action/Navigate.action"
  DEPENDENCIES builtin_interfaces std_msgs geometry_msgs action_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
