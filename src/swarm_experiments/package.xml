<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>swarm_experiments</name>
  <version>0.1.0</version>
  <description>
    The paper's experiments on one machine: site plans and bring-up, the experiment runner, a
    rosbag2 MCAP recorder node, and the analysis that makes the figures and summary of a run.
  </description>
  <maintainer email="swarmnet@example.com">swarmnet maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <!-- StateMatrix, LinkStats...; swarm_msgs_py (node_kit, link_log, state_matrix) -->
  <exec_depend>swarm_msgs</exec_depend>
  <!-- Executables a site plan starts: controller and leader (and the analysis uses
       swarm_control.metrics and .figures), bridge and make_certs, fleet_sim, driver,
       fake_microcar and fake_player, tracker. -->
  <exec_depend>swarm_control</exec_depend>
  <exec_depend>swarm_bridge</exec_depend>
  <exec_depend>testbed_drivers</exec_depend>
  <exec_depend>overhead_tracker</exec_depend>
  <!-- The netem experiments' impairment relay (swarm_testing.impair); the tests' tools too. -->
  <exec_depend>swarm_testing</exec_depend>
  <!-- Message types the recorder records from a site (imported by name at run time). -->
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- From PyPI (requirements/system-ros-extras.txt with a system ROS). -->
  <exec_depend>python3-rosbags-pip</exec_depend>
  <!-- reindex reads a damaged MCAP file with the mcap package's stream reader; the tests open
       repaired bags with mcap-ros2-support too. Neither has a rosdep key: both are pinned in
       requirements/ (python.txt, system-ros-extras.txt; dev.txt for mcap-ros2-support). -->
  <!-- ip netns exec: sites in network namespaces (netem). -->
  <exec_depend>iproute2</exec_depend>

  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>
  <!-- colcon.meta gives pytest a per-test timeout (pytest-timeout). -->
  <test_depend>python3-pytest-timeout</test_depend>
  <test_depend>python3-mypy</test_depend>
  <test_depend>python3-yaml</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
