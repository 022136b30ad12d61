# rc_verifier_msgs: ROS 2 interfaces of rc_verifier (messages + the Verify action).
# Built by scripts/build_msgs.sh (plain cmake into the venv) or by colcon;
# both pass scripts/fix_wheel_targets.cmake as CMAKE_PROJECT_INCLUDE.
cmake_minimum_required(VERSION 3.16)
project(rc_verifier_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(action_msgs REQUIRED)
find_package(service_msgs REQUIRED)
find_package(unique_identifier_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/ControllerParams.msg"
  "msg/DisturbanceBounds.msg"
  "msg/WitnessTrajectory.msg"
  "msg/VerificationStatus.msg"
  "action/Verify.action"
  DEPENDENCIES std_msgs builtin_interfaces action_msgs service_msgs unique_identifier_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
