<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>poem_ros</name>
  <version>0.1.0</version>
  <description>
    Learn robot control policies from rosbag2 bags with POEM (Policy Optimization via Experts'
    Mixture): an off-policy batch policy-gradient method built on one Gaussian mixture model of
    the logged transitions, with ROS 2 nodes to simulate, record, learn and serve a policy.
  </description>
  <maintainer email="maintainers@example.com">poem_ros maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <!-- rosdep keys; torch, rosbags and gymnasium have none: setup.py and requirements.txt list them -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-sklearn</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
