"""``servo-ros replay``: republish a bag with its recorded timing, or drive a live controller.

``servo-ros replay BAG [--rate R] [--topics T1,T2] [--loop] [--start-offset S]
[--duration S] [--open-loop] [--json]`` republishes the recorded topics raw (the stored CDR
bytes), with the log-time spacing divided by ``--rate`` and each topic's recorded QoS, and
publishes ``/clock`` itself from the log times (the recorded ``/clock`` is skipped: two
clocks would fight).  See :mod:`servo_ros.nodes.player` for the rules.

* **Domain.**  Without ``--domain`` every replay gets its own ``ROS_DOMAIN_ID`` (the
  launcher's lock-file allocation, so it never meets a concurrent run or test) and
  localhost discovery (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` unless set).  With
  ``--domain N`` it joins domain N as it is (no lock, the environment's discovery range):
  that is how to replay into one's own graph, e.g. the domain id ``servo-ros run`` printed.
* **Waiting.**  ``--wait-subscribers N`` holds the start until every publisher has N
  matched subscriptions (e.g. a recorder started first), at most ``--wait-timeout`` s.
* **Open loop** (``--open-loop``): only the plant's outputs are replayed
  (``/turntable/joint_states``, the player's ``/clock``, and ``/reference``) into a live
  controller and monitor, started like the launcher starts its nodes (one process each,
  own process group, ``--params-file`` of the scenario named in the bag, sim time in
  lockstep); their ``/turntable/command``, ``/controller/state`` and ``/monitor/lyapunov``
  are captured and compared, stamp by stamp, with the recorded ones.  In lockstep the
  controller sees the very inputs it saw, so its commands must be bit-identical.
  ``--topics`` and ``--loop`` do not apply.  The bag stores the scenario name only, so give
  the recorded run's ``--params-file`` files again if it had any.
* ``--foxglove [PORT]``: the bag served to Foxglove with playback controls instead, no ROS
  (:mod:`servo_ros.cli.replay_foxglove`).
* Ctrl-C (SIGINT/SIGTERM) stops at once (exit 130, the summary so far is still printed).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

import numpy as np
import yaml

from servo_ros.bag import BagReader, info
from servo_ros.cli.common import add_foxglove_arg, existing_dir, float_in, int_in, topic_list
from servo_ros.cli.output import print_json, table
from servo_ros.core.config import load_scenario
from servo_ros.errors import ConfigError, TransportError, check_int_range
from servo_ros.interface import CLOCK, STARTUP_TIMEOUT
from servo_ros.ros.dds_profile import profile_env, profile_xml_for
from servo_ros.ros.spawn import spawn, stop_groups

__all__ = ['LiveNodes', 'add_parser', 'compare_streams', 'run']

LIVE_NODES = ('controller', 'monitor')
GRACE = 5.0
"""Wall time [s] a live node gets to exit after SIGINT (then SIGTERM, then SIGKILL)."""


def add_parser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        'replay', help=f'republish a bag (timing, QoS, /{CLOCK}) or drive a controller'
    )
    p.add_argument('bag', type=Path, metavar='BAG', help='bag directory')
    p.add_argument(
        '--rate',
        type=float_in(0.0, None, lo_open=True),
        default=1.0,
        metavar='R',
        help='speed factor (default 1)',
    )
    p.add_argument(
        '--topics', type=topic_list, metavar='T1,T2', help='republish only these topics'
    )
    p.add_argument('--loop', action='store_true', help='repeat until Ctrl-C')
    p.add_argument(
        '--start-offset', type=float_in(0.0), default=0.0, metavar='S', help='skip the first S s'
    )
    p.add_argument(
        '--duration',
        type=float_in(0.0),
        default=0.0,
        metavar='S',
        help='play S s of the bag (0: all)',
    )
    p.add_argument(
        '--open-loop',
        action='store_true',
        help='replay the plant outputs into a live controller and monitor, compare commands',
    )
    p.add_argument('--scenario', metavar='NAME', help='open loop: scenario (default: the bag)')
    p.add_argument(
        '--params-file',
        action='append',
        default=[],
        metavar='FILE',
        help='open loop: extra parameter file for the live nodes (repeatable)',
    )
    p.add_argument(
        '--domain', type=int_in(0, 232), metavar='N', help='join ROS domain N (default: own)'
    )
    p.add_argument(
        '--wait-subscribers',
        type=int_in(0),
        default=0,
        metavar='N',
        help='start once every publisher has N matched subscriptions',
    )
    p.add_argument(
        '--wait-timeout',
        type=float_in(0.0, None, lo_open=True),
        default=STARTUP_TIMEOUT,
        metavar='S',
        help=f'longest wait for them or the live nodes (default {STARTUP_TIMEOUT:g})',
    )
    p.add_argument(
        '--flow-window',
        type=int_in(1),
        default=100,
        metavar='W',
        help='flow control window [samples] (default 100)',
    )
    p.add_argument(
        '--ack-timeout',
        type=float_in(0.0),
        default=5.0,
        metavar='S',
        help='at the end, wait up to S s for the reliable readers to acknowledge (default 5)',
    )
    p.add_argument(
        '--run-dir', type=existing_dir, metavar='DIR', help='open loop: keep node logs here'
    )
    add_foxglove_arg(p, serves='serve the bag to Foxglove, with playback controls, no ROS,')
    p.add_argument('--play', action='store_true', help='--foxglove: start playing at once')
    p.add_argument('--json', action='store_true', help='print JSON on stdout')
    p.set_defaults(func=run)


# -- live nodes (open loop) ----------------------------------------------------------------
class LiveNodes:
    """Controller and monitor processes, started as the launcher starts its nodes.

    ``python -m servo_ros.nodes.<name> --ros-args --params-file <run dir>/params.yaml``
    (``-p use_sim_time:=true`` in lockstep), each in its own process group, in domain
    ``domain_id``, with the launcher's Fast DDS profile (``<run dir>/fastdds.xml``, unless
    the environment names one: :func:`~servo_ros.ros.dds_profile.profile_env`); stopped
    with SIGINT, then SIGTERM, then SIGKILL.
    """

    def __init__(
        self, values: Any, *, mode: str, domain_id: int, run_dir: Path, localhost: bool
    ) -> None:
        self.values = values
        self.mode = mode
        self.domain_id = domain_id
        self.run_dir = run_dir
        self.localhost = localhost
        self.procs: dict[str, subprocess.Popen[bytes]] = {}
        self.exit_codes: dict[str, int] = {}
        self.profile = self.run_dir / 'fastdds.xml'

    def start(self) -> None:
        """Write the parameter and profile files and start every node."""
        self.run_dir.mkdir(parents=True, exist_ok=True)
        doc: dict[str, Any] = {}
        for node, vals in self.values.items():
            out: dict[str, Any] = {}
            for k, v in vals.items():
                v = self.mode if k == 'mode' else v
                if isinstance(v, tuple):
                    if not v:
                        continue  # an empty array has no type in a ROS parameter file
                    v = list(v)
                out[k] = v
            doc[node] = {'ros__parameters': out}
        params = self.run_dir / 'params.yaml'
        params.write_text(yaml.safe_dump(doc, sort_keys=True))
        env = dict(os.environ)
        env.update(
            ROS_DOMAIN_ID=str(self.domain_id),
            SERVO_ROS_RUN_DIR=str(self.run_dir),
            PYTHONUNBUFFERED='1',
        )
        if self.localhost:
            env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
        self.profile.write_text(profile_xml_for(env))
        env.update(profile_env(env, self.profile))
        ros = ['--ros-args', '--params-file', str(params)]
        if self.mode == 'lockstep':
            ros += ['-p', 'use_sim_time:=true']
        for n in LIVE_NODES:
            with (self.run_dir / f'{n}.log').open('ab') as log:
                cmd = [sys.executable, '-m', f'servo_ros.nodes.{n}', *ros]
                self.procs[n] = spawn(cmd, env, stdout=log, stderr=subprocess.STDOUT)

    def log_tail(self, name: str) -> str:
        """Last lines of a node's log."""
        with contextlib.suppress(OSError):
            text = (self.run_dir / f'{name}.log').read_text(errors='replace').strip()
            return ' | '.join(text.splitlines()[-3:])
        return ''

    def check(self) -> None:
        """TransportError if a node has exited (they only end when told to)."""
        for n, p in self.procs.items():
            rc = p.poll()
            if rc is not None:
                msg = f'live {n} exited with status {rc}: {self.log_tail(n)}'
                raise TransportError(msg)

    def stop(self) -> None:
        """SIGINT to every process group, SIGTERM after :data:`GRACE`, SIGKILL after 2 s."""
        names = list(self.procs)
        codes = stop_groups([self.procs[n] for n in names], grace=GRACE)
        self.exit_codes.update(zip(names, codes, strict=True))


