"""tools.bench: the performance harness behind ``make bench`` (``python -m tools.bench``).

Benchmarks, each a function returning a plain dict of figures (see :mod:`.harness`):

``pingpong``
    Bare rclpy ping-pong between two processes (and in one process), the transport limit
    (:mod:`.pingpong`).
``core``
    Offline ``simulate`` steps/s, ``simulate_batch`` against ``solve_ivp`` per trajectory
    (:mod:`.core_bench`).
``lockstep``, ``composed``
    The loop in lockstep, one process per node (monitor and recorder on) or all in one
    container, without and with the recorder in it (:mod:`.loop_bench`).
``realtime``
    The loop at 1 kHz wall pace with the recorder, idle and with one core loaded; memory per
    node over the run (:mod:`.loop_bench`).
``check``
    ``servo-ros check`` throughput on a recorded bag (:mod:`.loop_bench`).

Nothing here is a timed test; ``tests/bench`` only checks that the harness runs.
"""
