"""``servo-ros bag info|recover``: JSON contracts, tables, exit codes and one-line errors."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest
from mcap.reader import make_reader

from servo_ros.cli.main import main
from tests.bag.conftest import TOPICS, Written, record_ends, write_sample


def _json(capsys: pytest.CaptureFixture[str], argv: list[str]) -> dict[str, object]:
    assert main(argv) == 0
    out: dict[str, object] = json.loads(capsys.readouterr().out)
    return out


@pytest.fixture
def sample(tmp_path: Path) -> Written:
    return write_sample(tmp_path, 'bag', n=600, chunk_size=4096)


def test_info_json_counts_every_topic(sample: Written, capsys: pytest.CaptureFixture[str]) -> None:
    d = _json(capsys, ['bag', 'info', str(sample.path), '--json'])
    assert d['message_count'] == len(sample.data)
    assert d['start_ns'] == sample.log[0] and d['end_ns'] == sample.log[-1]
    assert d['duration_ns'] == sample.log[-1] - sample.log[0]
    assert d['storage_identifier'] == 'mcap' and d['files'] == ['bag_0.mcap']
    assert d['warnings'] == []
    topics = {t['name']: t for t in d['topics']}  # type: ignore[attr-defined]
    assert set(topics) == set(TOPICS)
    for name, (type_name, qos) in TOPICS.items():
        assert topics[name]['type'] == type_name
        assert topics[name]['message_count'] == sample.count(name)
        got = [q['reliability'] for q in topics[name]['offered_qos_profiles']]
        assert got == [q.reliability for q in qos]
    with open(sample.path / 'bag_0.mcap', 'rb') as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and d['chunk_count'] == len(summary.chunk_indexes) > 1


def test_info_table(sample: Written, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(['bag', 'info', str(sample.path)]) == 0
    out = capsys.readouterr().out
    for name, (type_name, _) in TOPICS.items():
        line = next(x for x in out.splitlines() if x.startswith(name + ' '))
        assert type_name in line and f' {sample.count(name)} ' in line
    assert f'{len(sample.data)}' in out


def _cut(sample: Written, keep_fraction: float) -> tuple[int, int]:
    """Cut the MCAP file inside a record; return (cut offset, end of the last whole record)."""
    mcap = sample.path / 'bag_0.mcap'
    ends = record_ends(mcap)
    cut = int(mcap.stat().st_size * keep_fraction)
    good = max(e for e in ends if e <= cut)
    assert good < cut  # the cut is inside a record
    with open(mcap, 'r+b') as f:
        f.truncate(cut)
    return cut, good


def _complete_chunk_messages(sample: Written, good_end: int) -> Counter[str]:
    """Messages of the chunks that end before ``good_end``, from the intact file's summary."""
    with open(sample.path / 'bag_0.mcap', 'rb') as f:
        s = make_reader(f).get_summary()
    assert s is not None
    whole = [c for c in s.chunk_indexes if c.chunk_start_offset + c.chunk_length <= good_end]
    last_time = max(c.message_end_time for c in whole)
    # the sample is written in log-time order, one message per millisecond
    return Counter(t for t, log in zip(sample.topic, sample.log, strict=True) if log <= last_time)


def test_recover_json_reports_kept_messages_and_dropped_bytes(
    sample: Written, capsys: pytest.CaptureFixture[str]
) -> None:
    mcap = sample.path / 'bag_0.mcap'
    intact = mcap.read_bytes()
    cut, good = _cut(sample, 0.6)
    mcap.write_bytes(intact)  # the expectation comes from the intact file's summary
    expected = _complete_chunk_messages(sample, good)
    assert 0 < sum(expected.values()) < len(sample.data)
    mcap.write_bytes(intact[:cut])

    assert main(['bag', 'info', str(sample.path)]) == 2  # truncated: one line, exit 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith('servo-ros bag: error: ')

    d = _json(capsys, ['bag', 'recover', str(sample.path), '--json'])
    assert d['rewritten'] is True and d['metadata_rebuilt'] is True
    assert d['kept'] == dict(expected)
    assert d['message_count'] == sum(expected.values())
    assert d['dropped_bytes'] == cut - good
    assert d['original_size'] == cut
    assert d['original_paths'] == [str(sample.path / 'bag_0.mcap.truncated')]
    # the recovered bag is intact: info agrees and a second recover changes nothing
    info = _json(capsys, ['bag', 'info', str(sample.path), '--json'])
    assert info['message_count'] == d['message_count'] and info['warnings'] == []
    again = _json(capsys, ['bag', 'recover', str(sample.path), '--json'])
    assert again['rewritten'] is False and again['dropped_bytes'] == 0
    assert again['kept'] == d['kept']


def test_recover_table(sample: Written, capsys: pytest.CaptureFixture[str]) -> None:
    _cut(sample, 0.5)
    assert main(['bag', 'recover', str(sample.path)]) == 0
    out = capsys.readouterr().out
    assert 'rebuilt from the readable part' in out
    assert 'bytes dropped' in out and 'messages kept' in out
    for name in TOPICS:
        assert any(x.startswith(name + ' ') for x in out.splitlines())
    assert main(['bag', 'recover', str(sample.path)]) == 0
    assert 'intact; nothing changed' in capsys.readouterr().out


def test_recover_rebuilds_only_a_stale_metadata_file(
    sample: Written, capsys: pytest.CaptureFixture[str]
) -> None:
    (sample.path / 'metadata.yaml').unlink()
    d = _json(capsys, ['bag', 'recover', str(sample.path), '--json'])
    assert d['rewritten'] is False and d['metadata_rebuilt'] is True
    assert d['message_count'] == len(sample.data)
    assert d['kept'] == dict(Counter(sample.topic))


@pytest.mark.parametrize('action', ['info', 'recover'])
def test_bad_input_gives_one_line_and_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], action: str
) -> None:
    foreign = tmp_path / 'foreign'
    foreign.mkdir()
    (foreign / 'foreign_0.mcap').write_bytes(b'not an mcap file at all')
    empty = tmp_path / 'empty'
    empty.mkdir()
    for bag in (tmp_path / 'missing', foreign, empty, tmp_path / 'x.txt'):
        if bag.name == 'x.txt':
            bag.write_text('hello')
        assert main(['bag', action, str(bag)]) == 2, bag
        cap = capsys.readouterr()
        assert cap.out == ''
        lines = cap.err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith('servo-ros bag: error: '), lines
    assert (foreign / 'foreign_0.mcap').read_bytes() == b'not an mcap file at all'


def test_bag_needs_an_action(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as e:
        main(['bag'])
    assert e.value.code == 2
    assert 'ACTION' in capsys.readouterr().err


def test_the_console_script_runs(sample: Written, tmp_path: Path) -> None:
    copy = tmp_path / 'copy'
    shutil.copytree(sample.path, copy)
    r = subprocess.run(
        [sys.executable, '-m', 'servo_ros.cli.main', 'bag', 'info', str(copy), '--json'],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)['message_count'] == len(sample.data)
