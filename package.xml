<?xml version="1.0"?>
<package format="3">
  <name>mocap_calib</name>
  <version>0.1.0</version>
  <description>
    Calibration of multi-camera motion-capture rigs: a static three-axis frame
    initialises every camera by normalized DLT, a waved wand refines them (AIRLS), the
    result is checked against quality gates and published as CameraInfo, /tf_static and
    a rig calibration message. Detector, matcher and calibrator nodes, plus an offline
    pipeline over MCAP bags or CSV files of 2D blobs.
  </description>
  <maintainer email="maintainers@mocap-calib.invalid">mocap_calib maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>tf2_msgs</exec_depend>
  <exec_depend>mocap_calib_msgs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <!-- launch/calibration.launch.py and `ros2 launch` -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>ros2launch</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- rosbags, mcap, tomli-w and numba have no rosdep keys everywhere: pip install them
       (pinned in requirements/runtime.txt). -->

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <!-- setup.cfg's `timeout` (a hung DDS test fails instead of blocking) -->
  <test_depend>python3-pytest-timeout</test_depend>
  <!-- test/ros/test_matcher_node.py drives the matcher's simulated clock (/clock) -->
  <test_depend>rosgraph_msgs</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
