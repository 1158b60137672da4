<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>rl_hil</name>
  <version>0.1.0</version>
  <description>Reinforcement-learning control from simulation to a Quanser QUBE-Servo 2 rig through ROS 2:
    plant node (HAL, command gate), policy node (exported actor, safety cutoffs), rosbag2 recorder.
    Installed with pip (pyproject.toml); this manifest is what the ament index and `ros2 pkg` read.</description>
  <maintainer email="rl-hil@example.invalid">rl_hil maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