# -- comparison ----------------------------------------------------------------------------
def _by_stamp(payloads: list[bytes]) -> dict[int, bytes]:
    from servo_ros.cdr import decode_joint_states

    if not payloads:
        return {}
    stamps = decode_joint_states(payloads).stamp_ns.tolist()
    out: dict[int, bytes] = {}
    for s, b in zip(stamps, payloads, strict=True):
        out.setdefault(int(s), b)  # a repeated stamp: the first answer counts
    return out


def compare_streams(recorded: list[bytes], live: list[bytes]) -> dict[str, Any]:
    """Compare two JointState streams stamp by stamp.

    Returns counts (``recorded``, ``live``, ``compared`` = stamps in both, ``identical`` =
    equal payload bytes, ``only_recorded``, ``only_live``), ``max_abs_diff`` over every value
    of the compared messages, and ``first_difference_s`` (stamp [s] of the first compared
    message whose bytes differ, None if none).
    """
    from servo_ros.cdr import decode_joint_states

    a, b = _by_stamp(recorded), _by_stamp(live)
    common = sorted(set(a) & set(b))
    same = [a[s] == b[s] for s in common]
    diff = 0.0
    if common and not all(same):
        ja = decode_joint_states([a[s] for s in common])
        jb = decode_joint_states([b[s] for s in common])
        for f in ('position', 'velocity', 'effort'):
            x, y = getattr(ja, f), getattr(jb, f)
            if x.shape == y.shape and x.size:
                d = np.abs(x - y)
                diff = max(diff, float(np.nanmax(d)) if np.any(~np.isnan(d)) else 0.0)
            elif x.shape != y.shape:
                diff = float('inf')
    first = next((s for s, ok in zip(common, same, strict=True) if not ok), None)
    return {
        'recorded': len(recorded),
        'live': len(live),
        'compared': len(common),
        'identical': int(sum(same)),
        'only_recorded': len(set(a) - set(b)),
        'only_live': len(set(b) - set(a)),
        'max_abs_diff': diff,
        'first_difference_s': None if first is None else first / 1e9,
    }


