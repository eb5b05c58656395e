<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>steer_experiments</name>
  <version>0.1.0</version>
  <description>steer-experiments: the thesis reproduction (Tables B-1 to B-9, Figures 3-2 to 4-5), the accuracy Monte Carlo of both estimation methods against remnant and gusts, the Cramer-Rao bound of a drive and Sobol sensitivity; writes report/. Not needed on a vehicle.</description>
  <maintainer email="steer@example.com">steer developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>steer_estimator</exec_depend>
  <exec_depend>steer_model</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>

  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
