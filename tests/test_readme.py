"""The README is the front door: it names the two commands, every command, every scenario,
draws the nodes with the topics of ``servo_ros.interface``, and links the parameter page,
which names every parameter (docs cannot drift from code)."""

from __future__ import annotations

import re
from pathlib import Path

from servo_ros import interface
from servo_ros.cli.main import SUBCOMMANDS
from servo_ros.core.config import config_dir
from servo_ros.core.schema import PARAMETERS

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / 'README.md'
PARAMETERS_PAGE = ROOT / 'docs' / 'parameters.md'
NODES_PAGE = ROOT / 'docs' / 'nodes.md'

TOPIC_BOX = re.compile(r'\["([^"<]+)<br/>([a-z_]+/msg/[A-Za-z0-9]+)"\]')
"""A topic box of the diagram: ``id["name<br/>pkg/msg/Type"]``."""


def _diagram() -> str:
    blocks = re.findall(r'```mermaid\n(.*?)```', README.read_text(), flags=re.DOTALL)
    assert len(blocks) == 1, 'the README has one mermaid diagram'
    return blocks[0]


def test_readme_links_the_parameter_page() -> None:
    assert '](docs/parameters.md)' in README.read_text()


def test_every_parameter_is_on_the_parameter_page() -> None:
    text = PARAMETERS_PAGE.read_text()
    missing = [p.name for p in PARAMETERS if f'| `{p.name}` |' not in text]
    assert missing == []


def test_every_scenario_is_documented() -> None:
    text = README.read_text()
    names = sorted(p.stem for p in (config_dir() / 'scenarios').glob('*.yaml'))
    assert names
    assert [n for n in names if f'`{n}`' not in text] == []


def test_readme_names_the_two_commands() -> None:
    text = README.read_text()
    assert 'make run' in text and 'make test' in text


def test_every_command_has_its_line() -> None:
    text = README.read_text()
    assert [c for c in SUBCOMMANDS if f'| `{c}` |' not in text] == []


def test_the_diagram_draws_every_topic_of_the_interface() -> None:
    boxes = dict(TOPIC_BOX.findall(_diagram()))
    topics = [
        interface.JOINT_STATES,
        interface.COMMAND,
        interface.CONTROLLER_STATE,
        interface.REFERENCE,
        interface.TRACKING,
        interface.LYAPUNOV,
        interface.CLOCK,
        interface.RECORDER_PROGRESS,
        interface.MONITOR_PROGRESS,
        interface.DIAGNOSTICS,
    ]
    assert sorted(boxes) == sorted(topics)


def test_the_diagram_types_are_those_of_the_nodes_page() -> None:
    rows = [
        [cell.strip() for cell in line.split('|')[1:3]]
        for line in NODES_PAGE.read_text().splitlines()
        if line.startswith('| `')
    ]
    boxes = TOPIC_BOX.findall(_diagram())
    assert boxes
    wrong = [
        (name, kind)
        for name, kind in boxes
        if not any(f'`{name}`' in names and cell == f'`{kind}`' for names, cell in rows)
    ]
    assert wrong == []