def _recorded(bag: Path, topics: tuple[str, ...]) -> dict[str, list[bytes]]:
    with BagReader(bag) as r:
        present = [t for t in topics if t in r.topics]
        data = r.read_topics(present, sort=False)
    return {t: data[t].data if t in data else [] for t in topics}


# -- the command ---------------------------------------------------------------------------
def _options(args: argparse.Namespace) -> Any:
    from servo_ros.bag.replay import ReplayOptions
    from servo_ros.nodes.player import CAPTURE_TOPICS, OPEN_LOOP_TOPICS

    topics: tuple[str, ...] = args.topics or ()
    common: dict[str, Any] = {
        'bag': args.bag,
        'rate': args.rate,
        'start_offset': args.start_offset,
        'duration': args.duration,
        'wait_subscribers': args.wait_subscribers,
        'wait_timeout': args.wait_timeout,
        'flow_window': args.flow_window,
    }
    if args.open_loop:
        if topics or args.loop:
            msg = '--open-loop replays the plant outputs only: --topics and --loop do not apply'
            raise ConfigError(msg)
        return ReplayOptions(
            **common,
            topics=OPEN_LOOP_TOPICS,
            ack_timeout=0.0,  # the live answers confirm the delivery
            capture=CAPTURE_TOPICS,
            wait_nodes=LIVE_NODES,
        )
    return ReplayOptions(**common, topics=topics, loop=args.loop, ack_timeout=args.ack_timeout)


