<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>steer_estimator</name>
  <version>0.1.0</version>
  <description>Estimation of the parameters of the cybernetic steering model (G. Xin, 2016) from driving data and the onboard estimator node: the closed-loop prediction-error method and the thesis's GA plus Levenberg-Marquardt, parameter uncertainty, identifiability and persistent-excitation checks, cross-validation, the steer-fit command, and the estimator node (sliding windows, fits in a child process). Core modules import no ROS. Depends on neither the simulator nor the controller.</description>
  <maintainer email="steer@example.com">steer developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>steer_common</exec_depend>
  <exec_depend>steer_model</exec_depend>
  <exec_depend>steer_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>python3-yaml</exec_depend>

  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>rosgraph_msgs</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
