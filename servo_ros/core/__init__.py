"""The pure numerical core of servo_ros: it never imports rclpy."""
