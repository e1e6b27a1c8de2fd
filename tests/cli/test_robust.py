"""``servo-ros robust``: the JSON keys of issue 14, the table, bad input (one line, exit 2)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from servo_ros.cli.main import main

# a short large_step (the loop settles at ~1.2 s) and a cheap large layer
FAST = [
    '--samples',
    '40',
    '--region-samples',
    '2',
    '--region-directions',
    '64',
    '--recertify-directions',
    '0',
    '--linear-maxfev',
    '0',
    '--workers',
    '1',
]


@pytest.fixture(scope='module')
def short(tmp_path_factory: pytest.TempPathFactory) -> Path:
    f = tmp_path_factory.mktemp('robust') / 'short.yaml'
    f.write_text(yaml.safe_dump({'/**': {'ros__parameters': {'duration': 1.4}}}))
    return f


def _value(out: dict[str, object], dotted: str) -> object:
    v: object = out
    for k in dotted.split('.'):
        assert isinstance(v, dict), dotted
        v = v[k]
    return v


def test_json_keys_of_the_issue(short: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert (
        main(['robust', '--scenario', 'large_step', '--params-file', str(short), '--json', *FAST])
        == 0
    )
    out = json.loads(capsys.readouterr().out)
    for key in (
        'linear.worst_phase_margin_deg',
        'linear.worst_gain_margin_db',
        'linear.robust_stability_margin',
        'large.min_cstar_over_v0',
        'montecarlo.diverged',
    ):
        assert 'worst_set' in _value(out, key), key  # type: ignore[operator]
    st = _value(out, 'montecarlo.settle_time_s')
    assert isinstance(st, dict)
    assert st['p50'] <= st['p95'] <= st['max'] and set(st['worst_set']) == set(out['box'])
    assert _value(out, 'montecarlo.trajectories') == 40
    assert _value(out, 'montecarlo.missing') == 0
    # the comparison of Wang 1979: the conventional allocation over the same sets
    assert _value(out, 'montecarlo.conventional.diverged.count') == 40
    ratio = _value(out, 'large.min_cstar_over_v0.value')
    conv = _value(out, 'large.conventional.min_cstar_over_v0.value')
    assert isinstance(ratio, float) and isinstance(conv, float) and conv < ratio
    pm = _value(out, 'linear.worst_phase_margin_deg')
    assert isinstance(pm, dict) and pm['value'] <= pm['nominal']


def test_table(short: Path, capsys: pytest.CaptureFixture[str]) -> None:
    args = ['robust', '--params-file', str(short), *FAST, '--samples', '20', '--no-compare']
    assert main(args) == 0
    text = capsys.readouterr().out
    assert 'robust_stability_margin' in text and 'Monte Carlo (integral_first)' in text
    assert 'conventional' not in text.split('In the large')[1].split('Monte Carlo')[0]


@pytest.mark.parametrize(
    ('extra', 'text'),
    [
        (['--samples', '-1'], '--samples'),
        (['--dask', 'local:x'], 'local:N'),
        (['--dask', 'local', '--workers', '2'], 'not allowed with'),
        (['--recertify-directions', '3'], 'recertify_directions'),
        (['--tolerances', 'kg: {tolerance: 2.0}'], "'kg'"),
        (['--tolerances', 'kg: {tolerance: 0.0}'], 'zero-width'),
        (['--tolerances', 'kg: {tolerance: 0.1, distribution: normal}'], 'sigma'),
    ],
)
def test_bad_input_is_one_line_exit_2(
    tmp_path: Path, extra: list[str], text: str, capsys: pytest.CaptureFixture[str]
) -> None:
    if extra[0] == '--tolerances':
        f = tmp_path / 'tol.yaml'
        f.write_text(yaml.safe_dump({'robust': {'ros__parameters': yaml.safe_load(extra[1])}}))
        extra = ['--params-file', str(f)]
    try:
        rc = main(['robust', *extra])
    except SystemExit as exc:  # argparse
        rc = int(exc.code or 0)
    cap = capsys.readouterr()
    assert rc == 2, cap.err
    lines = cap.err.strip().splitlines()
    assert len(lines) == 1 and text in lines[0], cap.err
    assert cap.out == ''


def test_start_at_the_origin_is_certified(capsys: pytest.CaptureFixture[str]) -> None:
    # the default scenario holds zero from rest: V(x0) = 0, c*/V(x0) is inf, not an error
    args = ['robust', '--scenario', 'default', '--json', *FAST, '--samples', '5', '--no-compare']
    assert main(args) == 0
    out = json.loads(capsys.readouterr().out)
    assert _value(out, 'large.min_cstar_over_v0.value') == 'inf'
    assert _value(out, 'large.nominal.cstar_over_v0') == 'inf'
    assert _value(out, 'montecarlo.diverged.count') == 0
