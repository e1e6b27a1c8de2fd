"""Every subcommand with bad values: one line on stderr naming the option as typed, exit
status 2, no traceback, nothing left behind (no run directory, no output)."""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from servo_ros.cli.main import main

REPO = Path(__file__).resolve().parents[2]

# (argv, text the one-line message must contain); {tmp} is the test's directory, {file} an
# existing file there, {full} a non-empty directory that is neither a bag nor a report, {bag}
# an existing (fake) bag, {cut} a bag whose 100-byte MCAP file holds nothing
CASES: list[tuple[list[str], str]] = [
    (['design', '--crossover', '-5'], '--crossover'),
    (['design', '--crossover', 'x'], '--crossover'),
    (['design', '--phase-margin', '95'], '--phase-margin'),
    (['design', '--stages', '0'], '--stages'),
    (['design', '--sample-period', '1'], '--sample-period'),
    (['design', '--params-file', '{tmp}'], 'is a directory'),
    (['design', '--params-file', '{tmp}/nope.yaml'], 'does not exist'),
    (['design', '--scenario', 'nope'], 'nope'),
    (['simulate', '--duration', '0'], '--duration'),
    (['simulate', '--duration', 'nan'], '--duration'),
    (['region', '--grid', '0'], '--grid'),
    (['region', '--theta-max', '-1'], '--theta-max'),
    (['region', '--directions', '5'], '--directions'),
    (['reproduce', '--paper', 'nope'], '--paper'),
    (['run', '--domain-id', '-1'], '--domain-id'),
    (['run', '--domain-id', '233'], '--domain-id'),
    (['run', '--domain-id', '500'], '[0, 232]'),
    (['run', '--rt-priority', '0', '--realtime'], '--rt-priority'),
    (['run', '--rt-priority', '200', '--realtime'], '--rt-priority'),
    (['run', '--rt-priority', '50'], '--realtime'),
    (['run', '--duration', '-1'], '--duration'),
    (['run', '--bag', '{bag}'], '--overwrite'),
    (['run', '--bag', '{file}'], '--bag'),
    (['run', '--bag', '{tmp}/no/such/dir'], '--bag'),
    (['run', '--overwrite'], '--bag'),
    (['run', '--run-dir', '{file}'], '--run-dir'),
    (['run', '--scenario', 'nope'], 'nope'),
    (['check', '{tmp}/missing'], 'missing'),
    (['check', '{cut}'], 'servo-ros bag recover'),
    (['report', '{bag}', '-o', '{file}'], '-o/--output'),
    (['report', '{bag}', '-o', '{full}'], 'not empty'),
    (['report', '{bag}', '--slice-time', '-1', '-o', '{tmp}/r'], '--slice-time'),
    (['replay', '{bag}', '--rate', '0'], '--rate'),
    (['replay', '{bag}', '--domain', '500'], '--domain'),
    (['bag', 'info', '{tmp}/missing'], 'missing'),
    (['bag', 'recover', '{cut}'], 'nothing to recover'),
    (['bag', 'frobnicate', '{bag}'], 'frobnicate'),
]


def _leftovers(tmpdir: Path) -> list[str]:
    return sorted(p.name for p in tmpdir.iterdir() if p.name.startswith('servo_ros_run_'))


@pytest.fixture
def place(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> dict[str, str]:
    work = tmp_path / 'w'
    work.mkdir()
    (work / 'f.txt').write_text('x')
    full = work / 'full'
    full.mkdir()
    (full / 'notes.txt').write_text('mine')
    bag = work / 'bag'
    bag.mkdir()
    (bag / 'metadata.yaml').write_text('x: 1\n')
    from servo_ros.bag import BagWriter
    from servo_ros.cdr import encode_clock

    with BagWriter(work, 'cut') as w:  # a real bag, then cut to its first 100 bytes
        w.add_topic('/clock', 'rosgraph_msgs/msg/Clock')
        for k in range(100):
            w.write('/clock', encode_clock(k * 1_000_000), k * 1_000_000, k * 1_000_000)
    cut = work / 'cut'
    mcap = next(cut.glob('*.mcap'))
    mcap.write_bytes(mcap.read_bytes()[:100])
    tmpdir = tmp_path / 'tmp'  # the temp dir of the command: a run dir would appear here
    tmpdir.mkdir()
    monkeypatch.setenv('TMPDIR', str(tmpdir))
    monkeypatch.setattr(tempfile, 'tempdir', None)
    return {
        'tmp': str(work),
        'file': str(work / 'f.txt'),
        'full': str(full),
        'bag': str(bag),
        'cut': str(cut),
        'tmpdir': str(tmpdir),
    }


def _snapshot(root: Path) -> dict[str, int]:
    return {str(p.relative_to(root)): p.stat().st_size for p in root.rglob('*')}


@pytest.mark.parametrize(('argv', 'needle'), CASES, ids=[' '.join(c[0]) for c in CASES])
def test_bad_value_is_one_line_exit_2(
    argv: list[str], needle: str, place: dict[str, str], capsys: pytest.CaptureFixture[str]
) -> None:
    args = [a.format(**place) for a in argv]
    work, tmpdir = Path(place['tmp']), Path(place['tmpdir'])
    before = _snapshot(work)
    try:
        rc = main(args)
    except SystemExit as exc:  # argparse
        rc = exc.code
    err = capsys.readouterr().err
    assert rc == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f'servo-ros {args[0]}'), lines[0]
    assert needle in lines[0], lines[0]
    assert 'Traceback' not in err
    assert _snapshot(work) == before  # nothing written, moved or removed
    assert _leftovers(tmpdir) == [] and list(tmpdir.iterdir()) == []


def test_a_real_process_prints_no_traceback(place: dict[str, str]) -> None:
    """The same through the console entry point (a separate interpreter)."""
    for argv in (['run', '--domain-id', '-1'], ['design', '--crossover', '-5']):
        p = subprocess.run(
            [sys.executable, '-m', 'servo_ros.cli.main', *argv],
            capture_output=True,
            text=True,
            check=False,
            cwd=REPO,
            env={**os.environ, 'TMPDIR': place['tmpdir']},
        )
        assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1, p.stderr
        assert 'Traceback' not in p.stderr and p.stdout == ''
