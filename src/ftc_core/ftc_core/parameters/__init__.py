"""The parameter schema (every key, its type, range and meaning) and the ROS 2 parameter-file loader."""
