<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>flexmanip_estimator</name>
  <version>0.1.0</version>
  <description>
    Contact-force estimator for a floating-base robot carrying a passive flexible link whose tip
    is held at a fixed contact point (Wang, Lu, Liu: quasi-Lagrangian model with holonomic
    constraints). Publishes the estimated contact WrenchStamped at the F/T sensor's rate.
  </description>
  <maintainer email="dev@flexmanip.invalid">flexmanip_estimator developers</maintainer>
  <license>Apache-2.0</license>

  <!-- the node (contact_force_estimator): every ROS package it imports -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- the compiled estimation kernel (estimation/kernel/): 0.59 is the first numba with Python 3.12, what
       Ubuntu 24.04 ships; kept equal to setup.py's numba>= (test_package_xml.py) -->
  <exec_depend version_gte="0.59">python3-numba</exec_depend>
  <!-- launch/contact_force_estimator.launch.py (`ros2 launch`) -->
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>ros2launch</exec_depend>
  <!-- flexmanip-replay: its plots (imported only when plotting; the node never imports matplotlib).
       The replay also reads bags with rosbags and flexmanip-simulate needs mujoco: neither has a
       rosdep key, so `pip install rosbags mujoco` (README, "Dependencies"); the tests that need
       them skip without them. -->
  <exec_depend>python3-matplotlib</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
