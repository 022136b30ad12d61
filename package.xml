<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>rc_verifier</name>
  <!-- the one version string: setup.py reads it from here -->
  <version>0.1.0</version>
  <description>Sampling-based falsification and resolution-complete verification of controllers (Cheng and Kumar), with a ROS 2 node, MCAP logs and offline replay.</description>
  <maintainer email="dev@rc-verifier.example.com">rc_verifier developers</maintainer>
  <license>Apache-2.0</license>

  <!-- ROS packages the node and the launch file import -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rc_verifier_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>action_msgs</exec_depend>
  <!-- the node is a managed (lifecycle) node: rclpy.lifecycle, and the tests drive it with lifecycle_msgs -->
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>

  <!-- the engine's Python dependencies (setup.py ENGINE_REQUIRES), by rosdep key (ros/rosdistro rosdep/python.yaml);
       -pip keys, and keys without a python3- prefix, are those rosdep installs with pip only -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <!-- python3-sympy also brings mpmath (rc_verifier/core/interval.py imports it; it has no key of its own) -->
  <exec_depend>python3-sympy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-rosbags-pip</exec_depend>
  <!-- mcap has no key; pip installs it with mcap-ros2-support, which requires it -->
  <exec_depend>mcap-ros2-support</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
