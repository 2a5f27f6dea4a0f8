<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>swarm_testing</name>
  <version>0.1.0</version>
  <description>
    swarmnet's test tools: ROS domains leased per test run, launch-free node-test helpers,
    a pytest plugin with them, and the userspace network impairment relay (TUN devices
    between network namespaces) that emulates internet delay, jitter, loss and cuts.
  </description>
  <maintainer email="swarmnet@example.com">swarmnet maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>python3-pytest</exec_depend>
  <!-- lint: the project's lint policy, run by every package's tests -->
  <exec_depend>ament_flake8</exec_depend>
  <exec_depend>ament_pep257</exec_depend>
  <exec_depend>python3-mypy</exec_depend>
  <!-- impair: ip netns, veth and addresses -->
  <exec_depend>iproute2</exec_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
