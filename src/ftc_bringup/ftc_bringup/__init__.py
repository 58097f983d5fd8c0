"""Starting the ftc_ros graph: its node processes, a ROS domain of the run's own, the Fast DDS files a
killed process leaves, and the two tools that run a graph (ftc-launch, ftc-replay). The launch file
launch/graph.launch.py starts the same graph with `ros2 launch ftc_bringup graph.launch.py`."""
