<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ftc_robot</name>
  <version>0.1.0</version>
  <description>The FD/FTC loop on a ros2_control robot: an adapter from /joint_states and to a forward command controller, and a MuJoCo plant on the same topics.</description>
  <maintainer email="ftc-ros-dev@example.com">ftc_ros developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>ftc_common</exec_depend>
  <exec_depend>ftc_plant_sim</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <!-- ftc_core and mujoco are pip packages installed into the venv, not rosdep keys. -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
