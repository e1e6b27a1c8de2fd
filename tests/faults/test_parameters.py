"""Fault 5: bad parameters, at start-up and at run time.

Start-up: a bad value, a wrong type, an unknown key or broken YAML in a parameter file (or a
bad ``-p`` override) stops every node process, and ``servo-ros run``, with one line on stderr
naming the problem and exit status 2.

Run time: set requests out of range, of the wrong type, NaN/Inf, read-only, undeclared or
failing a cross-check (``tau_pole > tau_zero``) are refused; a request that mixes a valid
and a bad value is refused as a whole; nothing changes (the parameters read back are the
old ones and the lockstep trajectory is ``simulate``'s bit for bit).
"""

from __future__ import annotations

import math
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rclpy.parameter import Parameter, parameter_value_to_python
from rclpy.parameter_client import AsyncParameterClient

from servo_ros.core.config import load_scenario
from servo_ros.ros.launcher import LoopRun
from servo_ros.ros.run_options import RunOptions
from servo_ros.ros.summary import run_summary
from tests.faults.helpers import GENEROUS, live_pids, offline, params_file, plant_log, report

pytestmark = [pytest.mark.ros, pytest.mark.faults]

NODES = ('plant', 'controller', 'monitor', 'reference', 'recorder')
BAD_FILES = {
    'out_of_range': (
        '/**/{node}:\n  ros__parameters:\n    sample_period: -1.0\n',
        'sample_period',
    ),
    'wrong_type': ('/**/{node}:\n  ros__parameters:\n    duration: fast\n', 'duration'),
    'unknown_key': ('/**/{node}:\n  ros__parameters:\n    kgg: 5.0\n', "'kgg'"),
    'bad_yaml': ('{node}:\n  ros__parameters:\n    kg: [5.0\n', 'not valid YAML'),
    'nan': ('/**:\n  ros__parameters:\n    sample_period: .nan\n', 'sample_period'),
}
"""Parameter file text (a section of the node it is given to: other nodes' sections are
left alone, as rcl does) and a piece of the expected message."""


def _start(cmd: list[str]) -> subprocess.Popen[str]:
    return subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL
    )


def _check_one_line(p: subprocess.Popen[str], needle: str) -> str:
    _, err = p.communicate(timeout=60)
    lines = [x for x in err.splitlines() if x.strip()]
    assert p.returncode == 2, (p.args, p.returncode, err)
    assert len(lines) == 1, err  # one line, no traceback
    assert needle in lines[0] and 'error' in lines[0], lines[0]
    return lines[0]


FAST_CASES = ('bad_yaml', 'out_of_range', 'unknown_key')


def _bad_file_procs(tmp: Path, case: str, nodes: tuple[str, ...]) -> list[Any]:
    text, _ = BAD_FILES[case]

    def bad(node: str) -> str:
        f = tmp / f'{case}_{node}.yaml'
        f.write_text(text.format(node=node))
        return str(f)

    procs = [
        _start(
            [sys.executable, '-m', f'servo_ros.nodes.{n}', '--ros-args', '--params-file', bad(n)]
        )
        for n in nodes
    ]
    cli = [sys.executable, '-m', 'servo_ros.cli.main', 'run', '--params-file', bad('plant')]
    return [*procs, _start(cli)]


@pytest.mark.fast_faults
def test_bad_parameter_files_stop_plant_controller_and_run(tmp_path: Path) -> None:
    """The start-up cases of the issue (bad value, unknown key, broken YAML), all at once."""
    started = {c: _bad_file_procs(tmp_path, c, ('plant', 'controller')) for c in FAST_CASES}
    for case, procs in started.items():
        lines = [_check_one_line(p, BAD_FILES[case][1]) for p in procs]
        report(f'bad parameter file ({case})', message=lines[-1])


@pytest.mark.parametrize('case', sorted(BAD_FILES))
def test_bad_parameter_file_stops_every_node_with_one_line(tmp_path: Path, case: str) -> None:
    for p in _bad_file_procs(tmp_path, case, NODES):
        _check_one_line(p, BAD_FILES[case][1])


@pytest.mark.fast_faults
@pytest.mark.parametrize(
    ('override', 'needle'),
    [('kg:=-5.0', 'out of range'), ('kg:=abc', 'STRING'), ('kg:=.nan', 'kg')],
)
def test_bad_override_stops_the_node_with_one_line(override: str, needle: str) -> None:
    p = _start([sys.executable, '-m', 'servo_ros.nodes.controller', '--ros-args', '-p', override])
    _check_one_line(p, needle)


