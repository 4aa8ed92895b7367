cmake_minimum_required(VERSION 3.8)
project(brain_motion_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
# no-op in a standard ROS 2 install; needed with the PyPI wheels (see the file)
include(cmake/fix_wheel_python_includes.cmake)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/BrainState.msg"
  "msg/InjuryRisk.msg"
  "msg/BrainStateBatch.msg"
  DEPENDENCIES std_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
