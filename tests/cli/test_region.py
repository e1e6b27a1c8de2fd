"""``servo-ros region``: the default search says something; progress stays off stdout."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from servo_ros.cli.main import main

FAST = ['--grid', '9', '--directions', '1024']


def test_default_region_crosses_c_star_and_reports_the_ratio(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert main(['region', *FAST]) == 0
    out = capsys.readouterr().out
    assert max(map(len, out.splitlines())) <= 100
    assert 'Grids tried: x2 (100 % converged)' in out and 'x c*' in out
    assert 'inf' not in out.split('Grids tried')[1]  # a finite ratio was found
    assert main(['region', *FAST, '--json']) == 0
    d = json.loads(capsys.readouterr().out)
    assert d['search']['found_non_converging'] is True
    for p in ('P_eq26', 'P_lyapunov_eq'):
        assert d[p]['roa']['n_inside'] > 1
        assert d[p]['roa']['n_inside_converged'] == d[p]['roa']['n_inside']
        assert d[p]['roa_widest']['conservatism'] > 1


def test_progress_goes_to_stderr_and_json_stays_clean() -> None:
    p = subprocess.run(
        [sys.executable, '-m', 'servo_ros.cli.main', 'region', *FAST, '--json', '--progress'],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert p.returncode == 0, p.stderr
    json.loads(p.stdout)  # nothing but the document
    lines = [x for x in p.stderr.splitlines() if x.startswith('servo-ros region: [')]
    assert any('c* 1/2' in x for x in lines) and any('grid 1' in x for x in lines)
    # without --progress and without a terminal: silent
    q = subprocess.run(
        [
            sys.executable,
            '-m',
            'servo_ros.cli.main',
            'region',
            *FAST,
            '--theta-max',
            '0.001',
            '--omega-max',
            '0.01',
            '--json',
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert q.returncode == 0 and 'servo-ros region: [' not in q.stderr


def test_theta_and_omega_max_go_together(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(['region', '--theta-max', '0.01']) == 2
    assert '--theta-max and --omega-max go together' in capsys.readouterr().err
