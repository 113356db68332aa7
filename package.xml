<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>panel_flutter_ros</name>
  <version>0.1.0</version>
  <description>Real-time panel-flutter monitoring and suppression: finite-element aeroelastic panel simulator, eigenvector-orientation flutter monitor, LQR piezoelectric controller, MCAP recording and replay, live Foxglove view.</description>
  <maintainer email="maintainers@panel-flutter-ros.org">panel_flutter_ros developers</maintainer>
  <license>Apache-2.0</license>

  <!-- ROS packages the nodes and the launch file import -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>service_msgs</exec_depend>

  <!-- Python libraries (rosdep keys; the ones named *-pip are installed from PyPI by rosdep, as
       `pip install -e .` does): numerics, plots, LQR (python-control), bags (mcap, rosbags, zstd/lz4),
       BLAS thread limits -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-threadpoolctl</exec_depend>
  <exec_depend>python3-zstandard</exec_depend>
  <exec_depend>python3-lz4</exec_depend>
  <exec_depend>python3-control-pip</exec_depend>
  <exec_depend>python3-mcap-pip</exec_depend>
  <exec_depend>python3-rosbags-pip</exec_depend>
  <!-- the doublet-lattice aerodynamics of the swept cantilever (analysis/dlm.py) -->
  <exec_depend>python3-panelaero-pip</exec_depend>
  <!-- optional: panel-flutter foxglove / foxglove_bridge (live view in the Foxglove app) -->
  <exec_depend>python3-foxglove-sdk-pip</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
