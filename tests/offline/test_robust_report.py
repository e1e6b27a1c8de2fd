"""``servo-ros report ROBUST.json``: the robustness page (histograms, margins, worst runs)."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
import yaml

pytest.importorskip('matplotlib')

from servo_ros.cli.main import main
from servo_ros.core.simulate import ARCSEC, SETTLE_BAND
from servo_ros.offline.robust_report import load_robust, number, worst_runs

FAST = [
    '--samples', '60', '--region-samples', '2', '--region-directions', '64',
    '--recertify-directions', '0', '--linear-maxfev', '10', '--workers', '1',
]  # fmt: skip


@pytest.fixture(scope='module')
def robust_json(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp('robust')
    short = d / 'short.yaml'
    short.write_text(yaml.safe_dump({'/**': {'ros__parameters': {'duration': 1.6}}}))
    out = d / 'robust.json'
    with pytest.MonkeyPatch.context() as mp:
        import io
        import sys

        buf = io.StringIO()
        mp.setattr(sys, 'stdout', buf)
        rc = main(['robust', '--scenario', 'large_step', '--params-file', str(short), *FAST,
                   '--json'])  # fmt: skip
    assert rc == 0
    out.write_text(buf.getvalue())
    return out


def test_the_json_carries_histograms_and_corner_values(robust_json: Path) -> None:
    data = load_robust(robust_json)
    mc = data['montecarlo']
    for name, h in mc['histograms'].items():
        assert sum(h['counts']) + h['nonfinite'] == mc['computed'], name
        if h['counts']:
            edges = h['edges']
            assert len(edges) == len(h['counts']) + 1
            assert edges[0] <= number(mc[name]['p50']) <= edges[-1] or not np.isfinite(
                number(mc[name]['p50'])
            )
    # the conventional allocation never settles on large_step: no finite settle time
    conv = mc['conventional']['histograms']['settle_time_s']
    assert conv['nonfinite'] == mc['conventional']['computed'] and conv['counts'] == []
    lin = data['linear']
    assert all(len(v) == lin['corners'] for v in lin['corner_values'].values())
    assert data['params_files'][0].endswith('short.yaml')
    assert data['duration'] == 1.6


def test_worst_runs_are_the_monte_carlo_trajectories(robust_json: Path) -> None:
    """The page simulates the worst sets again with ``simulate``; the batch of the Monte
    Carlo is bit for bit ``simulate`` (tests/core/test_robust.py), so the re-run's settle
    time and peak error are the JSON's worst values exactly."""
    data = load_robust(robust_json)
    mc = data['montecarlo']
    runs = {(r.allocation, r.label): r for r in worst_runs(data)}
    r = runs[('integral_first', 'worst settle time')]
    assert r.values == mc['settle_time_s']['worst_set']
    out = np.nonzero(r.error_arcsec * ARCSEC > SETTLE_BAND)[0]
    h = r.t[1] - r.t[0]
    assert (out[-1] + 1) * h == pytest.approx(mc['settle_time_s']['max'], abs=1e-12)
    p = runs[('integral_first', 'worst overshoot')]
    assert p.values == mc['overshoot_pct']['worst_set']
    assert runs[('integral_first', 'nominal')].values == {}
    assert ('conventional', 'nominal') in runs
    # each set once: the conventional first diverged set is its worst settle-time set too
    conv = {
        tuple(sorted(r.values.items())) for r in runs.values() if r.allocation == 'conventional'
    }
    assert tuple(sorted(mc['conventional']['diverged']['worst_set'].items())) in conv


def test_report_writes_the_robustness_page(robust_json: Path, tmp_path: Path) -> None:
    out = tmp_path / 'page'
    assert main(['report', str(robust_json), '-o', str(out)]) == 0
    names = sorted(p.name for p in out.iterdir())
    assert names == ['index.html', 'robust_histograms.png', 'robust_margins.png',
                     'robust_worst.png']  # fmt: skip
    for png in out.glob('*.png'):
        assert png.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    page = (out / 'index.html').read_text()
    for section in ('Tolerance box', 'Linear layer', 'In the large (Wang 1979)', 'Monte Carlo',
                    'Worst trajectories', 'Trajectories simulated'):  # fmt: skip
        assert section in page, section
    assert len(re.findall(r'<img src="robust_\w+\.png"', page)) == 3
    worst = json.loads(robust_json.read_text())['linear']['worst_phase_margin_deg']
    assert f'{worst["value"]:.6g}' in page


@pytest.mark.parametrize(
    ('extra', 'what'),
    [
        (['--scenario', 'large_step'], '--scenario: for a bag, not for a servo-ros robust file'),
        (['--slice-time', '1'], '--slice-time: for a bag'),
    ],
)
def test_bag_options_with_a_robust_file_are_one_line_exit_2(
    robust_json: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    extra: list[str],
    what: str,
) -> None:
    assert main(['report', str(robust_json), '-o', str(tmp_path / 'x'), *extra]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and what in err[0], err
    assert not (tmp_path / 'x').exists()


def test_a_json_that_is_not_a_robust_output_is_one_line_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    f = tmp_path / 'other.json'
    f.write_text('{"a": 1}')
    assert main(['report', str(f), '-o', str(tmp_path / 'x')]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'not the output of servo-ros robust --json' in err[0], err
