"""Garbage injector: a node that publishes invalid messages on one or more loop topics.

``python -m tools.faults.garbage --topic /turntable/command [--topic ...] [--kinds ...]
[--rounds N] [--period S] [--burst N] [--burst-rate HZ] [--start-stamp NS] --out FILE``

Every message it sends is invalid by a rule that the receiving node can check on its own,
so a correct node can reject all of it and the loop's trajectory stays what ``simulate``
computes.  The kinds (``KINDS``):

``nan``, ``inf``
    Every float of the message NaN / +-Inf; stamp of the *next* sample (newest + h).
``huge``
    Every float +-1e300 (finite, beyond any physical range); stamp newest + h.
``length``
    Wrong array lengths (all arrays empty, or one element too many, or a wrong joint
    name); stamp newest + h.
``backwards``
    Plausible values (the last real message on the topic) with a stamp that goes backwards:
    ``newest - j h``, j = 1, 2, ... (older than every sample a node still has to handle).
``burst``
    ``--burst`` ``backwards`` messages at ``--burst-rate`` (default 10 / h: 10x the loop rate).

On ``/clock`` (rosgraph_msgs/Clock) the kinds are ``backwards`` (newest - 0.5 s), ``zero``,
``forward`` (newest + 1000 s), ``huge`` (2^31 - 1 s) and ``burst``; on the ``UInt64``
progress topics ``backwards`` (0), ``huge`` (2^64 - 1) and ``burst``, sent once the real
reader has reported progress above 0 (0 is backwards only then: a reader's first report may
be 0; waited for up to :data:`PROGRESS_WAIT`, ``progress_seen`` in the record); on
``/parameter_events`` events that claim to come from ``/controller`` with ``nan``, ``huge``
(out of range), ``type`` (a string for a double), ``readonly`` (``lead_stages``) and ``cross``
(``tau_pole`` below ``tau_zero``) values.  Kinds that do not apply to a topic are skipped.

The newest sample stamp is followed on ``/turntable/joint_states`` (or ``/clock`` when the
table states are attacked; ``/turntable/command`` in real time).  Rounds follow each other
after ``--period`` of wall time or of loop time (the followed stamps), whichever passes
first: a lockstep loop runs several times faster than real time, and garbage paced by the
wall clock alone would still be sent after the loop has ended (and the receiving node has
exited), so it could never be counted.  ``--out`` receives what was
sent, per topic and kind, and the stamps used.  The process prints ``ready`` once every
garbage publisher is matched with a subscription.  Every garbage writer is reliable with a
history of 1000 (the progress topics: transient local, keep last 1000, where the readers'
own writers keep 1), so that nothing sent is dropped before the receiving node has it.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

from servo_ros.errors import ConfigError
from servo_ros.interface import (
    CLOCK,
    COMMAND,
    CONTROLLER_STATE,
    JOINT_STATES,
    MONITOR_PROGRESS,
    NS_PER_S,
    RECORDER_PROGRESS,
    REFERENCE,
    resolve,
)

__all__ = ['KINDS', 'GarbageSpec', 'kinds_for', 'main']

KINDS = ('nan', 'inf', 'huge', 'length', 'backwards', 'burst')
CLOCK_KINDS = ('backwards', 'zero', 'forward', 'huge', 'burst')
PROGRESS_KINDS = ('backwards', 'huge', 'burst')
EVENT_KINDS = ('nan', 'huge', 'type', 'readonly', 'cross')
HUGE = 1e300
PROGRESS_WAIT = 10.0
"""Longest wait [s] (wall) for the first real progress report above 0 (see the docstring)."""
_JS, _CMD, _CLOCK = resolve(JOINT_STATES), resolve(COMMAND), resolve(CLOCK)
_REF, _STATE = resolve(REFERENCE), resolve(CONTROLLER_STATE)
PROGRESS_TOPICS = (resolve(RECORDER_PROGRESS), resolve(MONITOR_PROGRESS))
JOINT_TOPICS = (_CMD, _JS, _REF, _STATE)
"""The loop's inputs in the root namespace (where the fault suite runs its loops)."""
INPUTS = (*JOINT_TOPICS, _CLOCK, *PROGRESS_TOPICS, '/parameter_events')


