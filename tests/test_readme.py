"""The README documents every parameter and every scenario (docs cannot drift from code)."""

from __future__ import annotations

from pathlib import Path

from servo_ros.core.config import config_dir
from servo_ros.core.schema import PARAMETERS

README = Path(__file__).resolve().parents[1] / 'README.md'


def test_every_parameter_is_documented() -> None:
    text = README.read_text()
    missing = [p.name for p in PARAMETERS if f'`{p.name}`' not in text]
    assert missing == []


def test_every_scenario_is_documented() -> None:
    text = README.read_text()
    names = sorted(p.stem for p in (config_dir() / 'scenarios').glob('*.yaml'))
    assert names
    assert [n for n in names if f'`{n}`' not in text] == []


def test_readme_names_the_two_commands() -> None:
    text = README.read_text()
    assert 'make run' in text and 'make test' in text
