"""tools.faults: fault injectors and harnesses for the reliability suite (issue 6).

* :mod:`~tools.faults.garbage`: a process that publishes invalid messages on a loop topic;
* :mod:`~tools.faults.relay`: a lossy topic relay (induced message loss);
* :mod:`~tools.faults.bagdrop`: rewrite a bag with messages dropped;
* :mod:`~tools.faults.netns`: network namespaces joined by a veth pair;
* :mod:`~tools.faults.netem`: a user-space delay/loss bridge between two interfaces
  (the kernel here has no ``sch_netem``);
* :mod:`~tools.faults.split`: the loop split across two namespaces;
* :mod:`~tools.faults.soak`: the long real-time run (``python -m tools.faults.soak``);
* :mod:`~tools.faults.run`: a launcher run with extra environment and remaps;
* :mod:`~tools.faults.dds`: Fast DDS profiles (one interface only; a short lease).

These are ROS adapters and test machinery, not numerics: they may import rclpy (only inside
the functions that run ROS), the core never imports them.
"""