def kinds_for(topic: str, wanted: Sequence[str] = KINDS) -> tuple[str, ...]:
    """The kinds of ``wanted`` (or their equivalents) that apply to ``topic``."""
    table: tuple[str, ...]
    if topic == _CLOCK:
        table = CLOCK_KINDS
    elif topic in PROGRESS_TOPICS:
        table = PROGRESS_KINDS
    elif topic == '/parameter_events':
        table = EVENT_KINDS
    elif topic in JOINT_TOPICS:
        table = KINDS
    else:
        msg = f'parameter topic = {topic!r}: not a loop input topic (known: {", ".join(INPUTS)})'
        raise ConfigError(msg)
    if tuple(wanted) == KINDS:
        return table
    return tuple(k for k in wanted if k in table)


@dataclass
class GarbageSpec:
    """What to send (the command line, parsed)."""

    topics: list[str]
    kinds: list[str] = field(default_factory=lambda: list(KINDS))
    rounds: int = 20
    period: float = 0.05
    burst: int = 100
    burst_rate: float = 0.0
    bursts: int = 3
    start_stamp: int = 200_000_000
    sample_period: float = 1e-3
    realtime: bool = False


class _Injector:
    """The rclpy side (created inside ``run``)."""

    def __init__(self, spec: GarbageSpec) -> None:
        import rclpy
        from rcl_interfaces.msg import ParameterEvent
        from rclpy.qos import qos_profile_parameter_events
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import JointState
        from std_msgs.msg import UInt64

        from servo_ros.ros.qos import REFERENCE_QOS, STEP_QOS

        self.spec = spec
        self.h_ns = round(spec.sample_period * NS_PER_S)
        self.node = rclpy.create_node('servo_ros_garbage')
        self.newest = -1
        self.templates: dict[str, Any] = {}
        self.sent: dict[str, dict[str, int]] = {t: {} for t in spec.topics}
        self.stamps: dict[str, list[int]] = {t: [] for t in spec.topics}
        self.pubs: dict[str, Any] = {}
        self.types = {'Clock': Clock, 'JointState': JointState, 'UInt64': UInt64}
        self.reported: dict[str, int] = {}  # highest real report seen per progress topic
        attacked = set(spec.topics)
        if _JS not in attacked:
            follow, ftype = _JS, JointState
        elif not spec.realtime:
            follow, ftype = _CLOCK, Clock
        else:
            follow, ftype = _CMD, JointState
        self.node.create_subscription(ftype, follow, self._on_follow, STEP_QOS)
        self.own = {follow}  # topics this node reads itself (its publishers match them too)
        for t in spec.topics:
            if t == _CLOCK:
                cls, qos = Clock, STEP_QOS
            elif t in PROGRESS_TOPICS:
                # latched like the readers' own writers, but deep: a keep-last-1 writer
                # drops a sample the reader has not acknowledged yet when the next is sent
                # (a burst, or the first sample while the reader has not matched us yet)
                cls, qos = UInt64, REFERENCE_QOS
                self.node.create_subscription(cls, t, partial(self._on_progress, t), qos)
                self.own.add(t)
            elif t == '/parameter_events':
                cls, qos = ParameterEvent, qos_profile_parameter_events
            else:
                cls, qos = JointState, REFERENCE_QOS if t == _REF else STEP_QOS
                self.node.create_subscription(cls, t, partial(self._on_template, t), STEP_QOS)
                self.own.add(t)
            self.pubs[t] = self.node.create_publisher(cls, t, qos)

    # -- following the loop -----------------------------------------------------------------
    def _on_follow(self, msg: Any) -> None:
        st = msg.clock if hasattr(msg, 'clock') else msg.header.stamp
        ns = int(st.sec) * NS_PER_S + int(st.nanosec)
        if ns > self.newest:
            self.newest = ns

    def _on_progress(self, topic: str, msg: Any) -> None:
        if not self.sent[topic]:  # before the garbage: the real reader's reports
            self.reported[topic] = max(self.reported.get(topic, -1), int(msg.data))

    def progress_moved(self) -> bool:
        """Every attacked progress topic has had a real report above 0 (so 0 goes back)."""
        return all(self.reported.get(t, -1) > 0 for t in self.spec.topics if t in PROGRESS_TOPICS)

    def _on_template(self, topic: str, msg: Any) -> None:
        if topic not in self.templates and all(math.isfinite(x) for x in msg.position):
            self.templates[topic] = msg
        elif topic in self.templates and not self.sent[topic]:
            self.templates[topic] = msg  # the latest real message, until garbage flows

    # -- messages ---------------------------------------------------------------------------
    def _joint(self, topic: str, kind: str, stamp: int, variant: int) -> Any:
        from sensor_msgs.msg import JointState

        tpl = self.templates.get(topic)
        if tpl is None:
            names = ['table']
            pos, vel, eff = [0.0], [0.0], [0.0]
            if topic == _CMD:
                pos, vel = [], []
        else:
            names = list(tpl.name)
            pos, vel, eff = list(tpl.position), list(tpl.velocity), list(tpl.effort)
        m = JointState()
        m.header.frame_id = 'turntable'
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(max(stamp, 0), NS_PER_S)
        fill = {'nan': math.nan, 'inf': math.inf if variant % 2 == 0 else -math.inf}
        if kind in fill or kind == 'huge':
            v = fill.get(kind, HUGE if variant % 2 == 0 else -HUGE)
            pos, vel, eff = [v] * len(pos), [v] * len(vel), [v] * len(eff)
        elif kind == 'length':
            if variant % 3 == 0:
                pos, vel, eff = [], [], []
            elif variant % 3 == 1:
                pos = [*pos, 0.0] if pos else []
                vel = [*vel, 0.0] if vel else []
                eff = [*eff, 0.0]
            else:
                names = ['garbage'] * len(names)
        m.name, m.position, m.velocity, m.effort = names, pos, vel, eff
        return m

    def _event(self, kind: str) -> Any:
        from rcl_interfaces.msg import ParameterEvent
        from rclpy.parameter import Parameter

        table: dict[str, dict[str, object]] = {
            'nan': {'kg': math.nan},
            'huge': {'kg': 1e300},
            'type': {'kg': 'garbage'},
            'readonly': {'lead_stages': 3},
            'cross': {'tau_pole': 0.1},
        }
        values = table[kind]
        ev = ParameterEvent()
        ev.node = '/controller'
        ev.changed_parameters = [
            Parameter(k, value=v).to_parameter_msg() for k, v in values.items()
        ]
        return ev

    def message(self, topic: str, kind: str, j: int) -> Any | None:
        """Garbage number ``j`` of ``kind`` for ``topic`` (None if not applicable)."""
        h = self.h_ns
        nxt = self.newest + h
        back = self.newest - (j + 1) * h
        if topic == '/parameter_events':
            return self._event(kind)
        if topic in PROGRESS_TOPICS:
            m = self.types['UInt64']()
            m.data = 2**64 - 1 if kind == 'huge' else 0
            return m
        if topic == _CLOCK:
            m = self.types['Clock']()
            ns = {
                'backwards': self.newest - NS_PER_S // 2 - j * h,
                'burst': self.newest - NS_PER_S // 2 - j * h,
                'zero': 0,
                'forward': self.newest + 1000 * NS_PER_S,
                'huge': (2**31 - 1) * NS_PER_S,
            }[kind]
            m.clock.sec, m.clock.nanosec = divmod(max(ns, 0), NS_PER_S)
            self.stamps[topic].append(ns)
            return m
        stamp = back if kind in ('backwards', 'burst') else nxt
        self.stamps[topic].append(stamp)
        return self._joint(topic, kind, stamp, j)

    # -- sending ----------------------------------------------------------------------------
    def send(self, topic: str, kind: str, j: int) -> None:
        m = self.message(topic, kind, j)
        if m is None:
            return
        self.pubs[topic].publish(m)
        self.sent[topic][kind] = self.sent[topic].get(kind, 0) + 1

    def spin(self, seconds: float) -> None:
        import rclpy

        t_end = time.monotonic() + seconds
        while True:
            rclpy.spin_once(self.node, timeout_sec=max(0.0, min(0.01, t_end - time.monotonic())))
            if time.monotonic() >= t_end:
                return

    def spin_round(self, seconds: float) -> None:
        """Spin until ``seconds`` [s] of wall time or of loop time have passed."""
        import rclpy

        t_end = time.monotonic() + seconds
        start, span = self.newest, round(seconds * NS_PER_S)
        while True:
            left = t_end - time.monotonic()
            if left <= 0.0 or (start >= 0 and self.newest - start >= span):
                return
            rclpy.spin_once(self.node, timeout_sec=min(0.01, left))

    def matched(self) -> bool:
        """Every garbage publisher is matched with a subscription of another node."""
        return all(
            p.get_subscription_count() > (1 if t in self.own else 0) for t, p in self.pubs.items()
        )