DRAIN_QUIET = 5.0
"""Open loop: the live answers count as complete after this long [s] without a new one.
Longer than Fast DDS's default heartbeat period (3 s): under a profile of the user's own, a
lost answer is resent at its writer's next heartbeat, and must still count."""
DRAIN_LIMIT = 30.0
"""Open loop: the longest wait [s] for the live answers after the last state."""


def _drain(player: Any, stop: Any, expected: dict[str, int]) -> float:
    """Spin until every captured topic has its ``expected`` number of live answers, or none
    came for :data:`DRAIN_QUIET` (at most :data:`DRAIN_LIMIT`); the wall time waited [s]."""
    t0 = time.monotonic()
    t_end = t0 + DRAIN_LIMIT
    last, quiet = -1, t0
    while not stop.is_set and time.monotonic() < t_end:
        counts = {t: len(v) for t, v in player.captured.items()}
        if all(counts[t] >= n for t, n in expected.items()):
            break
        if sum(counts.values()) != last:
            last, quiet = sum(counts.values()), time.monotonic()
        elif time.monotonic() - quiet > DRAIN_QUIET:
            break
        player.spin_for(0.05, stop)
    return time.monotonic() - t0


@contextlib.contextmanager
def _profile(live: LiveNodes | None) -> Iterator[None]:
    """The in-process player under the live nodes' Fast DDS profile (open loop), restored
    after: it writes the states the live controller answers, and a lost one would wait for
    a default 3 s heartbeat.  Fast DDS reads the profile once per process, when its first
    participant is made."""
    add = profile_env(os.environ, live.profile) if live is not None else {}
    old = {k: os.environ.get(k) for k in add}
    os.environ.update(add)
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def run(args: argparse.Namespace) -> int:
    """Replay; returns the exit status (0 done, 130 after Ctrl-C)."""
    if args.foxglove is not None:
        from servo_ros.cli.replay_foxglove import run_foxglove

        return run_foxglove(args)
    if args.play:
        msg = '--play applies to --foxglove only'
        raise ConfigError(msg)
    from servo_ros.ros.domain import allocate_domain

    opts = _options(args)
    meta = info(opts.bag)  # BagError / BagFormatError: one line, exit 2
    span_s = meta.duration_ns / 1e9
    if opts.start_offset > span_s:
        msg = f'parameter start_offset = {opts.start_offset!r} is beyond the bag ({span_s:g} s)'
        raise ConfigError(msg)
    live: LiveNodes | None = None
    lock: IO[str] | None = None
    keep, ok = args.run_dir is not None, False
    if args.domain is not None:
        did = check_int_range('domain', args.domain, 0, 232)
    else:
        did, lock = allocate_domain()
        os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    try:
        if args.open_loop:
            cd = meta.custom_data
            name = args.scenario or cd.get('servo_ros.scenario') or 'large_step'
            scn = load_scenario(name, extra_files=args.params_file)
            run_dir = args.run_dir or Path(tempfile.mkdtemp(prefix='servo_ros_replay_'))
            mode = cd.get('servo_ros.mode', 'lockstep')
            live = LiveNodes(
                scn.values, mode=mode, domain_id=did, run_dir=run_dir, localhost=lock is not None
            )
            live.start()
        with _profile(live):
            out, interrupted = _play(opts, did, live, meta)
        ok = True
    finally:
        if live is not None:
            live.stop()
            if keep or not ok:
                print(f'servo-ros replay: node logs in {live.run_dir}', file=sys.stderr)
            else:
                shutil.rmtree(live.run_dir, ignore_errors=True)
        if lock is not None:
            lock.close()
    if live is not None and 'open_loop' in out:
        out['open_loop']['exit_codes'] = dict(live.exit_codes)
    if args.json:
        print_json(out)
    else:
        _print(out)
    return 130 if interrupted else 0


