<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>steer_common</name>
  <version>0.1.0</version>
  <description>What the steer nodes and tools share: the QoS profiles of every steer topic, ParameterDescriptor ranges, the nodes' main (run_node: init, spin, a clean stop on SIGINT and SIGTERM), and rosbag2 (MCAP) bags of the steering signals written and read without ROS (rosbags).</description>
  <maintainer email="steer@example.com">steer developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <!-- steer_common.domains: a free ROS domain id in turn, for tests and bench runs -->
  <exec_depend>domain_coordinator</exec_depend>
  <!-- the bag types are registered from its .msg files (share directory), no import -->
  <exec_depend>steer_msgs</exec_depend>
  <exec_depend>steer_model</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-ruamel.yaml</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- pip only (no rosdep key): rosbags, mcap, backports.zstd, lz4; see README.md -->

  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
