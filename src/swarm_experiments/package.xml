<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>swarm_experiments</name>
  <version>0.1.0</version>
  <description>
    The paper's experiments on one machine: site bring-up, the experiment runner, a rosbag2
    MCAP recorder node, and the analysis that makes the figures and summary of a run.
  </description>
  <maintainer email="swarmnet@example.com">swarmnet maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>swarm_msgs</exec_depend>
  <exec_depend>swarm_control</exec_depend>
  <exec_depend>swarm_bridge</exec_depend>
  <exec_depend>testbed_drivers</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- rosbags has no rosdep key: requirements/system-ros-extras.txt installs it. -->

  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>swarm_testing</test_depend>
  <test_depend>python3-mypy</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
