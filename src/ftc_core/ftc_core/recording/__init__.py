"""Recordings: rosbag2-compatible MCAP writing and reading, message definitions, runs as arrays, playback."""
