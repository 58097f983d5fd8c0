"""MCAP recorder and player nodes for the ftc_ros topics (rosbag2-compatible files without the rosbag2 CLI)."""
