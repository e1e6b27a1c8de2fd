"""servo_ros.cli."""
