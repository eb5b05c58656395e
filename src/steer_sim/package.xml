<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>steer_sim</name>
  <version>0.1.0</version>
  <description>Closed-loop driving simulator node (simulator): the human-like cybernetic steering model of steer_model driving a single-track vehicle on a seeded scenario, publishing road curvature, lateral error, steering torque and wheel angle, the ground-truth driver profile and diagnostics, with an assist-torque input and a driver switch; the replay node (bags with their original timing) and steer-record (bags written as the samples come).</description>
  <maintainer email="steer@example.com">steer developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>steer_common</exec_depend>
  <exec_depend>steer_msgs</exec_depend>
  <exec_depend>steer_model</exec_depend>
  <exec_depend>python3-numpy</exec_depend>

  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>
  <!-- pip only (no rosdep key): rosbags, mcap, mcap-ros2-support (the bags read back independently) -->

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
