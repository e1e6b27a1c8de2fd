"""The turntable as a test bench: a controller of the user's in the loop instead of ours.

The controller is ``external_pd.py`` (next to this file), a plain rclpy PD node written only
from the contract in docs/nodes.md.  It is started as a user would, in the loop's domain:

* with the real tools: ``ros2 launch servo_ros servo_loop.launch.py controller:=false
  bag:=DIR`` and the PD run by the tools' python of the sourced environment; the launch ends
  by itself and ``servo-ros check`` (in-process) judges the bag: a good PD passes every row
  that applies, a PD with the wrong sign and one that answers with wrong stamps fail;
* without them: ``servo-ros run --external controller`` (the project venv) and the PD joining
  the domain the run prints.

In lockstep the run is deterministic: the table angle must equal, bit for bit, the core plant
driven offline by the same PD law (:func:`pd_offline`), which proves every state was answered
once, with its own stamp, in order.
"""

from __future__ import annotations

import contextlib
import functools
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from servo_ros.cli.main import main as cli_main
from servo_ros.core.config import load_scenario
from servo_ros.core.plant import Plant, PlantState
from servo_ros.core.simulate import settle_time
from servo_ros.offline.checks import CheckReport, run_checks, statuses_of
from servo_ros.offline.record import load_run
from tests.nodes.loop_helpers import (
    GENEROUS_TIMEOUTS,
    assert_no_process_left,
    processes_with_env,
    write,
)

from .helpers import Ros2, tail

PD = Path(__file__).with_name('external_pd.py')
KP, KD = 489.13, 65.217
"""The PD's default gains [V/rad], [V s/rad] (its docstring has the design)."""
RUN_TIMEOUT = 600.0
"""Longest wait [s] (wall) for a short run to end by itself on a loaded 2-core machine (five
Python processes start; c* takes ~2 s of CPU): only keeps a hung run from hanging the suite."""
APPLIES = ('integrity', 'plant watchdog', 'settling', 'monitor alarms')
"""The check rows that judge a controller that publishes no ``controller/state``."""
NEEDS_STATE = ('V recomputed', 'V decreases', 'saturation order')

pytestmark = pytest.mark.ros


def pd_offline(scenario: str, duration: float | None = None) -> np.ndarray:
    """The table angle [rad] of ``scenario`` under the external PD, computed offline.

    The core plant (the code the plant node runs) driven by the PD law exactly as
    ``external_pd.py`` computes it (same operations, same order; the reference holds at 0).
    """
    s = load_scenario(scenario, duration=duration)
    h = s.loop.sample_period
    n = max(1, round(s.duration / h))
    plant = Plant(s.loop.plant, h, PlantState(s.theta0, s.omega0))
    theta = np.empty(n)
    for k in range(n):
        theta[k] = plant.theta
        u = -KP * (plant.theta - 0.0) - KD * (plant.omega - 0.0)
        plant.step(min(6.0, max(-6.0, u)))
    return theta


def expected_settle(scenario: str = 'large_step') -> float:
    th = pd_offline(scenario)
    st = settle_time(np.arange(th.size) * load_scenario(scenario).loop.sample_period, th)
    assert st is not None
    return st


class ExternalPD:
    """``python3 external_pd.py --ros-args ...`` in its own process group, output to a file."""

    def __init__(self, python: str, env: dict[str, str], log: Path, *params: str) -> None:
        args = [a for p in params for a in ('-p', p)]
        self.log = log
        with log.open('wb') as fh:
            self.proc = subprocess.Popen(
                [python, str(PD), '--ros-args', *args],
                env=env,
                stdin=subprocess.DEVNULL,
                stdout=fh,
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )

    def stop(self) -> tuple[int, str]:
        """Ctrl-C (SIGINT to its group); its exit status and output."""
        if self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.proc.pid, signal.SIGINT)
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait()
        return self.proc.returncode, self.log.read_text(errors='replace')


@contextlib.contextmanager
def external_pd(python: str, env: dict[str, str], log: Path, *params: str) -> Iterator[ExternalPD]:
    pd = ExternalPD(python, env, log, *params)
    try:
        yield pd
    finally:
        pd.stop()


def answered(out: str) -> int:
    m = re.search(r'external PD: answered (\d+) states', out)
    assert m is not None, out
    return int(m.group(1))


def verdicts(report: CheckReport) -> dict[str, str]:
    return {c.name: c.verdict for c in report.checks}


def reasons(report: CheckReport) -> list[tuple[str, str, str]]:
    return [(c.name, c.verdict, c.reason) for c in report.checks]


# -- with the real tools: ros2 launch ... controller:=false -----------------------------------
def tools_python(ros2: Ros2) -> str:
    """The python of the sourced tools environment (the one ``ros2 run`` would use)."""
    exe = shutil.which('python3', path=ros2.env['PATH'])
    assert exe is not None
    assert not exe.startswith(sys.prefix), exe  # not the project venv
    return exe