def run(spec: GarbageSpec, out: Path) -> int:
    """Inject as ``spec`` says; write the record to ``out``; returns the exit status."""
    import rclpy
    from rclpy.duration import Duration

    rclpy.init()
    inj = _Injector(spec)
    try:
        while not inj.matched():
            inj.spin(0.05)
        print('ready', flush=True)
        while inj.newest < spec.start_stamp:
            inj.spin(0.01)
        t_wait = time.monotonic() + PROGRESS_WAIT
        while not inj.progress_moved() and time.monotonic() < t_wait:
            inj.spin(0.01)
        if inj.progress_moved():
            inj.spin(0.05)  # the reader under attack has that report before our first one
        t_first = time.time()
        rate = spec.burst_rate or 10.0 / spec.sample_period
        counter = 0
        achieved: list[float] = []
        burst_rounds = {
            round((i + 1) * spec.rounds / (spec.bursts + 1)) for i in range(spec.bursts)
        }
        for r in range(spec.rounds):
            for t in spec.topics:
                for kind in kinds_for(t, spec.kinds):
                    if kind == 'burst':
                        continue
                    inj.send(t, kind, counter)
                    counter += 1
            if 'burst' in spec.kinds and r in burst_rounds:
                t0 = time.perf_counter()
                n0 = counter
                for i in range(spec.burst):
                    while time.perf_counter() < t0 + i / rate:
                        pass
                    for t in spec.topics:
                        if 'burst' in kinds_for(t, spec.kinds):
                            inj.send(t, 'burst', counter)
                    counter += 1
                took = time.perf_counter() - t0
                if took > 0:
                    achieved.append((counter - n0) / took)
            inj.spin_round(spec.period)
        for p in inj.pubs.values():
            p.wait_for_all_acked(Duration(seconds=5))
        record = {
            'topics': spec.topics,
            'sent': inj.sent,
            'total': {t: sum(k.values()) for t, k in inj.sent.items()},
            'first_wall_s': t_first,
            'last_wall_s': time.time(),
            'newest_at_end_ns': inj.newest,
            'stamps': {t: s[:50] for t, s in inj.stamps.items()},
            'burst_rate_hz': rate,
            'burst_achieved_hz': min(achieved) if achieved else None,
            'progress_seen': inj.reported,
        }
        out.write_text(json.dumps(record, indent=1, allow_nan=False) + '\n')
        inj.spin(0.2)
        return 0
    finally:
        inj.node.destroy_node()
        rclpy.try_shutdown()


