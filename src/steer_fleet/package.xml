<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>steer_fleet</name>
  <version>0.1.0</version>
  <description>steer-fleet: every drive of a fleet (CSV, rosbag2, MCAP) fitted with steer_estimator on a Dask cluster into one Parquet table, one row per drive or window, resumable, with the population view and per-driver pooled profiles. Not needed on a vehicle.</description>
  <maintainer email="steer@example.com">steer developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>steer_common</exec_depend>
  <exec_depend>steer_estimator</exec_depend>
  <exec_depend>steer_model</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <!-- the Dask dashboard (distributed) serves bokeh; no import here -->
  <exec_depend>python3-bokeh-pip</exec_depend>
  <!-- pip only (no rosdep key): dask, distributed, pyarrow; see README.md -->

  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
