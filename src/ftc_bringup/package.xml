<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ftc_bringup</name>
  <version>0.1.0</version>
  <description>Starting the ftc_ros graph: the node processes, a ROS domain of the run's own, ftc-launch and ftc-replay, and launch/graph.launch.py for ros2 launch.</description>
  <maintainer email="ftc-ros-dev@example.com">ftc_ros developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>ftc_common</exec_depend>
  <exec_depend>ftc_plant_sim</exec_depend>
  <exec_depend>ftc_observer</exec_depend>
  <exec_depend>ftc_diagnoser</exec_depend>
  <exec_depend>ftc_controller</exec_depend>
  <exec_depend>ftc_bag</exec_depend>
  <!-- only for `ros2 launch ftc_bringup graph.launch.py`; ftc-launch does not need them -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <!-- ftc_core (the numerical library) is a pip package installed into the venv, not a rosdep key. -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
