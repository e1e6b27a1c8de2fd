"""servo-ros check on synthetic bags (simulate -> loop bag) and on bad input."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from servo_ros.errors import BagError, BagFormatError
from servo_ros.offline.checks import run_checks
from servo_ros.offline.record import load_run
from servo_ros.offline.synth import write_simulated_bag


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
    assert v['saturation order'] == 'pass'  # seed 000: integral stage first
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
