<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>testbed_drivers</name>
  <version>0.1.0</version>
  <description>
    Robot drivers for the testbeds: UCLA micro-cars over a serial radio, Khepera III through
    Player, and fake robots and fleets.
  </description>
  <maintainer email="swarmnet@example.com">swarmnet maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- Nodes: rclpy, rcl_interfaces, std_srvs, diagnostic_msgs (fleet_sim/contacts); messages,
       swarm_msgs_py (node_kit, kinematics, angles, errors): swarm_msgs. Pure modules: numpy,
       pyserial. -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>swarm_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-serial</exec_depend>

  <!-- Tests: std_msgs (Header), swarm_testing (domains, waits, lint policy), the linters. -->
  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-mypy</test_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>std_msgs</test_depend>
  <test_depend>swarm_testing</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
