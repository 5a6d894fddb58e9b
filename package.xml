<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>nco2_ros</name>
  <version>0.1.0</version>
  <description>
    N(CO)^2 planner for the Stochastic Orienteering Problem with Chance Constraints:
    plans a reward-maximizing start-to-goal path for a field robot whose travel costs
    and remaining energy are uncertain, keeping Pr[cost > budget] below P_f.
  </description>
  <maintainer email="nco2-ros@example.com">nco2_ros developers</maintainer>
  <license>MIT</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-pil</exec_depend>
  <!-- launch/planner.launch.py only -->
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <!-- torch and numba have no rosdep keys on every platform: requirements.txt pins them. -->
  <exec_depend>python3-torch</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <!-- pip-only (no rosdep key; pinned in requirements.txt): highspy (SAA-MILP baseline,
       imported on first use), rosbags (bag I/O of the field demo and the tests) -->

  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
