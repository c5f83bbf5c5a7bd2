<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>kite_mpc</name>
  <version>0.1.0</version>
  <description>
    Path-following control of an airborne wind energy kite: the guidance law of
    Silva et al. (2019) with global domain of attraction, improved every sampling
    period by a CasADi model predictive controller that falls back to it
    (Fernandes, Paiva, Fontes).
  </description>
  <maintainer email="kite_mpc@example.org">kite_mpc developers</maintainer>
  <license>Apache-2.0</license>

  <!-- what the package imports at run time (test/test_dependencies.py checks it) -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- CasADi >= 3.7 (releases the GIL during a solve): rosdep installs it with pip -->
  <exec_depend>casadi-pip</exec_depend>
  <!-- campaigns on a distributed engine (evaluate: a Dask scheduler), progress bars -->
  <exec_depend>python3-dask</exec_depend>
  <exec_depend>python3-distributed</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <!-- flight logs: MCAP bags with the ROS 2 profile (no rosdep key in rosdistro: pip) -->
  <exec_depend>python3-mcap-pip</exec_depend>
  <exec_depend>python3-mcap-ros2-support-pip</exec_depend>

  <!-- what the tests and benchmarks import besides the above -->
  <test_depend>ament_copyright</test_depend>
  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-pytest-rerunfailures</test_depend>
  <test_depend>python3-pytest-xdist</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <test_depend>python3-catkin-pkg</test_depend>
  <!-- rosbags (PyPI): the independent rosbag2 reader of test/test_rosbags.py -->
  <test_depend>python3-rosbags-pip</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
