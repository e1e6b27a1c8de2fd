"""``servo-ros replay BAG --foxglove [PORT]``: the bag served to Foxglove, with playback controls.

No ROS graph: :class:`~servo_ros.viewer.playback.BagServer` reads the bag and serves it on
``ws://127.0.0.1:PORT`` (8765 by default; 0: any free port, printed on stderr) until
Ctrl-C (SIGINT/SIGTERM, exit status 0, then the summary).  ``--rate`` is the initial speed,
``--start-offset`` / ``--duration`` the range served, ``--topics`` the topics; the options of
a ROS replay (``--open-loop``, ``--loop``, ``--domain``, ``--wait-subscribers``, ...) do not
apply and are refused with a one-line error (exit 2).
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from typing import Any

from servo_ros.cli.output import print_json, table
from servo_ros.errors import ConfigError
from servo_ros.extras import require

__all__ = ['run_foxglove']

_ROS_ONLY = (
    ('open_loop', '--open-loop'),
    ('loop', '--loop'),
    ('domain', '--domain'),
    ('wait_subscribers', '--wait-subscribers'),
    ('params_file', '--params-file'),
    ('scenario', '--scenario'),
    ('run_dir', '--run-dir'),
)


def run_foxglove(args: argparse.Namespace) -> int:
    """Serve the bag until Ctrl-C; returns the exit status (0)."""
    require('foxglove', '--foxglove')
    from servo_ros.viewer.playback import BagServer, ServeOptions

    given = [flag for attr, flag in _ROS_ONLY if getattr(args, attr, None)]
    if given:
        msg = f'--foxglove serves the bag without ROS: {", ".join(given)} does not apply'
        raise ConfigError(msg)
    topics: tuple[str, ...] = args.topics or ()
    opts = ServeOptions(
        bag=args.bag,
        port=args.foxglove,
        speed=args.rate,
        start_offset=args.start_offset,
        duration=args.duration,
        topics=topics,
        play=args.play,
    )
    stop = threading.Event()
    old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    for s in old:
        signal.signal(s, lambda *_: stop.set())
    try:
        srv = BagServer(opts)
        try:
            print(
                f'servo-ros replay: {opts.bag} ({srv.message_count} messages on '
                f'{len(srv.types)} topics, '
                f'{(srv.end - srv.start) / 1e9:g} s) on ws://127.0.0.1:{srv.port} '
                f'({"playing" if opts.play else "paused"}; Foxglove: Open connection; '
                'Ctrl-C ends)',
                file=sys.stderr,
                flush=True,
            )
            srv.serve(stop.is_set)
        finally:
            srv.stop()
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    out = srv.summary()
    if args.json:
        print_json(out)
    else:
        _print(out)
    return 0


def _print(out: dict[str, Any]) -> None:
    keys = ('bag', 'port', 'range_s', 'requests', 'refused_requests', 'seeks', 'status')
    table([(k, out[k]) for k in keys], header=('replay --foxglove', 'value'))
    table(list(out['sent'].items()), header=('topic', 'sent'))
