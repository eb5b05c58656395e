<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>steer_model</name>
  <version>0.1.0</version>
  <description>Human-like cybernetic two-point steering model (G. Xin, 2016) coupled to a single-track vehicle and a steering column: state space, exact discretization, batched simulation, scenarios and driver profiles. Pure numpy/scipy/numba, no ROS import.</description>
  <maintainer email="steer@example.com">steer developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-ruamel.yaml</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- pip only (no rosdep key): threadpoolctl; see README.md -->

  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
