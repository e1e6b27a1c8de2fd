"""The controller-kill episode N times, with the wall times of the last state, kill and trip.

Issue 13, item 5: in 2 of about 12 controller-kill runs the watchdog tripped 1.0 s after the
last state instead of 0.2 s.  Each episode: a lockstep run with a 0.2 s watchdog, the
controller SIGKILLed at step 300, the run stopped once the plant reported the trip.  One JSON
line per episode: the trip latency, the kill and the trip relative to the last state
(``time.monotonic`` and ``perf_counter`` are the same clock here), the last flow-control hold
and the plant's counters.

    python -m tests.faults.watchdog_episodes 30 > out/watchdog_episodes.jsonl
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path

from servo_ros.ros.launcher import LoopRun
from servo_ros.ros.run_options import RunOptions
from tests.faults.helpers import ERROR, StatusLog, params_file, steps, wait_for

WATCHDOG = 0.2
KILL_AT = 300


def episode(tmp: Path) -> dict[str, object]:
    extra = params_file(tmp / 'wd.yaml', {'plant': {'watchdog_timeout': WATCHDOG}})
    opts = RunOptions(
        scenario='large_step',
        duration=60.0,
        extra_files=(extra,),
        bag=tmp / 'bag',
        run_dir=tmp / 'run',
    )
    log = StatusLog()
    with LoopRun(opts, on_status=log) as lr:
        lr.wait_ready()
        wait_for(lr, lambda: steps(lr) >= KILL_AT, 60, f'{KILL_AT} steps')
        t_kill = time.monotonic()
        lr.kill('controller')
        t_killed = time.monotonic()
        wait_for(
            lr,
            lambda: log.first('plant', ERROR, 'watchdog', after=t_kill - log.t0) is not None,
            10,
            'the watchdog ERROR',
        )
    pl = lr.summaries()['plant']
    wall = pl['trip_wall'][0]
    out: dict[str, object] = {
        'latency_s': pl['trips'][0][1],
        'kill_after_state_s': t_kill - wall['state'],
        'killed_after_state_s': t_killed - wall['state'],
        'trip_after_kill_s': wall['trip'] - t_kill,
        'counters': pl['counters'],
    }
    if wall['hold_end'] is not None:
        out['hold_s'] = wall['hold_end'] - wall['hold_start']
        out['hold_end_before_state_s'] = wall['state'] - wall['hold_end']
    return out


def main(argv: list[str]) -> int:
    n = int(argv[0]) if argv else 30
    for i in range(n):
        with tempfile.TemporaryDirectory(prefix='servo_ros_wd_') as tmp:
            try:
                res = episode(Path(tmp))
            except Exception as exc:  # report and go on: one failed set-up is one line
                res = {'error': f'{type(exc).__name__}: {exc}'}
        print(json.dumps({'episode': i, **res}), flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