def launch_with_pd(
    ros2: Ros2,
    tmp_path: Path,
    name: str,
    *pd_params: str,
    duration: str = '',
    params_file: Path | None = None,
) -> tuple[int, str, str, Path]:
    """``ros2 launch ... controller:=false bag:=DIR`` with the external PD; the launch's exit
    status and output, the PD's output, the bag."""
    bag = tmp_path / 'bag'
    args = ['controller:=false', f'bag:={bag}', *([f'duration:={duration}'] if duration else [])]
    args += [f'params_file:={params_file}'] if params_file is not None else []
    loop = ros2.launch(*args, name=name)
    with external_pd(tools_python(ros2), ros2.env, ros2.logs / f'{name}_pd.log', *pd_params) as pd:
        try:
            rc = loop.procs[0].wait(timeout=RUN_TIMEOUT)
        except subprocess.TimeoutExpired:
            os.killpg(loop.pgid, signal.SIGKILL)
            loop.procs[0].wait()
            pytest.fail(f'the launch did not end by itself:\n{tail(loop.output())}')
        assert pd.proc.poll() is None, pd.stop()[1]  # the launch does not stop the user's node
        pd_rc, pd_out = pd.stop()
    assert pd_rc == 0, pd_out
    return rc, loop.output(), pd_out, bag


@pytest.mark.ros2_tools
@pytest.mark.slow
@pytest.mark.timeout(1800)
def test_launch_without_our_controller_and_a_good_pd_passes_check(
    ros2: Ros2, tmp_path: Path
) -> None:
    timeouts = write(tmp_path / 'timeouts.yaml', GENEROUS_TIMEOUTS)  # bit-exact: no trip
    rc, out, pd_out, bag = launch_with_pd(ros2, tmp_path, 'good', params_file=timeouts)
    assert rc == 0, tail(out)
    assert 'process has died' not in out, tail(out)
    done = set(re.findall(r'\[INFO\] \[(\w+)-\d+\]: process has finished cleanly', out))
    assert done == {'reference', 'monitor', 'plant', 'recorder'}, tail(out)
    assert re.search(r'\[plant\]: finished: 5000 steps .* watchdog trips: 0', out), tail(out)
    assert '[monitor]: no /controller/state sample received' in out, tail(out)
    assert answered(pd_out) == 5000
    report = run_checks(load_run(bag))
    v = verdicts(report)
    assert report.passed, reasons(report)
    for row in APPLIES:
        assert v[row] == 'pass', reasons(report)
    for row in NEEDS_STATE:
        assert v[row] == 'skip', reasons(report)
    settle = next(c for c in report.checks if c.name == 'settling').figures['settle_time_s']
    assert settle == pytest.approx(expected_settle(), abs=1e-9)  # 0.662 s (design: 0.66 s)
    js = load_run(bag).topics['state']
    theta = js.position[np.argsort(js.stamp_ns, kind='stable'), 0]
    assert np.array_equal(theta, pd_offline('large_step'))


@pytest.mark.ros2_tools
@pytest.mark.slow
@pytest.mark.timeout(1800)
@pytest.mark.parametrize(
    ('params', 'row', 'why'),
    [
        ((f'kp:={-KP}', f'kd:={-KD}'), 'settling', 'did not settle'),  # positive feedback
        (('stamp_offset:=0.001',), 'plant watchdog', 'tripped its watchdog'),  # future stamps
    ],
    ids=['wrong_sign', 'wrong_stamps'],
)
def test_check_fails_a_bad_external_controller(
    ros2: Ros2, tmp_path: Path, params: tuple[str, ...], row: str, why: str
) -> None:
    rc, out, pd_out, bag = launch_with_pd(ros2, tmp_path, 'bad', *params, duration='1')
    assert rc == 0, tail(out)  # a bad controller is judged, it breaks nothing
    assert re.search(r'\[plant\]: finished: 1000 steps', out), tail(out)
    assert answered(pd_out) >= 1
    report = run_checks(load_run(bag))
    assert not report.passed, reasons(report)
    bad = next(c for c in report.checks if c.name == row)
    assert bad.verdict == 'fail' and why in bad.reason, reasons(report)
    if 'stamp_offset:=0.001' in params:  # every answer refused as future, and counted
        counts = [
            int(str(st['values'].get('count.rejected.future', 0)))  # type: ignore[union-attr]
            for st in statuses_of(load_run(bag), 'plant')
        ]
        assert max(counts) >= 1, counts
        assert '[plant]: watchdog: no valid command for' in out, tail(out)


# -- without the tools: servo-ros run --external controller -----------------------------------
CLI = [sys.executable, '-m', 'servo_ros.cli.main']


