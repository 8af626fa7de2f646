<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>tcsc_wac</name>
  <version>0.1.0</version>
  <description>
    Wide-area stabilizing control of power grids with a thyristor-controlled series capacitor (TCSC):
    grid simulators (classical and detailed machine models), nonlinear predictive, LQR, coordinated and
    bilinear self-tuning controllers, ROS 2 nodes, rosbag2 recording and analysis.
  </description>
  <maintainer email="tcsc-wac@example.org">tcsc_wac maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <!-- rosbags (bag writing/reading) is not a rosdep key: it is a pip dependency, see requirements.txt. -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
