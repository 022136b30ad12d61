# rc_verifier_msgs: ROS 2 interfaces of rc_verifier (messages + the Verify action).
# Built by scripts/build_msgs.sh (plain cmake into the venv) or by colcon
# (`colcon build --paths . msg_defs` from the repository root, the venv activated).
cmake_minimum_required(VERSION 3.16)
project(rc_verifier_msgs)

find_package(ament_cmake REQUIRED)
# rosidl finds its type supports through the environment variable AMENT_PREFIX_PATH, which a ROS
# setup.bash sets. A venv holding the ROS 2 wheels from PyPI is a ROS prefix that nothing puts there;
# when the variable is empty, use the prefix that ament_cmake was found in (a no-op where ROS is sourced).
if("$ENV{AMENT_PREFIX_PATH}" STREQUAL "")
  get_filename_component(_rcv_prefix "${ament_cmake_DIR}/../../.." ABSOLUTE)
  set(ENV{AMENT_PREFIX_PATH} "${_rcv_prefix}")
  message(STATUS "AMENT_PREFIX_PATH is empty: using ${_rcv_prefix}, the prefix of ament_cmake")
endif()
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
