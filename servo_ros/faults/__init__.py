"""servo_ros.faults: fault injectors and harnesses for the reliability suite (issue 6).

* :mod:`~servo_ros.faults.garbage`: a process that publishes invalid messages on a loop topic;
* :mod:`~servo_ros.faults.relay`: a lossy topic relay (induced message loss);
* :mod:`~servo_ros.faults.bagdrop`: rewrite a bag with messages dropped;
* :mod:`~servo_ros.faults.netns`: network namespaces joined by a veth pair;
* :mod:`~servo_ros.faults.netem`: a user-space delay/loss bridge between two interfaces
  (the kernel here has no ``sch_netem``);
* :mod:`~servo_ros.faults.split`: the loop split across two namespaces;
* :mod:`~servo_ros.faults.soak`: the long real-time run (``python -m servo_ros.faults.soak``);
* :mod:`~servo_ros.faults.run`: a launcher run with extra environment and remaps;
* :mod:`~servo_ros.faults.dds`: Fast DDS profiles (one interface only; a short lease).

These are ROS adapters and test machinery, not numerics: they may import rclpy (only inside
the functions that run ROS), the core never imports them.
"""
