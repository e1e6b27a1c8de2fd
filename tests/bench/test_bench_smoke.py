"""Smoke test of the benchmark harness (``make bench ARGS=--quick`` with tiny sizes).

Benchmarks are never timed tests: these only check that the harness runs end to end, that
the JSON has the keys of issue 5 and that the figures are finite and positive.  Nothing
here compares a figure with a target.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from servo_ros.errors import ConfigError
from tools.bench.cli import main as bench_main
from tools.bench.harness import BENCHMARKS, Sizes, parse_only

ROOT = Path(__file__).resolve().parents[2]
"""The repository: ``python -m tools.bench`` runs from here."""

REQUIRED = (
    'pingpong_roundtrips_per_s',
    'multiprocess_steps_per_s',
    'skeleton_steps_per_s',
    'skeleton_cpu_us_per_step',
    'multiprocess_vs_skeleton',
    'composed_steps_per_s',
    'composed_recording_steps_per_s',
    'core_steps_per_s',
    'batch_speedup_vs_solve_ivp',
    'realtime',
    'peak_rss_mb',
    'recorder_msgs_per_s',
    'check_s_per_million_messages',
    'ratios',
    'targets',
    'notes',
    'machine',
)
REALTIME_KEYS = (
    'p50_period_error_us',
    'p99_period_error_us',
    'max_period_error_us',
    'p99_latency_us',
    'missed_steps',
    'late_steps',
)
TINY_CORE = [
    '--simulate-repeats', '1',
    '--batch-size', '50', '--batch-duration', '0.05', '--ivp-sample', '2',
    '--field-size', '20', '--field-duration', '0.05', '--field-sample', '2',
]  # fmt: skip


def _positive(x: Any) -> bool:
    return isinstance(x, int | float) and math.isfinite(x) and x > 0


def _bench_json(capsys: pytest.CaptureFixture[str], argv: list[str]) -> dict[str, Any]:
    assert bench_main(['--quick', '--json', *argv]) == 0
    out: dict[str, Any] = json.loads(capsys.readouterr().out)
    return out


def test_sizes_are_validated() -> None:
    with pytest.raises(ConfigError, match='batch_m'):
        Sizes(batch_m=0)
    with pytest.raises(ConfigError, match='ivp_sample'):
        Sizes.quick().override({'ivp_sample': 10**9})
    with pytest.raises(ConfigError, match='unknown size'):
        Sizes().override({'nonsense': 1})


def test_only_keeps_run_order_and_refuses_unknown_names() -> None:
    assert parse_only('batch,core') == ('core', 'batch')
    assert parse_only(None) == BENCHMARKS
    with pytest.raises(ConfigError, match='unknown benchmark'):
        parse_only('core,warp')


def test_core_benchmarks_run(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    page = tmp_path / 'RESULTS.md'
    res = _bench_json(
        capsys, ['--only', 'core,batch,field', *TINY_CORE, '--results-file', str(page)]
    )
    for k in REQUIRED:
        assert k in res, k
    assert _positive(res['core_steps_per_s'])
    assert _positive(res['batch_speedup_vs_solve_ivp'])
    assert _positive(res['field_speedup_vs_solve_ivp'])
    agree = res['batch_agreement']
    assert agree['holds'] and agree['max_abs_theta_diff_rad'] <= agree['bound_rad']
    # what did not run is null with a reason, never a number
    assert res['pingpong_roundtrips_per_s'] is None
    assert res['notes']['pingpong_roundtrips_per_s'].startswith('not available')
    assert res['realtime'] is None
    assert res['notes']['realtime'].startswith('not available')
    batch = next(t for t in res['targets'] if t['name'] == 'batch vs solve_ivp')
    assert isinstance(batch['pass'], bool)
    text = page.read_text()
    assert '## Targets' in text and res['machine']['git_commit'] in text


@pytest.mark.ros
def test_ros_benchmarks_run(tmp_path: Path) -> None:
    page = tmp_path / 'RESULTS.md'
    cmd = [
        sys.executable, '-m', 'tools.bench', '--quick', '--json',
        '--only', 'pingpong,lockstep,skeleton,composed,realtime,check',
        '--pingpong-count', '200', '--pingpong-warmup', '20', '--lockstep-steps', '300',
        '--realtime-duration', '1.0', '--results-file', str(page),
    ]  # fmt: skip
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=150, check=False, cwd=ROOT)
    assert p.returncode == 0, p.stderr[-2000:]
    res = json.loads(p.stdout)
    for k in REQUIRED:
        assert k in res, k
    for k in (
        'pingpong_roundtrips_per_s',
        'pingpong_inprocess_roundtrips_per_s',
        'multiprocess_steps_per_s',
        'skeleton_steps_per_s',
        'multiprocess_vs_skeleton',
        'composed_steps_per_s',
        'composed_recording_steps_per_s',
        'recorder_msgs_per_s',
    ):
        assert _positive(res[k]), (k, res['notes'].get(k))
    lat = res['pingpong_latency_us']
    assert 0 < lat['p50'] <= lat['p99'] <= lat['max']
    rt = res['realtime']
    assert rt is not None, res['notes'].get('realtime')
    for k in REALTIME_KEYS:
        assert isinstance(rt[k], int | float) and math.isfinite(rt[k]), k
    assert 0 <= rt['p50_period_error_us'] <= rt['p99_period_error_us'] <= rt['max_period_error_us']
    fl = rt['floor']  # the bare loop beside the loop, and what it does not explain
    assert fl['steps'] > 0 and 0 <= fl['p50_period_error_us'] <= fl['max_period_error_us']
    assert 0 <= rt['unexplained_overruns'] <= rt['overruns']
    assert 0 <= rt['unexplained_missed'] <= rt['missed_steps']
    assert 'stalls_us' not in fl and 'period_errors_us' not in res['details']['realtime']
    assert res['peak_rss_mb'] and all(_positive(v) for v in res['peak_rss_mb'].values())
    assert {'plant', 'controller', 'monitor', 'reference'} <= set(res['peak_rss_mb'])
    assert _positive(res['ratios']['multiprocess_over_pingpong'])
    sk = res['skeleton_cpu_us_per_step']
    assert set(sk) == {'plant', 'controller', 'reference', 'monitor', 'recorder', 'total'}
    assert res['composed_recording_matches_simulate'] is True
    assert res['composed_recording_lost_messages'] == 0
    assert _positive(res['bag_read_s_per_million_messages'])
    assert res['check_s_per_million_messages'] is None or _positive(
        res['check_s_per_million_messages']
    )
    assert '## Real time at 1 kHz' in page.read_text()


@pytest.mark.ros
def test_bridge_benchmark_runs() -> None:
    pytest.importorskip('foxglove')
    pytest.importorskip('websockets')
    cmd = [
        sys.executable, '-m', 'tools.bench', '--quick', '--json',
        '--only', 'bridge', '--lockstep-steps', '300',
    ]  # fmt: skip
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=600, check=False, cwd=ROOT)
    assert p.returncode == 0, p.stderr[-2000:]
    res = json.loads(p.stdout)
    for k in ('none', 'idle', 'client'):
        assert _positive(res[f'bridge_{k}_steps_per_s']), res['notes']
    assert _positive(res['bridge_idle_over_none']) and _positive(res['bridge_client_over_none'])
    assert _positive(res['bridge_client_cpu_us_per_step'])
    # the client got data, no more than the bridge forwarded; the trajectory is untouched
    assert 0 < res['bridge_client_messages'] <= res['bridge_forwarded_messages']
    assert res['bridge_matches_simulate'] is True


@pytest.mark.parametrize(
    ('argv', 'what'),
    [(['--lockstep-steps', '0'], '--lockstep-steps'), (['--results-file', '.'], '--results-file')],
)
def test_bad_bench_options_are_one_line_exit_2(
    argv: list[str], what: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exc:
        bench_main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and what in err[0] and 'Traceback' not in err[0], err


def test_make_bench_runs_from_the_repository_not_the_installed_package() -> None:
    """``python -m tools.bench`` from the repository root; ``servo-ros`` has no bench."""
    root = ROOT
    p = subprocess.run(
        [sys.executable, '-m', 'tools.bench', '--help'], cwd=root, capture_output=True,
        text=True, timeout=120,
    )  # fmt: skip
    assert p.returncode == 0 and '--only' in p.stdout, p.stderr
    q = subprocess.run(
        [sys.executable, '-m', 'servo_ros.cli.main', 'bench'], cwd=root, capture_output=True,
        text=True, timeout=120,
    )  # fmt: skip
    assert q.returncode == 2 and "invalid choice: 'bench'" in q.stderr, q.stderr
