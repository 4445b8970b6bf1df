# loader_msgs for ROS 2 Jazzy or newer: `colcon build` in a workspace holding this folder, then
# `source install/setup.bash`; `ros2 topic echo /loader/grasp/grasp` decodes our grasps. The
# messages are schemas/msg (the msg link), so the type hashes are those the bridge announces.
cmake_minimum_required(VERSION 3.8)
project(loader_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(std_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)
find_package(sensor_msgs REQUIRED)

file(GLOB message_files RELATIVE ${CMAKE_CURRENT_SOURCE_DIR} msg/*.msg)
rosidl_generate_interfaces(${PROJECT_NAME} ${message_files}
  DEPENDENCIES builtin_interfaces std_msgs geometry_msgs sensor_msgs)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
