"""The FD/FTC nodes on a ros2_control robot: the adapter, and a MuJoCo robot that speaks like one."""
