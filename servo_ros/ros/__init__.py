"""servo_ros.ros: the rclpy plumbing under the nodes (node base, QoS, spin loop, processes)."""
