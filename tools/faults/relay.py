"""Lossy relay: republish a topic under another name, dropping some of its messages.

``python -m tools.faults.relay --from /controller/state --to /lossy/controller/state
[--type sensor_msgs/msg/JointState] [--loss P] [--every N] [--seed S] [--skip N]
[--best-effort] --out FILE``

Every loop topic is written reliably (DDS repairs what the transport loses; only the
monitor's ``/controller/state`` reader may be best effort, ``state_reliability``), so message
loss is induced here: the relay takes every message (raw CDR, reliable, keep last 1000),
drops it with probability ``loss`` (seeded draws) or every ``every``-th one, and publishes the
rest unchanged on ``--to`` (keep last 1000, volatile; reliable, or best effort with
``--best-effort``, which only a best-effort reader matches).  A node remapped to ``--to``
(``-r /controller/state:=/lossy/controller/state``) sees a stream with holes.  The first
``--skip`` messages always pass (the start-up is left alone).

``--out`` receives the counts and the header stamps [ns] of the dropped messages (read
straight from the CDR: a ``std_msgs/Header`` first, as in every loop topic but ``/clock``),
and the readers of ``--to`` matched when it got ready (reliability; node name, or
``_NODE_NAME_UNKNOWN_`` while discovery has not told it).
The process prints ``ready`` once its publisher is matched, and ends on SIGINT/SIGTERM.
"""

from __future__ import annotations

import argparse
import json
import random
import signal
import struct
import sys
from collections.abc import Sequence
from pathlib import Path
from types import FrameType

from servo_ros.interface import NS_PER_S

__all__ = ['header_stamp_ns', 'main']


def header_stamp_ns(cdr: bytes) -> int:
    """The ``header.stamp`` [ns] of a serialized message that starts with a Header."""
    sec, nsec = struct.unpack_from('<iI', cdr, 4)  # after the 4-byte encapsulation header
    return int(sec) * NS_PER_S + int(nsec)


def main(argv: Sequence[str] | None = None) -> int:
    """The relay process (see the module docstring)."""
    ap = argparse.ArgumentParser(prog='python -m tools.faults.relay')
    ap.add_argument('--from', dest='src', required=True)
    ap.add_argument('--to', dest='dst', required=True)
    ap.add_argument('--type', default='sensor_msgs/msg/JointState')
    ap.add_argument('--loss', type=float, default=0.0)
    ap.add_argument('--every', type=int, default=0)
    ap.add_argument('--seed', type=int, default=1)
    ap.add_argument('--skip', type=int, default=0)
    ap.add_argument('--best-effort', action='store_true', help='publish --to best effort')
    ap.add_argument('--out', type=Path, required=True)
    a = ap.parse_args(argv)
    if not 0.0 <= a.loss <= 1.0 or a.every < 0 or a.skip < 0:
        print('relay: error: need 0 <= loss <= 1, every >= 0, skip >= 0', file=sys.stderr)
        return 2

    import rclpy
    from rclpy.duration import Duration
    from rclpy.signals import SignalHandlerOptions

    from servo_ros.ros.qos import STEP_QOS, message_class, state_qos

    cls = message_class(a.type)
    qos = STEP_QOS
    out_qos = state_qos('best_effort' if a.best_effort else 'reliable')
    stop = [False]

    def handler(signum: int, frame: FrameType | None) -> None:
        stop[0] = True

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node('servo_ros_relay')
    pub = node.create_publisher(cls, a.dst, out_qos)
    rng = random.Random(a.seed)
    seen, passed = [0], [0]
    dropped: list[int] = []
    readers: list[dict[str, str]] = []

    def on_msg(data: bytes) -> None:
        seen[0] += 1
        k = seen[0]
        drop = k > a.skip and (
            (a.every and k % a.every == 0) or (a.loss > 0.0 and rng.random() < a.loss)
        )
        if drop:
            dropped.append(header_stamp_ns(data))
            return
        pub.publish(data)
        passed[0] += 1

    node.create_subscription(cls, a.src, on_msg, qos, raw=True)
    try:
        while not stop[0] and pub.get_subscription_count() == 0:
            rclpy.spin_once(node, timeout_sec=0.05)
        readers[:] = [
            {'node': i.node_name, 'reliability': i.qos_profile.reliability.name.lower()}
            for i in node.get_subscriptions_info_by_topic(a.dst)
        ]
        print('ready', flush=True)
        while not stop[0]:
            rclpy.spin_once(node, timeout_sec=0.05)
        for _ in range(20):  # what is queued still goes through
            rclpy.spin_once(node, timeout_sec=0.01)
        pub.wait_for_all_acked(Duration(seconds=2))  # only a reliable writer is acked
    finally:
        rec = {
            'from': a.src,
            'to': a.dst,
            'reliability': 'best_effort' if a.best_effort else 'reliable',
            'seen': seen[0],
            'passed': passed[0],
            'dropped': len(dropped),
            'dropped_stamps_ns': dropped,
            'readers': readers,
        }
        a.out.write_text(json.dumps(rec, indent=1) + '\n')
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
