cmake_minimum_required(VERSION 3.8)
project(swarm_msgs)

find_package(ament_cmake REQUIRED)
find_package(ament_cmake_python REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/StateMatrix.msg"
  "msg/RobotCommand.msg"
  "msg/CommandArray.msg"
  "msg/LinkStats.msg"
  "msg/TagDetection.msg"
  "msg/TagDetectionArray.msg"
  "msg/RobotStatus.msg"
  "msg/RobotStatusArray.msg"
  "msg/ControllerStatus.msg"
  "msg/SafetyStatus.msg"
  DEPENDENCIES std_msgs
)

# Pure helpers (array conversion, validation) and the project's named QoS profiles.
ament_python_install_package(swarm_msgs_py)

if(BUILD_TESTING)
  find_package(ament_cmake_pytest REQUIRED)
  ament_add_pytest_test(swarm_msgs_py_tests test
    TIMEOUT 180
    WORKING_DIRECTORY ${CMAKE_CURRENT_SOURCE_DIR}
  )
endif()

ament_export_dependencies(rosidl_default_runtime)
ament_package()
