<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>steer_bringup</name>
  <version>0.1.0</version>
  <description>The steer nodes put together: launch files (demo and control loops with the simulator; vehicle.launch.py, the estimator and optionally the controller on a real car's or driving simulator's topics, remapped, with a ros__parameters file), example parameter files, steer-demo and the loop-level fault harness.</description>
  <maintainer email="steer@example.com">steer developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>steer_common</exec_depend>
  <exec_depend>steer_controller</exec_depend>
  <exec_depend>steer_estimator</exec_depend>
  <exec_depend>steer_model</exec_depend>
  <exec_depend>steer_msgs</exec_depend>
  <exec_depend>steer_sim</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>

  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