# -- run time ---------------------------------------------------------------------------------
REFUSED_SINGLE: dict[str, list[tuple[str, object]]] = {
    'controller': [
        ('kg', -5.0),  # out of range
        ('integral_clamp', 2000.0),  # beyond the schema's 1000 V
        ('kg', 'abc'),  # wrong type: string
        ('kg', 5),  # wrong type: integer for a double
        ('lead_a', True),  # wrong type: bool
        ('kg', math.nan),
        ('tau_zero', math.inf),
        ('lead_stages', 3),  # read-only
        ('no_such_parameter', 1.0),  # undeclared
        ('tau_zero', 30.0),  # in range, but tau_pole (22) must exceed it
        ('stale_timeout', -1.0),
    ],
    'plant': [
        ('watchdog_timeout', math.nan),
        ('watchdog_timeout', -1.0),
        ('watchdog_timeout', 'fast'),
        ('kg', math.nan),
        ('initial_theta', 0.1),  # read-only
    ],
    'monitor': [
        ('kg', math.nan),
        ('kg', 'abc'),
        ('leave_tolerance', 2.0),  # beyond [0, 1]
    ],
}
MIXED = [('integral_gain', 100.0), ('kg', math.nan)]
"""An atomic request with a valid and a bad value: refused as a whole."""
WATCHED = {
    'controller': ['kg', 'integral_clamp', 'lead_a', 'tau_zero', 'integral_gain', 'stale_timeout'],
    'plant': ['watchdog_timeout', 'kg', 'initial_theta'],
    'monitor': ['kg', 'leave_tolerance'],
}


@dataclass
class Session:
    lr: LoopRun
    extra: Path
    single: dict[str, list[Any]]
    mixed: Any
    before: dict[str, list[object]]
    after: dict[str, list[object]]
    summary: dict[str, Any]


def _await(lr: LoopRun, fut: Any, timeout: float = 20.0) -> Any:
    t_end = time.monotonic() + timeout
    while not fut.done():
        assert time.monotonic() < t_end, 'no answer from the parameter service'
        lr.spin(0.01)
    return fut.result()


def _values(lr: LoopRun, cli: AsyncParameterClient, names: list[str]) -> list[object]:
    res = _await(lr, cli.get_parameters(names))
    return [parameter_value_to_python(v) for v in res.values]


@pytest.fixture(scope='module')
def session(tmp_path_factory: pytest.TempPathFactory) -> Session:
    tmp = tmp_path_factory.mktemp('params')
    extra = params_file(tmp / 'p.yaml', GENEROUS)
    opts = RunOptions(
        scenario='large_step', duration=3.0, extra_files=(extra,), run_dir=tmp / 'run'
    )
    single: dict[str, list[Any]] = {}
    with LoopRun(opts) as lr:
        lr.wait_ready()
        clients = {n: AsyncParameterClient(lr.probe, n) for n in REFUSED_SINGLE}
        for c in clients.values():
            assert c.wait_for_services(10.0)
        before = {n: _values(lr, clients[n], WATCHED[n]) for n in WATCHED}
        for node, reqs in REFUSED_SINGLE.items():
            single[node] = []
            for name, v in reqs:
                res = _await(lr, clients[node].set_parameters([Parameter(name, value=v)]))
                single[node].append(res.results[0])
        mixed = _await(
            lr,
            clients['controller'].set_parameters_atomically(
                [Parameter(k, value=v) for k, v in MIXED]
            ),
        )
        after = {n: _values(lr, clients[n], WATCHED[n]) for n in WATCHED}
        assert lr.wait_done(120)
    summary = run_summary(lr)
    assert live_pids(lr.run_dir) == []
    return Session(lr, extra, single, mixed.result, before, after, summary)


@pytest.mark.fast_faults
def test_bad_set_requests_are_refused(session: Session) -> None:
    for node, results in session.single.items():
        for (name, v), r in zip(REFUSED_SINGLE[node], results, strict=True):
            assert not r.successful, (node, name, v)
            assert r.reason, (node, name, v)
    assert not session.mixed.successful
    refused = {
        n: session.lr.summaries()[n]['counters'].get('parameter_requests_refused', 0)
        for n in REFUSED_SINGLE
    }
    report(
        'bad runtime parameters',
        refused_counted=refused,
        requests={n: len(r) for n, r in REFUSED_SINGLE.items()},
    )


@pytest.mark.fast_faults
def test_refusals_change_nothing(session: Session) -> None:
    assert session.after == session.before  # atomic: not even the valid half of MIXED
    scn = load_scenario('large_step', extra_files=(session.extra,))
    assert session.before['controller'][0] == scn.loop.amplifier.kg
    s = offline('large_step', (session.extra,), 3.0)
    log = plant_log(session.lr.run_dir)
    assert np.array_equal(log['theta'], s.theta) and np.array_equal(log['drive'], s.drive)
    assert session.summary['matches_simulate'] is True
    assert all(session.lr.exit_codes[n] == 0 for n in session.lr.node_names)
