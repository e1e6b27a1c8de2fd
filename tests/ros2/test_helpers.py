"""The ``ros2 param`` helper against a stand-in ``ros2``: what is retried and what is final."""

from __future__ import annotations

import os
import stat
from pathlib import Path

import pytest

from tests.ros2 import helpers
from tests.ros2.helpers import Ros2, ToolTimeoutError

# a stand-in `ros2`: the n-th call (counted in a file) does what line n of the plan says
FAKE = """#!/bin/sh
n=$(($(cat "$0.n" 2>/dev/null || echo 0) + 1)); echo $n > "$0.n"
case $(sed -n "${n}p" "$0.plan") in
  hang) exec sleep 600 ;;
  miss) echo 'Node not found'; exit 1 ;;
  fail) echo 'Parameter kg not set' >&2; exit 1 ;;
  *) echo "Double value is: 400.0" ;;
esac
"""


def _ros2(tmp_path: Path, plan: list[str]) -> tuple[Ros2, Path]:
    exe = tmp_path / 'bin' / 'ros2'
    exe.parent.mkdir()
    exe.write_text(FAKE)
    exe.chmod(exe.stat().st_mode | stat.S_IXUSR)
    Path(f'{exe}.plan').write_text('\n'.join(plan) + '\n')
    env = {'PATH': f'{exe.parent}{os.pathsep}{os.environ["PATH"]}', 'ROS_DOMAIN_ID': '0'}
    return Ros2(env, tmp_path, tmp_path), Path(f'{exe}.n')


def _calls(counter: Path) -> int:
    return int(counter.read_text())


@pytest.fixture
def short_try(monkeypatch: pytest.MonkeyPatch) -> float:
    monkeypatch.setattr(helpers, 'PARAM_TRY_S', 1.0)
    return 1.0


def test_a_hung_call_is_stopped_and_made_again(tmp_path: Path, short_try: float) -> None:
    ros, counter = _ros2(tmp_path, ['hang', 'miss', 'ok'])
    assert ros.param('get', '/controller', 'kg', timeout=30.0).stdout.strip().endswith('400.0')
    assert _calls(counter) == 3


def test_a_call_that_always_hangs_fails_in_time(tmp_path: Path, short_try: float) -> None:
    ros, counter = _ros2(tmp_path, ['hang'] * 10)
    with pytest.raises(ToolTimeoutError, match='did not end within 1 s'):
        ros.param('get', '/controller', 'kg', timeout=2.5)
    assert 2 <= _calls(counter) <= 3


def test_any_other_failure_is_final(tmp_path: Path, short_try: float) -> None:
    ros, counter = _ros2(tmp_path, ['fail', 'ok'])
    with pytest.raises(AssertionError, match='exited 1:\nParameter kg not set'):
        ros.param('get', '/controller', 'kg', timeout=30.0)
    assert _calls(counter) == 1