def _play(opts: Any, did: int, live: LiveNodes | None, meta: Any) -> tuple[dict[str, Any], bool]:
    """Run the player in-process in domain ``did``; (summary, interrupted)."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    from servo_ros.nodes.player import CAPTURE_TOPICS, Player
    from servo_ros.ros.spinning import StopFlag

    stop = StopFlag()
    restore = stop.install()
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=did, signal_handler_options=SignalHandlerOptions.NO)
    player = None
    try:
        player = Player(opts, context=ctx)
        n_sel = sum(player.selected.values())
        print(
            f'servo-ros replay: {opts.bag} ({n_sel} messages on {len(player.selected)} topics, '
            f'{meta.duration_ns / 1e9:g} s) at rate {opts.rate:g}, ROS_DOMAIN_ID={did}'
            + (', open loop' if live is not None else ''),
            file=sys.stderr,
            flush=True,
        )
        res = player.play(stop, check=live.check if live is not None else None)
        out: dict[str, Any] = {'bag': str(opts.bag), 'domain_id': did, 'rate': opts.rate}
        out.update(res.to_dict())
        if live is not None:
            rec = _recorded(opts.bag, CAPTURE_TOPICS)
            drain_s = _drain(player, stop, {t: len(rec[t]) for t in CAPTURE_TOPICS})
            cmp = {t: compare_streams(rec[t], player.captured[t]) for t in CAPTURE_TOPICS}
            c0 = cmp[CAPTURE_TOPICS[0]]
            out['open_loop'] = {
                'run_dir': str(live.run_dir),
                'drain_s': drain_s,
                'commands_identical': bool(c0['compared']) and c0['identical'] == c0['compared'],
                'comparison': cmp,
            }
        interrupted = res.interrupted or stop.is_set
        out['interrupted'] = interrupted
        return out, interrupted
    finally:
        if player is not None:
            player.destroy_node()
        ctx.try_shutdown()
        restore()


def _print(out: dict[str, Any]) -> None:
    rows: list[tuple[str, object]] = [
        (k, out[k])
        for k in (
            'bag',
            'domain_id',
            'rate',
            'passes',
            'bag_span_s',
            'wall_s',
            'max_lateness_s',
            'flow_wait_s',
            'flow_timeouts',
            'interrupted',
        )
    ]
    table(rows, header=('replay', 'value'), title='servo-ros replay')
    table(
        [(t, n, out['qos'].get(t, '')) for t, n in out['published'].items()],
        header=('topic', 'published', 'QoS offered'),
    )
    for t, why in out['skipped'].items():
        print(f'skipped {t}: {why}')
    ol = out.get('open_loop')
    if ol:
        keys = ('recorded', 'live', 'compared', 'identical', 'max_abs_diff', 'first_difference_s')
        table(
            [(t, *(c[k] for k in keys)) for t, c in ol['comparison'].items()],
            header=('live vs recorded', *keys),
            title='Open loop: live controller and monitor vs the recording',
        )
        verdict = 'bit-identical' if ol['commands_identical'] else 'NOT identical'
        print(f'commands: {verdict}')
