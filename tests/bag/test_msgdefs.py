"""Message definitions (rosbag2 full-text format) and RIHS01 type hashes."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from servo_ros.bag.msgdefs import (
    DELIMITER,
    MessageDefinition,
    compute_type_hash,
    message_definition,
    normalize_type_name,
    type_hash,
)
from servo_ros.errors import ConfigError

SHARE = Path(sys.prefix) / 'share'


def msg_text(pkg: str, name: str) -> str:
    return (SHARE / pkg / 'msg' / f'{name}.msg').read_text()


def test_clock_full_text_is_rosbag2s_concatenation() -> None:
    # LocalMessageDefinitionSource::get_full_text: root text, then per dependency
    # '\n' + 80 '=' + '\nMSG: <name as written>\n' + its text.
    expected = (
        msg_text('rosgraph_msgs', 'Clock')
        + '\n'
        + DELIMITER
        + 'MSG: builtin_interfaces/Time\n'
        + msg_text('builtin_interfaces', 'Time')
    )
    d = message_definition('rosgraph_msgs/msg/Clock')
    assert (d.type_name, d.encoding, d.text) == ('rosgraph_msgs/msg/Clock', 'ros2msg', expected)
    assert len(DELIMITER) == 81


def test_dependencies_sorted_depth_first_each_once() -> None:
    d = message_definition('diagnostic_msgs/DiagnosticArray')
    headers = [line for line in d.text.splitlines() if line.startswith('MSG: ')]
    # DiagnosticArray -> {diagnostic_msgs/DiagnosticStatus, std_msgs/Header} (std::set order);
    # DiagnosticStatus -> KeyValue; Header -> builtin_interfaces/Time.
    assert headers == [
        'MSG: diagnostic_msgs/DiagnosticStatus',
        'MSG: diagnostic_msgs/KeyValue',
        'MSG: std_msgs/Header',
        'MSG: builtin_interfaces/Time',
    ]
    js = message_definition('sensor_msgs/msg/JointState')
    assert js.text.count('MSG: builtin_interfaces/Time') == 1
    assert js.text.startswith(msg_text('sensor_msgs', 'JointState'))


@pytest.mark.parametrize(
    'type_name',
    [
        'sensor_msgs/msg/JointState',
        'diagnostic_msgs/msg/DiagnosticArray',
        'rosgraph_msgs/msg/Clock',
        'std_msgs/msg/Float64MultiArray',
        'geometry_msgs/msg/TwistStamped',
        'builtin_interfaces/msg/Time',
    ],
)
def test_type_hash_is_rep2011_rihs01(type_name: str) -> None:
    pkg, _, name = type_name.split('/')
    doc = json.loads((SHARE / pkg / 'msg' / f'{name}.json').read_text())
    printed = next(h['hash_string'] for h in doc['type_hashes'] if h['type_name'] == type_name)
    assert compute_type_hash(doc['type_description_msg']) == printed  # computed == installed
    assert type_hash(type_name) == printed
    assert message_definition(type_name).type_hash == printed


@pytest.mark.parametrize(
    ('given', 'expected'),
    [('std_msgs/Header', 'std_msgs/msg/Header'), ('std_msgs/msg/Header', 'std_msgs/msg/Header')],
)
def test_normalize_type_name(given: str, expected: str) -> None:
    assert normalize_type_name(given) == expected


@pytest.mark.parametrize('bad', ['Header', 'std_msgs/srv/Thing', 'a/b/c/d', '', 'std msgs/X'])
def test_bad_type_names(bad: str) -> None:
    with pytest.raises(ConfigError):
        normalize_type_name(bad)


def test_missing_type() -> None:
    with pytest.raises(ConfigError, match='no definition found'):
        message_definition('no_such_pkg/msg/Nothing')
    assert type_hash('no_such_pkg/msg/Nothing') == ''


def test_idl_fallback_when_a_msg_dependency_is_missing(tmp_path: Path) -> None:
    msg_dir = tmp_path / 'share' / 'fake_msgs' / 'msg'
    msg_dir.mkdir(parents=True)
    (msg_dir / 'Foo.msg').write_text('Bar bar\nfloat64 x\n')  # Bar.msg is not installed
    (msg_dir / 'Foo.idl').write_text('#include "fake_msgs/msg/Bar.idl"\nmodule fake_msgs {};\n')
    (msg_dir / 'Bar.idl').write_text('module fake_msgs { module msg { struct Bar {}; }; };\n')
    d = message_definition('fake_msgs/Foo', search_paths=[tmp_path])
    assert d.encoding == 'ros2idl'
    assert d.text == (
        DELIMITER + 'IDL: fake_msgs/msg/Foo\n' + (msg_dir / 'Foo.idl').read_text()
        + '\n' + DELIMITER + 'IDL: fake_msgs/msg/Bar\n' + (msg_dir / 'Bar.idl').read_text()
    )  # fmt: skip
    assert d.type_hash == ''


def test_definition_validation() -> None:
    with pytest.raises(ConfigError):
        MessageDefinition('std_msgs/msg/Header', 'json', '')
    with pytest.raises(ConfigError):
        MessageDefinition('std_msgs/msg/Header', 'ros2msg', '', 'RIHS02_00')
    assert MessageDefinition.empty('my_msgs/Thing') == MessageDefinition(
        'my_msgs/msg/Thing', '', ''
    )
