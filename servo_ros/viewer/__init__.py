"""Foxglove servers of servo_ros: what they advertise (:mod:`.channels`) and the bag server
(:mod:`.playback`).  The live bridge is the node :mod:`servo_ros.nodes.bridge`."""
