"""Fault 1: the controller is killed (SIGKILL) mid-run and restarted (lockstep, with bag).

One run (module fixture), several asserted outcomes: the plant's watchdog zeroes the drive
within its timeout, ``/diagnostics`` says ERROR and why, the recorder keeps recording, the
restarted controller resumes the loop with no drive jump beyond the clamp, and the bag holds
the whole episode.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest

from servo_ros.core.config import load_scenario
from servo_ros.offline.checks import run_checks
from servo_ros.offline.record import RunRecord, load_run
from servo_ros.ros.launcher import LoopRun
from servo_ros.ros.run_options import RunOptions
from servo_ros.ros.summary import run_summary
from tests.faults.helpers import (
    ERROR,
    OK,
    StatusLog,
    live_pids,
    params_file,
    plant_log,
    report,
    require,
    steps,
    wait_for,
)

# In the fast subset of make test again (issue 13).  The late trips (1.0 s, 2.0 s, 2.95 s after
# the last state instead of 0.2 s) and the second trip after the restart came from Fast DDS's
# shared-memory transport, which rmw_fastrtps added back under LOCALHOST despite the launcher's
# UDP-only profile: a send to the dead controller's full shared-memory port waits for its 1 s
# health check inside the plant's publish() (seen: trip 2.003 s, max_command_wait_s 1.001).
# 9 rounds of this module + the plant and plant-kill restart tests under two `yes` (load 4-5):
# with shared memory 4 rounds failed, with the nodes on UDP only (dds_profile.LOCALHOST_XML)
# none; every trip 0.200-0.203 s.
pytestmark = [pytest.mark.ros, pytest.mark.faults, pytest.mark.fast_faults]

WATCHDOG = 0.2
"""[s] Short enough to see, long enough not to trip on the scheduling stalls of a loaded
2-core machine (up to ~0.3 s were seen with 50 ms; the loop must not trip before the kill)."""
SLACK = 0.25
"""[s] A trip is detected by a poll scheduled at ``t_state + WATCHDOG``; a loaded machine
runs it up to this late (same bound as the node tests)."""
KILL_AT = 300
"""Step at which the controller dies: in the transient of the 0.5 deg step, where the drive
is large (the integral stage is saturated), so that zeroing it is visible."""
DURATION = 60.0
"""[s] simulated, longer than needed: the run is stopped (SIGINT) once the restarted loop has
run AFTER_RESUME steps.  The outage lasts as long as the restart takes (wall time, 1.5-7 s
here, at 1 kHz zero-drive steps)."""
AFTER_RESUME = 4000
"""Steps run after the restart before the run is stopped: the loop settles from the error the
outage left within ~2 s."""


@dataclass
class Episode:
    lr: LoopRun
    log: StatusLog
    summary: dict[str, Any]
    t_kill: float
    t_error_seen: float
    t_respawn: float
    t_ok: float
    steps_at_kill: int
    recorded_during_outage: list[int]
    rec: RunRecord
    clamp: float
    drive_limit: float


@pytest.fixture(scope='module')
def episode(tmp_path_factory: pytest.TempPathFactory) -> Episode:
    tmp = tmp_path_factory.mktemp('controller_kill')
    extra = params_file(tmp / 'wd.yaml', {'plant': {'watchdog_timeout': WATCHDOG}})
    opts = RunOptions(
        scenario='large_step',
        duration=DURATION,
        extra_files=(extra,),
        bag=tmp / 'bag',
        run_dir=tmp / 'run',
    )
    log = StatusLog()
    recorded: list[int] = []
    with LoopRun(opts, on_status=log) as lr:
        lr.wait_ready()
        wait_for(lr, lambda: steps(lr) >= KILL_AT, 60, f'{KILL_AT} steps')
        n_kill = steps(lr)
        t_kill = time.monotonic() - log.t0
        lr.kill('controller')
        wait_for(
            lr,
            lambda: log.first('plant', ERROR, 'watchdog', after=t_kill) is not None,
            10,
            'the watchdog ERROR on /diagnostics',
        )
        t_err = time.monotonic() - log.t0
        # the recorder, still running, counts what it records (2 Hz diagnostics)
        mark = len(log.seen)
        lr.spin(1.2)
        recorded = [
            int(s.values.get('count.recorded', '0'))
            for s in log.seen[mark:]
            if s.node == 'recorder'
        ]
        t_respawn = time.monotonic() - log.t0
        lr.spawn('controller')
        wait_for(
            lr,
            lambda: log.first('plant', OK, after=t_respawn) is not None,
            60,
            'the plant back in lockstep (OK)',
        )
        t_ok = log.first('plant', OK, after=t_respawn)
        require(t_ok is not None, 'no OK status')
        assert t_ok is not None
        k_ok = int(t_ok.values['steps'])
        wait_for(lr, lambda: steps(lr) >= k_ok + AFTER_RESUME, 120, 'the resumed run')
    # leaving the block stops every node with SIGINT: they drain, write their summaries and
    # the recorder finalises the bag
    summary = run_summary(lr)
    assert live_pids(lr.run_dir) == []
    scn = load_scenario('large_step', extra_files=(extra,))
    return Episode(
        lr=lr,
        log=log,
        summary=summary,
        t_kill=t_kill,
        t_error_seen=t_err,
        t_respawn=t_respawn,
        t_ok=t_ok.t,
        steps_at_kill=n_kill,
        recorded_during_outage=recorded,
        rec=load_run(tmp / 'bag'),
        clamp=scn.loop.integral.clamp,
        drive_limit=scn.loop.plant.drive_limit,
    )


def _outage(log: dict[str, np.ndarray], after: int) -> tuple[int, int]:
    """First zero-drive step after ``after`` (the trip) and the first commanded one after it."""
    zero = (log['drive'] == 0.0) & (log['applied'] == 0.0)
    k0 = after + int(np.argmax(zero[after:]))
    k1 = k0 + int(np.argmin(zero[k0:]))
    return k0, k1


def test_watchdog_zeroes_the_drive_within_its_timeout(episode: Episode) -> None:
    pl = episode.lr.summaries()['plant']
    assert pl['counters']['watchdog_trips'] == 1
    t_trip, latency = pl['trips'][0]
    assert WATCHDOG <= latency < WATCHDOG + SLACK
    log = plant_log(episode.lr.run_dir)
    k0, k1 = _outage(log, 10)
    assert k0 == round(t_trip / 1e-3)  # the trip step is the first zero-drive step
    assert k0 >= episode.steps_at_kill
    assert not np.any(log['drive'][10:k0] == 0.0)  # it drove until the kill
    assert np.all(log['applied'][k0:k1] == 0.0)  # and nothing while no controller answered
    assert k1 - k0 > 500  # the outage lasted (wall pace, 1 kHz) until the restart


def test_diagnostics_report_error_naming_the_cause(episode: Episode) -> None:
    err = episode.log.first('plant', ERROR, 'watchdog', after=episode.t_kill)
    assert err is not None
    assert 'no valid command' in err.message and 'drive set to 0' in err.message
    # seen live, within the watchdog timeout plus the scheduling slack of the kill
    assert err.t - episode.t_kill < WATCHDOG + SLACK + 0.5
    back = episode.log.first('plant', OK, after=err.t)
    assert back is not None  # and OK again after the restart
    assert any('watchdog tripped 1 time' in a for a in episode.summary['alarms'])
    # the bag holds the same report
    assert any('servo_ros/plant' in a and 'watchdog' in a for a in episode.rec.alarms())


def test_recorder_keeps_recording_during_the_outage(episode: Episode) -> None:
    n = episode.recorded_during_outage
    assert len(n) >= 2 and n[-1] > n[0]  # zero-drive states and /clock go on being recorded
    assert episode.lr.exit_codes['recorder'] == 0


def test_restart_resumes_bumplessly(episode: Episode) -> None:
    pl = episode.lr.summaries()['plant']
    assert pl['counters']['watchdog_resumes'] >= 1
    assert pl['counters']['watchdog_trips'] == 1  # no second trip after the restart
    log = plant_log(episode.lr.run_dir)
    _, k1 = _outage(log, 10)
    drive, applied = log['drive'], log['applied']
    # no command ever exceeds the integral clamp (|u2| <= clamp bounds the drive) ...
    assert float(np.max(np.abs(drive))) <= episode.clamp
    assert float(np.max(np.abs(applied))) <= episode.drive_limit
    # ... so the jump from the watchdog's 0 to the restarted controller's first command and
    # every step-to-step change stay within the clamp
    assert abs(drive[k1] - drive[k1 - 1]) <= episode.clamp
    assert float(np.max(np.abs(np.diff(drive[k1:])))) <= episode.clamp
    # the restarted controller drives the table back: settled within 1 arcsec at the end
    assert drive.size - k1 >= AFTER_RESUME - 1000  # (the status that started the count lags)
    assert episode.summary['converged'] is True
    assert abs(episode.summary['final_error_arcsec']) < 1.0


def test_bag_shows_the_whole_episode(episode: Episode) -> None:
    rec, pl = episode.rec, episode.lr.summaries()['plant']
    st = rec.stamps
    # every state of the run, the zero-drive ones included (and the last one published when
    # the run was stopped, which no step followed: it is not in the plant's log)
    n = pl['steps']
    assert st.size == n + 1
    assert np.array_equal(st, np.arange(n + 1) * 1_000_000)
    log = plant_log(episode.lr.run_dir)
    state = rec.topics['state']
    assert np.array_equal(state.column('table', 'position')[:n], log['theta'])
    k0, k1 = _outage(log, 10)
    cmd = set(rec.topics['command'].stamp_ns.tolist())
    missing = [k for k in range(n) if k * 1_000_000 not in cmd]
    # the first unanswered state is the trip step, or the step before it when the SIGKILL
    # landed between the dead controller's sends of its last command to the plant and to the
    # recorder (a killed writer loses what it has not sent; seen once in 7 runs under load):
    # the plant applied that command (k0 is its first zero-drive step)
    assert missing[0] in (k0 - 1, k0)
    assert all(missing[0] <= k < k1 for k in missing)  # nothing unanswered outside the outage
    checks = run_checks(rec)
    integrity = next(c for c in checks.checks if c.name == 'integrity')
    assert integrity.verdict == 'fail'  # check sees the commands the dead controller never sent
    assert integrity.figures['missing_samples'] == 0  # ... and no lost table state
    report(
        'controller SIGKILL + restart',
        trip_latency_s=pl['trips'][0][1],
        outage_steps=k1 - k0,
        unanswered_states=len(missing),
        late_answers_rejected=pl['counters'].get('rejected.past', 0),
        states_recorded=int(st.size),
        states_lost_by_recorder=n + 1 - int(st.size),
        restart_to_ok_s=episode.t_ok - episode.t_respawn,
    )
