"""servo_ros: a simulated high-precision turntable servo loop as ROS 2 nodes."""

__version__ = '0.1.0'
