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

  <exec_depend>rclpy</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- replay plots (not needed by the node itself); the replay also needs `pip install rosbags`,
       which has no rosdep key -->
  <exec_depend>python3-matplotlib</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