def dump_stacks(run: int, run_dir: Path) -> None:
    """The run (pid ``run``) prints its Python stacks to stderr, each of its nodes to its log:
    ``STACKS_SIGNAL``, which ``servo-ros run`` and every node handle."""
    from servo_ros.ros.spinning import STACKS_SIGNAL

    for pid in [run, *processes_with_env(f'SERVO_ROS_RUN_DIR={run_dir}')]:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, STACKS_SIGNAL)
    time.sleep(2.0)


def test_external_rejects_the_plant_and_unknown_nodes(capsys: pytest.CaptureFixture[str]) -> None:
    for bad in ('plant', 'controller,ploter'):
        with pytest.raises(SystemExit) as exc:
            cli_main(['run', '--external', bad])
        assert exc.value.code == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and '--external' in err, err
        assert 'controller, reference, monitor' in err, err


@pytest.mark.slow
@pytest.mark.timeout(1800)
def test_run_external_controller_runs_in_lockstep_with_the_pd(tmp_path: Path) -> None:
    run_dir, bag = tmp_path / 'run', tmp_path / 'bag'
    bag.mkdir()
    env = {**os.environ, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
    timeouts = write(tmp_path / 'timeouts.yaml', GENEROUS_TIMEOUTS)  # bit-exact: no trip
    argv = ['run', '--json', '--external', 'controller', '--run-dir', str(run_dir)]
    argv += ['--params-file', str(timeouts)]
    p = subprocess.Popen(
        [*CLI, *argv, '--bag', str(bag)],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        stdin=subprocess.DEVNULL,
        text=True,
        start_new_session=True,
    )
    err: list[str] = []
    found = threading.Event()

    def read_err() -> None:  # live lines go to stderr with --json
        assert p.stderr is not None
        for line in p.stderr:
            err.append(line)
            if 'ROS_DOMAIN_ID=' in line:
                found.set()
        found.set()

    reader = threading.Thread(target=read_err, daemon=True)
    reader.start()
    try:
        assert found.wait(timeout=RUN_TIMEOUT), 'no first line'
        m = re.search(r'ROS_DOMAIN_ID=(\d+)', ''.join(err))
        assert m is not None, ''.join(err)
        pd_env = {**env, 'ROS_DOMAIN_ID': m.group(1)}
        with external_pd(sys.executable, pd_env, tmp_path / 'pd.log') as pd:
            try:
                # not communicate(): it would read stderr too, beside the reader thread
                p.wait(timeout=RUN_TIMEOUT)  # the JSON (about 2 kB) fits the pipe's buffer
            except subprocess.TimeoutExpired:
                dump_stacks(p.pid, run_dir)
                for pid in [p.pid, *processes_with_env(f'SERVO_ROS_RUN_DIR={run_dir}')]:
                    with contextlib.suppress(ProcessLookupError):
                        os.killpg(pid, signal.SIGKILL)
                p.wait()
                logs = [
                    f'{f.name}:\n{tail(f.read_text(errors="replace"), 80)}'
                    for f in run_dir.glob('*.log')
                ]
                pytest.fail(
                    f'the run did not end by itself:\n{tail("".join(err), 80)}\n'
                    f'PD:\n{tail(pd.stop()[1])}\n' + '\n'.join(logs)
                )
            assert p.stdout is not None
            stdout = p.stdout.read()
            reader.join(timeout=30)
            _, pd_out = pd.stop()
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
    text = ''.join(err)
    assert p.returncode == 0, text
    assert 'waiting up to 60 s for your own controller' in text, text
    out = json.loads(stdout)
    assert out['converged'] is True and out['steps'] == 5000
    assert out['settle_time_s'] == pytest.approx(expected_settle(), abs=1e-9)
    assert 'matches_simulate' not in out  # our controller's simulate does not apply
    assert out['alarms'] == [], out['alarms']
    assert 'monitor: no controller/state from the external controller' in out['warnings']
    assert set(out['nodes']) == {'plant', 'reference', 'monitor', 'recorder'}
    assert answered(pd_out) == 5000
    with np.load(run_dir / 'plant.npz') as d:
        assert np.array_equal(np.asarray(d['theta']), pd_offline('large_step'))
    report = run_checks(load_run(bag))
    assert report.passed, reasons(report)
    v = verdicts(report)
    assert all(v[r] == 'pass' for r in APPLIES), reasons(report)


def test_run_external_controller_gives_up_after_the_startup_timeout(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """No controller comes: the run does not hang, and the message says what it waited for."""
    from servo_ros.ros import run_options

    monkeypatch.setattr(
        run_options,
        'RunOptions',
        functools.partial(run_options.RunOptions, startup_timeout=20.0),
    )
    run_dir = tmp_path / 'run'
    rc = cli_main(['run', '--quiet', '--external', 'controller', '--run-dir', str(run_dir)])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert 'the plant did not start within 20 s' in err, err
    assert 'no controller publishing turntable/command' in err, err
    assert 'waiting for the external controller: is yours running?' in err, err
    assert_no_process_left(run_dir)
