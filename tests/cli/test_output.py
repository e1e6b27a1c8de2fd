"""The one table printer (servo_ros.cli.output): every table fits WIDTH columns, nothing lost."""

from __future__ import annotations

import io
import json
from collections.abc import Sequence
from pathlib import Path

import pytest

from servo_ros.cli.bag_cmd import custom_data_rows
from servo_ros.cli.main import main
from servo_ros.cli.output import MIN_COLUMN, WIDTH, Progress, column_widths, table, wrap_text
from tests.bag.conftest import write_sample
from tests.offline.synth import write_simulated_bag

LOOP_YAML = (
    'allocation: integral_first\namplifier_limit: 10.0\nkg: 362.7371491428448\n'
    'lead_a: 1.6782004539\nlead_stages: 5\nlead_t: 0.02205520\nk_list:\n- 1.0\n- 2.5\n'
)


def _table(rows: Sequence[Sequence[object]], **kw: object) -> str:
    buf = io.StringIO()
    table(rows, out=buf, **kw)  # type: ignore[arg-type]
    return buf.getvalue()


def _words(text: str) -> list[str]:
    return text.split()


def test_wide_cells_wrap_within_the_width_and_keep_every_word() -> None:
    reason = ' '.join(f'word{i}' for i in range(120))  # ~ 800 characters
    rows = [('eq. (31) P from eq. (26)', 'P11 = 1.3630', 'P11 = 0.9644', 'differs', reason)]
    out = _table(rows, header=('item', 'printed', 'computed', 'verdict', 'reason'), title='T')
    lines = out.splitlines()
    assert max(map(len, lines)) <= WIDTH
    assert len(lines) > 5  # the reason took several lines
    # the short columns are untouched, the reason column holds every word in order
    assert lines[1].startswith('item') and 'eq. (31) P from eq. (26)  P11 = 1.3630' in lines[3]
    start = lines[1].index('reason')
    assert _words(' '.join(x[start:] for x in lines[3:])) == _words(reason)


def test_a_table_that_fits_is_printed_as_before() -> None:
    out = _table([('a', 1.5, 'x'), ('bb', 2, 'yy')], header=('k', 'v', 'n'))
    assert out.splitlines() == ['k   v    n', '--  ---  --', 'a   1.5  x', 'bb  2    yy', '']


def test_embedded_newlines_become_continuation_lines_in_their_column() -> None:
    out = _table([('key', 'line one\n  indented: 2'), ('next', 'v')], header=('k', 'value'))
    assert out.splitlines()[2:5] == ['key   line one', '        indented: 2', 'next  v']


@pytest.mark.parametrize('width', [40, 60, 100])
def test_column_widths_fit_and_never_go_below_the_minimum(width: int) -> None:
    natural = [4, 30, 200, 7, 90]
    w = column_widths(natural, width)
    fits = sum(w) + 2 * (len(w) - 1) <= width
    assert fits or all(x == MIN_COLUMN for x, n in zip(w, natural, strict=True) if n > x)
    assert fits == (width >= 4 + 7 + 3 * MIN_COLUMN + 4 * 2)  # narrow ones, minima, gaps
    assert all(min(n, MIN_COLUMN) <= x <= n for x, n in zip(w, natural, strict=True))
    assert w[0] == 4 and w[3] == 7  # narrow columns are never squeezed
    assert column_widths([3, 5], width) == [3, 5]


def test_wrap_text_cuts_a_word_longer_than_the_width() -> None:
    assert wrap_text('x' * 25, 10) == ['x' * 10, 'x' * 10, 'x' * 5]
    assert wrap_text('', 10) == ['']


def test_custom_data_summary_labels_and_loop_parameters() -> None:
    rows = dict(
        custom_data_rows(
            {
                'servo_ros.scenario': 'large_step',
                'servo_ros.mode': 'lockstep',
                'servo_ros.sample_period': '0.001',
                'servo_ros.namespace': '/robot1',
                'servo_ros.loop': LOOP_YAML,
                'other.notes': 'first\nsecond\nthird',
            }
        )
    )
    assert rows['scenario'] == 'large_step' and rows['mode'] == 'lockstep'
    assert rows['sample period [s]'] == '0.001' and rows['namespace'] == '/robot1'
    loop = rows['loop parameters (7)']
    assert 'kg=362.737' in loop and 'lead_stages=5' in loop and 'k_list=[1, 2.5]' in loop
    assert '\n' not in loop
    assert rows['custom_data.other.notes'] == 'first ... (3 lines, see --json)'


def test_bag_info_fits_and_json_keeps_the_full_yaml(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    custom = {'servo_ros.scenario': 'default', 'servo_ros.loop': LOOP_YAML}
    bag = write_sample(tmp_path, 'bag', n=60, custom_data=custom).path
    assert main(['bag', 'info', str(bag)]) == 0
    out = capsys.readouterr().out
    assert max(map(len, out.splitlines())) <= WIDTH
    assert 'scenario' in out and 'lead_t=0.0220552' in out and 'amplifier_limit: ' not in out
    assert main(['bag', 'info', str(bag), '--json']) == 0
    assert json.loads(capsys.readouterr().out)['custom_data'] == custom


def test_check_table_fits(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bag = write_simulated_bag('default', tmp_path, 'run', duration=1.0)
    main(['check', str(bag)])
    out = capsys.readouterr().out
    assert 'monitor alarms' in out and max(map(len, out.splitlines())) <= WIDTH


def test_reproduce_table_fits(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(['reproduce', '--paper', 'zhang2001', '--quick']) == 0
    out = capsys.readouterr().out
    assert 'printed values checked' in out and max(map(len, out.splitlines())) <= WIDTH
    assert main(['reproduce', '--paper', 'zhang2001', '--quick', '--json']) == 0
    rows = json.loads(capsys.readouterr().out)['zhang2001']['rows']
    for r in rows:  # every word of every reason reached the table (wrapped, not cut)
        assert r['reason'].split()[-1] in out


class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_rewrites_one_line_on_a_terminal_and_is_off_on_a_pipe() -> None:
    tty = _Tty()
    live = Progress('servo-ros x', stream=tty)
    live('step one, a long text')
    live('two')
    live.done()
    text = tty.getvalue()
    assert '\n' not in text and text.count('\r') == 4 and text.endswith('\r')  # 2 updates, clear
    assert 'servo-ros x: [' in text and 'two' in text
    assert all(len(p) < WIDTH for p in text.split('\r'))
    pipe = io.StringIO()
    Progress('servo-ros x', stream=pipe)('hidden')
    assert pipe.getvalue() == ''
    forced = io.StringIO()
    live = Progress('servo-ros x', force=True, stream=forced)
    live('a')
    live('b')
    live.done()
    assert [x.split('] ')[1] for x in forced.getvalue().splitlines()] == ['a', 'b']
