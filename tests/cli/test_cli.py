"""The servo-ros command line: JSON contracts, exit codes, one-line errors."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import pytest

from servo_ros.cli.main import main

ARCSEC = math.pi / 648000.0


def _json(capsys: pytest.CaptureFixture[str], argv: list[str]) -> dict[str, object]:
    assert main(argv) == 0
    return json.loads(capsys.readouterr().out)


def test_design_json_reports_the_designed_loop(capsys: pytest.CaptureFixture[str]) -> None:
    d = _json(capsys, ['design', '--json'])
    a = d['analysis']
    assert isinstance(a, dict)
    # the design puts the crossover and phase margin exactly at the targets of the config
    assert a['crossover'] == pytest.approx(35.0, rel=1e-9)
    assert a['phase_margin_deg'] == pytest.approx(65.0, abs=1e-6)
    assert d['config_matches_design'] is True
    for key in (
        'gain_margin_db',
        'gain_reduction_margin_db',
        'bandwidth',
        'double_ten_bandwidth',
        'poles_continuous',
        'poles_discrete',
    ):
        assert key in a
    assert all(re < 0 for re, _ in a['poles_continuous'])
    assert all(math.hypot(re, im) < 1.0 for re, im in a['poles_discrete'])


def test_design_other_targets(capsys: pytest.CaptureFixture[str]) -> None:
    d = _json(capsys, ['design', '--crossover', '50', '--phase-margin', '45', '--json'])
    assert d['analysis']['crossover'] == pytest.approx(50.0, rel=1e-9)  # type: ignore[index]
    assert d['config_matches_design'] is False


@pytest.mark.parametrize(
    ('scenario', 'converged'),
    [('large_step', True), ('fast_start', True), ('paper', True), ('conventional', False)],
)
def test_simulate_scenarios(
    capsys: pytest.CaptureFixture[str], scenario: str, converged: bool
) -> None:
    out = _json(capsys, ['simulate', '--scenario', scenario, '--json'])
    assert out['converged'] is converged
    for key in ('settle_time_s', 'final_theta_rad', 'max_V', 'saturation_events'):
        assert key in out
    if converged:
        assert abs(out['final_theta_rad']) <= ARCSEC  # type: ignore[arg-type]
        assert 0.0 < out['settle_time_s'] < 5.0  # type: ignore[operator]
    else:
        assert out['settle_time_s'] is None


def test_simulate_large_step_saturates_integral_stage_first(
    capsys: pytest.CaptureFixture[str],
) -> None:
    # Wang 1979: with integral-first allocation the integral stage saturates, the amplifier not
    out = _json(capsys, ['simulate', '--scenario', 'large_step', '--json'])
    ev = out['saturation_events']
    assert isinstance(ev, dict)
    assert ev['integral'] >= 1
    assert ev['amplifier'] == 0


def test_reproduce_json_has_required_keys(capsys: pytest.CaptureFixture[str]) -> None:
    doc = _json(capsys, ['reproduce', '--quick', '--json'])
    w = doc['wang1979']
    assert isinstance(w, dict)
    for key in ('eigenvalues', 'P_eq26', 'P_printed', 'region', 'switch_on', 'simulation'):
        assert key in w
    for p in ('P_eq26', 'P_printed'):
        for k in ('c_star', 'plane_x3_6', 'plane_x3_0'):
            assert isinstance(w['region'][p][k], float)
    sw = w['switch_on']
    assert sw['x0'] == [3.1, 0.0, 0.0]
    for k in ('V_P_eq26', 'V_P_printed'):
        assert sw[k] > 0
    sim = w['simulation']
    assert sim['integral_first']['theta0_deg'] == 0.5
    assert sim['integral_first']['converged'] is True
    assert sim['conventional']['converged'] is False
    assert w['rk4_step_s'] == 1e-3  # --quick: the coarser step of the switch-on simulations
    z = doc['zhang2001']
    assert z['fig2']['n_opt'] == 5
    assert z['eq11']['n'] == 5
    assert {'aT', 'T'} <= set(z['eq11'])
    assert 'example' in doc['han1999']


def test_bad_scenario_is_one_line_error() -> None:
    r = subprocess.run(
        [sys.executable, '-m', 'servo_ros.cli.main', 'simulate', '--scenario', 'nope'],
        capture_output=True,
        text=True,
        check=False,
    )
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and 'unknown scenario' in lines[0]
    assert 'Traceback' not in r.stderr


def test_bad_params_file_is_one_line_error(tmp_path: object) -> None:
    from pathlib import Path

    assert isinstance(tmp_path, Path)
    f = tmp_path / 'bad.yaml'
    f.write_text('/**:\n  ros__parameters:\n    kg: -5.0\n')
    r = subprocess.run(
        [sys.executable, '-m', 'servo_ros.cli.main', 'simulate', '--params-file', str(f)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert r.returncode == 2
    assert len(r.stderr.strip().splitlines()) == 1
    assert "'kg'" in r.stderr and '-5.0' in r.stderr


@pytest.mark.parametrize('scenario', ['paper', 'large_step'])
def test_region_every_certified_start_converges(
    capsys: pytest.CaptureFixture[str], scenario: str
) -> None:
    # the Lyapunov theorem: every start inside {V <= c*} converges; the simulated map must agree
    out = _json(
        capsys,
        [
            'region',
            '--scenario',
            scenario,
            '--grid',
            '15',
            '--directions',
            '1024',
            '--theta-max',
            '0.05',
            '--omega-max',
            '1.0',
            '--json',
        ],
    )
    for p in ('P_eq26', 'P_lyapunov_eq'):
        roa = out[p]['roa']  # type: ignore[index]
        assert roa['n_inside'] >= 1
        assert roa['n_inside_converged'] == roa['n_inside']
        assert roa['min_V0_diverged'] == 'inf' or roa['min_V0_diverged'] > roa['c_star']
