"""servo-ros check on synthetic bags (simulate -> loop bag) and on bad input."""

from __future__ import annotations

import shutil
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from servo_ros.errors import BagError, BagFormatError
from servo_ros.offline.checks import run_checks
from servo_ros.offline.record import load_run
from tests.offline.synth import write_simulated_bag


@pytest.fixture(scope='module')
def bags(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp('bags')
    return {
        s: write_simulated_bag(s, d, s, duration=3.0)
        for s in ('large_step', 'conventional', 'sine_tracking')
    }


def _verdicts(path: Path) -> dict[str, str]:
    return {c.name: c.verdict for c in run_checks(load_run(path)).checks}


def test_large_step_passes(bags: dict[str, Path]) -> None:
    v = _verdicts(bags['large_step'])
    assert v['integrity'] == 'pass'
    assert v['V recomputed'] == 'pass'
    assert v['V decreases'] == 'pass'
    assert v['settling'] == 'pass'
    assert v['saturation order'] == 'pass'  # Wang 1979: integral stage first
    assert run_checks(load_run(bags['large_step'])).passed


def test_conventional_fails_with_reasons(bags: dict[str, Path]) -> None:
    r = run_checks(load_run(bags['conventional']))
    assert not r.passed
    by = {c.name: c for c in r.checks}
    assert by['settling'].verdict == 'fail' and 'did not settle' in by['settling'].reason
    assert by['saturation order'].verdict == 'fail'
    assert 'amplifier saturated' in by['saturation order'].reason


def test_tracking_run_skips_regulation_checks(bags: dict[str, Path]) -> None:
    v = _verdicts(bags['sine_tracking'])
    assert v['V recomputed'] == 'pass'
    assert v['V decreases'] == 'skip' and v['settling'] == 'skip'


def test_gap_is_detected(bags: dict[str, Path], tmp_path: Path) -> None:
    from servo_ros.bag import BagReader, BagWriter, info

    src = bags['large_step']
    custom = info(src).custom_data
    with BagReader(src) as r, BagWriter(tmp_path, 'gap', custom_data=custom) as w:
        for topic, typ in r.topics.items():
            w.add_topic(topic, typ)
        n = 0
        for m in r.messages():
            if m.topic == '/turntable/joint_states':
                n += 1
                if n == 100:
                    continue  # drop one sample
            w.write(m.topic, m.data, m.log_time_ns, m.publish_time_ns)
    c = {x.name: x for x in run_checks(load_run(tmp_path / 'gap')).checks}
    assert c['integrity'].verdict == 'fail'
    assert c['integrity'].figures['missing_samples'] == 1


def test_missing_bag(tmp_path: Path) -> None:
    with pytest.raises(BagError):
        load_run(tmp_path / 'nope')


def test_foreign_and_truncated_bags(bags: dict[str, Path], tmp_path: Path) -> None:
    foreign = tmp_path / 'foreign'
    foreign.mkdir()
    (foreign / 'metadata.yaml').write_text('hello: world\n')
    with pytest.raises(BagFormatError):
        load_run(foreign)
    cut = tmp_path / 'cut'
    shutil.copytree(bags['large_step'], cut)
    mcap = next(cut.glob('*.mcap'))
    data = mcap.read_bytes()
    mcap.write_bytes(data[: len(data) // 2])
    with pytest.raises(BagFormatError):
        load_run(cut)


CLI = [sys.executable, '-m', 'servo_ros.cli.main']


@pytest.mark.parametrize(('which', 'rc'), [('large_step', 0), ('conventional', 1)])
def test_cli_exit_codes(bags: dict[str, Path], which: str, rc: int) -> None:
    r = subprocess.run(
        [sys.executable, '-m', 'servo_ros.cli.main', 'check', str(bags[which])],
        capture_output=True,
        text=True,
        check=False,
    )
    assert r.returncode == rc, r.stderr
    assert ('PASSED' if rc == 0 else 'FAILED') in r.stdout


def test_cli_bad_input_is_one_line(tmp_path: Path) -> None:
    f = tmp_path / 'x.mcap'
    f.write_bytes(b'not a bag')
    for target in (tmp_path / 'missing', f):
        r = subprocess.run(
            [sys.executable, '-m', 'servo_ros.cli.main', 'check', str(target)],
            capture_output=True,
            text=True,
            check=False,
        )
        assert r.returncode == 2
        assert len(r.stderr.strip().splitlines()) == 1, r.stderr
        assert 'Traceback' not in r.stderr


# -- real time: skipped states are missed steps, lost messages are not -------------------------
STATE, CMD, CTL, LYA = (
    '/turntable/joint_states',
    '/turntable/command',
    '/controller/state',
    '/monitor/lyapunov',
)
ANSWERS = (CMD, CTL, LYA)
EPOCH_S = 1_700_000_000
"""[s] a real-time bag is stamped with the wall clock."""


def _status(name: str, level: int, message: str, values: dict[str, str]) -> bytes:
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from rclpy.serialization import serialize_message

    st = DiagnosticStatus(level=bytes([level]), name=name, message=message)
    st.values = [KeyValue(key=k, value=v) for k, v in values.items()]
    return bytes(serialize_message(DiagnosticArray(status=[st])))


def _rewrite(
    src: Path,
    dst: Path,
    *,
    mode: str = 'realtime',
    skip: frozenset[int] = frozenset(),
    drop: frozenset[tuple[str, int]] = frozenset(),
    shift_s: int = 0,
    statuses: tuple[bytes, ...] = (),
    edit: Callable[[str, int, bytes], bytes | None] | None = None,
) -> Path:
    """``src`` as recorded in ``mode``: stamps ``shift_s`` later, no answer (command,
    controller state, V) to the states of index ``skip`` (the controller skipped them), the
    ``(topic, index)`` messages of ``drop`` lost, ``statuses`` on /diagnostics at the end,
    every message passed through ``edit(topic, index, data)`` (None: left out)."""
    from servo_ros.bag import BagReader, BagWriter, info

    custom = dict(info(src).custom_data, **{'servo_ros.mode': mode})
    with BagReader(src) as r, BagWriter(dst.parent, dst.name, custom_data=custom) as w:
        for topic, typ in r.topics.items():
            w.add_topic(topic, typ)
        w.add_topic('/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray')
        last = 0
        for m in r.messages():
            sec = int.from_bytes(m.data[4:8], 'little', signed=True)
            k = (sec * 1_000_000_000 + int.from_bytes(m.data[8:12], 'little')) // 1_000_000
            if (m.topic in ANSWERS and k in skip) or (m.topic, k) in drop:
                continue
            raw = edit(m.topic, k, m.data) if edit is not None else m.data
            if raw is None:
                continue
            data = raw[:4] + (sec + shift_s).to_bytes(4, 'little', signed=True) + raw[8:]
            last = m.log_time_ns + shift_s * 1_000_000_000
            w.write(m.topic, data, last, last)
        for st in statuses:
            w.write('/diagnostics', st, last, last)
    return dst


def _by_name(bag: Path) -> dict[str, Any]:
    return {c.name: c for c in run_checks(load_run(bag)).checks}


def test_realtime_skipped_states_are_missed_steps_not_holes(
    bags: dict[str, Path], tmp_path: Path
) -> None:
    skip = frozenset(range(5, 3000, 10))  # 300 states the controller was too late for
    plant = _status('servo_ros/plant', 0, 'running', {'count.missed_steps': '412'})
    rt = _rewrite(
        bags['large_step'], tmp_path / 'rt', skip=skip, shift_s=EPOCH_S, statuses=(plant,)
    )
    c = _by_name(rt)
    assert c['integrity'].verdict == 'pass', c['integrity'].reason
    assert c['integrity'].figures['unanswered'] == len(skip)
    assert c['real time'].verdict == 'pass', c['real time'].reason
    f = c['real time'].figures
    assert (f['answered'], f['unanswered'], f['missed_steps']) == (3000 - 300, 300, 412)
    assert all(c[n].verdict == 'pass' for n in ('V recomputed', 'V decreases', 'settling'))
    # times relative to the first sample: the same settling time as the lockstep original
    assert c['settling'].reason == _by_name(bags['large_step'])['settling'].reason
    # the same bag as a lockstep recording: every skipped state is a hole in three topics
    ls = _by_name(_rewrite(bags['large_step'], tmp_path / 'ls', mode='lockstep', skip=skip))
    assert ls['integrity'].verdict == 'fail' and ls['real time'].verdict == 'skip'
    assert {k: ls['integrity'].figures['holes'][k] for k in ('command', 'controller')} == {
        'command': 300,
        'controller': 300,
    }


def test_realtime_answers_lost_in_recording_fail(bags: dict[str, Path], tmp_path: Path) -> None:
    skip = frozenset(range(5, 3000, 10))
    drop = frozenset({(CMD, 100), (CMD, 101), (CTL, 200), (LYA, 300)})
    c = _by_name(_rewrite(bags['large_step'], tmp_path / 'lost', skip=skip, drop=drop))
    assert c['integrity'].verdict == 'fail'
    assert 'samples missing inside the run' in c['integrity'].reason
    holes = c['integrity'].figures['holes']
    # command and V against the controller states, the controller states against the commands
    assert (holes['command'], holes['controller'], holes['lyapunov']) == (2, 1, 1)
    # a lost table state is a gap in the sample grid in real time too
    gap = _by_name(_rewrite(bags['large_step'], tmp_path / 'gap', drop=frozenset({(STATE, 7)})))
    assert gap['integrity'].figures['missing_samples'] == 1


def test_recorder_sequence_gaps_are_not_recorded_messages(
    bags: dict[str, Path], tmp_path: Path
) -> None:
    gaps = {'sequence_gaps./turntable/command': '2', 'sequence_gaps./diagnostics': '1'}
    rec = _status('servo_ros/recorder', 0, 'recording', gaps)
    c = _by_name(_rewrite(bags['large_step'], tmp_path / 'seq', statuses=(rec,)))
    assert c['integrity'].verdict == 'fail'
    assert c['integrity'].reason.endswith('(recorder sequence gaps): /turntable/command 2')
    # gaps on /diagnostics only: a figure (not a loop topic)
    rec = _status('servo_ros/recorder', 0, 'recording', {'sequence_gaps./diagnostics': '1'})
    c = _by_name(_rewrite(bags['large_step'], tmp_path / 'diag', statuses=(rec,)))
    assert c['integrity'].verdict == 'pass'
    assert c['integrity'].figures['sequence_gaps'] == {'/diagnostics': 1}


def test_watchdog_trip_fails_with_or_without_its_error_status(
    bags: dict[str, Path], tmp_path: Path
) -> None:
    # the recorder missed the ERROR status (volatile /diagnostics, joined late): the plant's
    # later statuses still carry the counter, and a trip fails in lockstep and real time
    counter = _status('servo_ros/plant', 0, 'running', {'count.watchdog_trips': '1'})
    for mode in ('realtime', 'lockstep'):
        bag = _rewrite(bags['large_step'], tmp_path / f'c_{mode}', mode=mode, statuses=(counter,))
        c = _by_name(bag)
        assert c['integrity'].verdict == 'pass', c['integrity'].reason
        assert c['plant watchdog'].verdict == 'fail', c['plant watchdog'].reason
        assert 'count.watchdog_trips' in c['plant watchdog'].reason
        assert not run_checks(load_run(bag)).passed
    # a later status without the counter (a restarted plant) does not hide the trip
    plain = _status('servo_ros/plant', 0, 'running', {})
    c = _by_name(_rewrite(bags['large_step'], tmp_path / 'later', statuses=(counter, plain)))
    assert c['plant watchdog'].verdict == 'fail'
    trip = _status('servo_ros/plant', 2, 'watchdog: no valid command for 0.05 s', {})
    c = _by_name(_rewrite(bags['large_step'], tmp_path / 'trip', statuses=(trip,)))
    assert c['plant watchdog'].verdict == 'fail' and 'watchdog' in c['plant watchdog'].reason
    ok = _status('servo_ros/plant', 0, 'running', {'count.watchdog_trips': '0'})
    c = _by_name(_rewrite(bags['large_step'], tmp_path / 'ok', statuses=(ok,)))
    assert c['plant watchdog'].verdict == 'pass', c['plant watchdog'].reason


# -- every check can fail: one bag made to break each -------------------------------------------
def _js_edit(
    topic: str, k_at: int, name: str, fn: Callable[[float], float]
) -> Callable[[str, int, bytes], bytes | None]:
    """An ``edit`` that changes the value ``name`` of ``topic``'s message of sample ``k_at``."""
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import JointState

    def edit(t: str, k: int, data: bytes) -> bytes | None:
        if t != topic or k != k_at:
            return data
        msg = deserialize_message(data, JointState)
        pos = list(msg.position)
        i = list(msg.name).index(name)
        pos[i] = fn(pos[i])
        msg.position = pos
        return bytes(serialize_message(msg))

    return edit


def test_every_row_can_fail(bags: dict[str, Path], tmp_path: Path) -> None:
    lockstep = {'mode': 'lockstep'}
    failing: dict[str, Any] = {}
    # integrity: a table state lost
    failing['integrity'] = _by_name(
        _rewrite(bags['large_step'], tmp_path / 'i', drop=frozenset({(STATE, 50)}), **lockstep)
    )
    # real time: no state answered at all
    failing['real time'] = _by_name(
        _rewrite(bags['large_step'], tmp_path / 'r', skip=frozenset(range(3000)))
    )
    # plant watchdog: the counter alone
    trips = _status('servo_ros/plant', 0, 'running', {'count.watchdog_trips': '2'})
    failing['plant watchdog'] = _by_name(
        _rewrite(bags['large_step'], tmp_path / 'w', statuses=(trips,), **lockstep)
    )
    # V recomputed: the monitor's V off by 1e-9 relative at one sample (the rounding bound of
    # this loop is ~1e-12 relative: (n^2 + 2) eps k_P with n = 8)
    bump = _js_edit(LYA, 1000, 'V', lambda v: v * (1.0 + 1e-9))
    failing['V recomputed'] = _by_name(
        _rewrite(bags['large_step'], tmp_path / 'v', edit=bump, **lockstep)
    )

    # V decreases: without the controller states V is the monitor's; it grows at one sample
    # inside c* (t = 2 s: settled, V << c*)
    def grow(t: str, k: int, data: bytes) -> bytes | None:
        if t == CTL:
            return None
        return _js_edit(LYA, 2000, 'V', lambda v: 10.0 * v + 1e-12)(t, k, data)

    failing['V decreases'] = _by_name(
        _rewrite(bags['large_step'], tmp_path / 'd', edit=grow, **lockstep)
    )
    # settling and saturation order: the conventional allocation
    conv = _by_name(bags['conventional'])
    failing['settling'] = failing['saturation order'] = conv

    # tracking: the Han 1999 bound made 10 % tighter than the loop achieves
    def tighter(t: str, k: int, data: bytes) -> bytes | None:
        if t != '/reference/tracking':
            return data
        from servo_ros.cdr import decode_diagnostic_status, encode_diagnostic_status

        st = decode_diagnostic_status(data)
        values = dict(st['values'])  # type: ignore[call-overload]
        values['predicted_max_error'] = repr(0.9 * float(values['predicted_max_error']))
        return encode_diagnostic_status({**st, 'values': values})

    failing['tracking'] = _by_name(
        _rewrite(bags['sine_tracking'], tmp_path / 't', edit=tighter, **lockstep)
    )
    # monitor alarms: an ERROR of the monitor (the recorded run: tests/offline/test_recorded_run)
    alarm = _status('servo_ros/monitor', 2, 'diverging: V grew 1e+06 x at t = 2.5150 s', {})
    failing['monitor alarms'] = _by_name(
        _rewrite(bags['large_step'], tmp_path / 'm', statuses=(alarm,), **lockstep)
    )
    names = {c.name for c in run_checks(load_run(bags['large_step'])).checks}
    assert names == set(failing)  # a bag for every row
    for name, by in failing.items():
        assert by[name].verdict == 'fail', (name, by[name].reason)
    assert 'diverging' in failing['monitor alarms']['monitor alarms'].reason
    # ... and the unedited bags pass the same rows
    ok = _by_name(bags['large_step'])
    assert all(ok[n].verdict == 'pass' for n in ('integrity', 'V recomputed', 'V decreases'))
    assert _by_name(bags['sine_tracking'])['tracking'].verdict == 'pass'


def test_statuses_of_the_bags_namespace_only() -> None:
    """/diagnostics is shared by the loops of a domain: a bag judges its own loop's nodes."""
    from servo_ros.interface import status_node

    assert status_node('servo_ros/monitor') == 'monitor'
    assert status_node('servo_ros/table1/plant') == ''  # another loop's plant
    assert status_node('servo_ros/table1/plant', '/table1') == 'plant'
    assert status_node('servo_ros/plant', '/table1') == ''
    assert status_node('servo_ros/reference/tracking') == ''  # not a node's own status
    assert status_node('camera/monitor') == ''


def test_tracking_allowance_shrinks_with_the_run(tmp_path: Path) -> None:
    """A 3 s sine run exceeds the steady-state bound by its start-up transient (6.0034 vs
    6.0027 arcsec): the allowance covers it, and it shrinks as the transient decays."""
    short = _by_name(write_simulated_bag('sine_tracking', tmp_path, 's', duration=3.0))
    long_ = _by_name(write_simulated_bag('sine_tracking', tmp_path, 'l', duration=6.0))
    fs, fl = short['tracking'].figures, long_['tracking'].figures
    assert short['tracking'].verdict == long_['tracking'].verdict == 'pass'
    assert fs['measured_max_error_rad'] > fs['predicted_max_error_rad']  # the case it is for
    # 3 s more of decay: the slowest mode's rho^3000 = exp(-4.23 x 3) = 3.1e-6 (rho = 0.99578)
    assert fl['transient_allowance_rad'] < 1e-5 * fs['transient_allowance_rad']


def test_check_warns_when_judged_against_another_scenario(bags: dict[str, Path]) -> None:
    r = subprocess.run(
        [*CLI, 'check', str(bags['large_step']), '--scenario', 'conventional'],
        capture_output=True,
        text=True,
        check=False,
    )
    assert "recorded as 'large_step'" in r.stderr, r.stderr
    same = run_checks(load_run(bags['large_step']), scenario='large_step')
    assert same.warnings == ()
