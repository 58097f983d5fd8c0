"""Shared rclpy helpers for ftc_ros."""
