"""servo_ros.nodes."""
