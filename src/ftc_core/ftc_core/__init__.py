"""ftc_core: the ROS-free mathematics of the ftc_ros fault-diagnosis / fault-tolerant-control scheme.

Modules are named after the parts of the scheme (plant, filter, rbf, observer, backstepping,
evaluation); `simulation` wires them in the sampled-data loop that the ROS nodes reproduce.
Nothing here imports rclpy.
"""

__version__ = "0.1.0"