def main(argv: Sequence[str] | None = None) -> int:
    """Command line (see the module docstring)."""
    ap = argparse.ArgumentParser(prog='python -m tools.faults.garbage')
    ap.add_argument('--topic', action='append', required=True)
    ap.add_argument('--kinds', default=','.join(KINDS))
    ap.add_argument('--rounds', type=int, default=20)
    ap.add_argument(
        '--period', type=float, default=0.05, help='wall or loop time between rounds [s]'
    )
    ap.add_argument('--burst', type=int, default=100, help='messages per burst')
    ap.add_argument('--bursts', type=int, default=3, help='bursts in the run')
    ap.add_argument('--burst-rate', type=float, default=0.0, help='[Hz] (0: 10 / h)')
    ap.add_argument('--start-stamp', type=int, default=200_000_000, help='[ns]')
    ap.add_argument('--sample-period', type=float, default=1e-3, help='h [s]')
    ap.add_argument('--realtime', action='store_true')
    ap.add_argument('--out', type=Path, required=True)
    a = ap.parse_args(argv)
    kinds = [k for k in a.kinds.split(',') if k]
    try:
        for t in a.topic:
            kinds_for(t)
    except ConfigError as exc:
        print(f'garbage: error: {exc}', file=sys.stderr)
        return 2
    spec = GarbageSpec(
        topics=list(a.topic),
        kinds=kinds,
        rounds=a.rounds,
        period=a.period,
        burst=a.burst,
        burst_rate=a.burst_rate,
        bursts=a.bursts,
        start_stamp=a.start_stamp,
        sample_period=a.sample_period,
        realtime=a.realtime,
    )
    return run(spec, a.out)


if __name__ == '__main__':
    raise SystemExit(main())
