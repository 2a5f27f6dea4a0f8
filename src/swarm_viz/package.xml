<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>swarm_viz</name>
  <version>0.1.0</version>
  <description>
    The sites live in Foxglove: the live_view node serves each site's robots, leader, path
    and arena as a 3D scene, and its link statistics, controller status and matrix delays as
    plots, over the Foxglove WebSocket protocol (foxglove-sdk); a Foxglove layout.
  </description>
  <maintainer email="swarmnet@example.com">swarmnet maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>swarm_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <!-- foxglove-sdk has no rosdep key: pip installs it (requirements/python.txt; with a
       system ROS 2, requirements/system-ros-extras.txt). -->

  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-pytest-timeout</test_depend>
  <test_depend>python3-mypy</test_depend>
  <test_depend>python3-websockets</test_depend>
  <test_depend>swarm_testing</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
