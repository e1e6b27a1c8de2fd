"""servo_ros.bag."""
