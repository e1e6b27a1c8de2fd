"""Fault 3: the plant is killed (SIGKILL) mid-run.

The controller detects the stale state within ``stale_timeout`` (wall), reports it (WARN on
``/diagnostics``) and holds: it publishes no command (the safe output of a controller whose
plant is gone: nothing to act on) and does not integrate -- ``u_c``, the integral stage's
output, keeps the value it had at the last answered state (no windup on missing data).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import pytest

from servo_ros.ros.launcher import LoopRun
from servo_ros.ros.run_options import RunOptions
from tests.faults.helpers import (
    WARN,
    Seen,
    StatusLog,
    live_pids,
    params_file,
    report,
    steps,
    wait_for,
)

pytestmark = [pytest.mark.ros, pytest.mark.faults]

STALE = 0.1
"""[s] controller stale timeout (the default 50 ms trips on scheduling stalls of a loaded
2-core machine while the plant is alive; after the kill the level must stay WARN anyway)."""
SLACK = 0.3
"""[s] detection is a poll due at ``t_state + STALE``; a loaded machine runs it late."""
REPORT_PERIOD = 0.5
"""[s] ``/diagnostics`` period: the controller's change to WARN goes out at its next periodic
report (``spin_nodes`` calls ``publish_diagnostics`` only when the period is due;
docs/nodes.md's "at once on a level change" holds only for nodes that force a report, like the
plant's watchdog)."""
HOLD = 1.5
"""[s] how long the held state is watched."""


def _kill_plant(tmp: Path, realtime: bool) -> dict[str, Any]:
    extra = params_file(tmp / 'p.yaml', {'controller': {'stale_timeout': STALE}})
    opts = RunOptions(
        scenario='large_step',
        duration=600.0,
        realtime=realtime,
        extra_files=(extra,),
        run_dir=tmp / 'run',
    )
    log = StatusLog()
    with LoopRun(opts, on_status=log) as lr:
        lr.wait_ready()
        wait_for(lr, lambda: steps(lr) >= 1000, 60, '1000 steps')
        t_kill = time.monotonic() - log.t0
        lr.kill('plant')
        took = wait_for(
            lr,
            lambda: log.first('controller', WARN, 'stale', after=t_kill) is not None,
            10,
            'the stale WARN',
        )
        warn = log.first('controller', WARN, 'stale', after=t_kill)
        assert warn is not None
        lr.spin(HOLD)
        held = [s for s in log.of('controller') if s.t >= warn.t]
        lr.stop(['controller', 'reference', 'monitor'])
        alive_codes = {n: lr.exit_codes[n] for n in ('controller', 'reference', 'monitor')}
        summaries = lr.summaries()
    assert live_pids(lr.run_dir) == []
    return {
        'warn': warn,
        'took': took,
        'held': held,
        'codes': alive_codes,
        'controller': summaries['controller'],
        't_kill': t_kill,
        'log': log,
    }


def _check(r: dict[str, Any], what: str) -> None:
    warn: Seen = r['warn']
    held: list[Seen] = r['held']
    # detected within the stale timeout, reported at the next periodic report
    assert warn.t - r['t_kill'] < STALE + REPORT_PERIOD + SLACK
    assert 'holding' in warn.message and 'no integration' in warn.message
    # it stays WARN (never back to OK without states) ...
    assert held and all(s.level == WARN for s in held)
    # ... holds u_c (no windup) and publishes nothing more after it went stale
    u_c = {s.values['u_c'] for s in held}
    assert len(u_c) == 1
    ctl = r['controller']
    assert ctl['counters']['commands'] == int(warn.values['count.commands'])
    assert {s.values['count.commands'] for s in held} == {warn.values['count.commands']}
    # /diagnostics prints 12 significant digits: equal to that rounding
    assert float(ctl['u_c']) == pytest.approx(float(u_c.pop()), rel=1e-11, abs=1e-300)
    assert ctl['counters']['stale_events'] >= 1
    # every other node survives the plant
    assert r['codes'] == {'controller': 0, 'reference': 0, 'monitor': 0}
    report(
        what,
        stale_detected_after_s=warn.t - r['t_kill'],
        u_c_held=float(ctl['u_c']),
        commands_after_warn=ctl['counters']['commands'] - int(warn.values['count.commands']),
    )


@pytest.mark.fast_faults
def test_controller_holds_when_the_plant_dies(tmp_path: Path) -> None:
    _check(_kill_plant(tmp_path, realtime=False), 'plant SIGKILL (lockstep)')


def test_controller_holds_when_the_plant_dies_in_real_time(tmp_path: Path) -> None:
    _check(_kill_plant(tmp_path, realtime=True), 'plant SIGKILL (real time)')
