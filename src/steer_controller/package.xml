<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>steer_controller</name>
  <version>0.1.0</version>
  <description>The individualized human-like steering controller (node controller): the cybernetic driver of steer_model, parameterized by a driver profile (from the estimator's driver_profile topic, a steer-fit JSON or a DriverProfile file), run as a controller on the measured curvature, lateral error and wheel angle with the vehicle observer, publishing steering/assist_torque for automated or haptic shared control, with torque and rate limits, stability checks, blending, and fades on stale profiles or inputs.</description>
  <maintainer email="steer@example.com">steer developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>steer_common</exec_depend>
  <exec_depend>steer_msgs</exec_depend>
  <exec_depend>steer_model</exec_depend>
  <exec_depend>python3-numpy</exec_depend>

  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
