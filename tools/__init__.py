"""Benchmarks and fault injectors of servo_ros: run from the repository, not installed."""
