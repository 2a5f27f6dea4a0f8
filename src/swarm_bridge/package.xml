<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>swarm_bridge</name>
  <version>0.1.0</version>
  <description>
    The site-to-site bridge: state matrices over TLS/TCP or Zenoh (with a router) with
    per-message delay, loss and clock-offset accounting.
  </description>
  <maintainer email="swarmnet@example.com">swarmnet maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>swarm_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-cryptography</exec_depend>
  <!-- eclipse-zenoh (transport zenoh, the router) has no rosdep key: pip installs it
       (requirements/python.txt; with a system ROS 2, requirements/system-ros-extras.txt). -->

  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-mypy</test_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-pytest-timeout</test_depend>
  <!-- The node tests' domains, the namespace tests' impairment relay, the lint policy. -->
  <test_depend>swarm_testing</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
