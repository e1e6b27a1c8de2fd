"""Offline work on recordings: decoding, re-derivation, checks and reports (no rclpy)."""
