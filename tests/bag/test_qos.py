"""QoS profiles in the rosbag2 Jazzy formats (metadata v9 list, MCAP channel string)."""

from __future__ import annotations

import pytest
import yaml
from rclpy.duration import Infinite
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    LivelinessPolicy,
    QoSProfile,
    ReliabilityPolicy,
)
from rosbags.rosbag2.metadata import parse_qos

from servo_ros.bag import DURATION_INFINITE_NS, QosProfile
from servo_ros.bag.qos import qos_list_from_yaml, qos_list_to_channel_string, qos_list_to_yaml
from servo_ros.errors import BagFormatError, ConfigError
from tests.bag.conftest import QOS_CLOCK, QOS_DISCOVERED

# Key order and spelling of rosbag2_storage qos.cpp (convert<rclcpp::QoS>::encode, v9),
# dumped by yaml-cpp in block style as serialize_rclcpp_qos_vector does.
EXPECTED_CHANNEL_STRING = """\
- history: unknown
  depth: 0
  reliability: reliable
  durability: volatile
  deadline:
    sec: 9223372036
    nsec: 854775807
  lifespan:
    sec: 9223372036
    nsec: 854775807
  liveliness: automatic
  liveliness_lease_duration:
    sec: 9223372036
    nsec: 854775807
  avoid_ros_namespace_conventions: false
- history: keep_last
  depth: 1
  reliability: best_effort
  durability: transient_local
  deadline:
    sec: 0
    nsec: 0
  lifespan:
    sec: 0
    nsec: 0
  liveliness: system_default
  liveliness_lease_duration:
    sec: 0
    nsec: 0
  avoid_ros_namespace_conventions: false"""

# offered_qos_profiles of a Humble (metadata v5) bag, quoted in ros2/rosbag2 issue #1237.
HUMBLE_STRING = (
    '- history: 3\n  depth: 0\n  reliability: 1\n  durability: 1\n  deadline:\n'
    '    sec: 9223372036\n    nsec: 854775807\n  lifespan:\n    sec: 9223372036\n'
    '    nsec: 854775807\n  liveliness: 1\n  liveliness_lease_duration:\n'
    '    sec: 9223372036\n    nsec: 854775807\n  avoid_ros_namespace_conventions: false'
)


def test_channel_string_is_the_yaml_cpp_dump() -> None:
    assert qos_list_to_channel_string([QOS_DISCOVERED, QOS_CLOCK]) == EXPECTED_CHANNEL_STRING
    assert qos_list_to_channel_string([]) == '[]'


def test_metadata_list_round_trip() -> None:
    profiles = (QOS_DISCOVERED, QOS_CLOCK, QosProfile())
    as_list = qos_list_to_yaml(profiles)
    assert as_list[1] == {
        'history': 'keep_last',
        'depth': 1,
        'reliability': 'best_effort',
        'durability': 'transient_local',
        'deadline': {'sec': 0, 'nsec': 0},
        'lifespan': {'sec': 0, 'nsec': 0},
        'liveliness': 'system_default',
        'liveliness_lease_duration': {'sec': 0, 'nsec': 0},
        'avoid_ros_namespace_conventions': False,
    }
    assert qos_list_from_yaml(as_list) == profiles
    assert qos_list_from_yaml(qos_list_to_channel_string(profiles)) == profiles
    assert qos_list_from_yaml(yaml.safe_load(yaml.safe_dump(as_list))) == profiles
    assert qos_list_from_yaml('[]') == () and qos_list_from_yaml(None) == ()


def test_rosbags_parses_both_forms_the_same() -> None:
    for form in (EXPECTED_CHANNEL_STRING, qos_list_to_yaml([QOS_DISCOVERED, QOS_CLOCK])):
        got = parse_qos(form)  # type: ignore[arg-type]
        assert [q.history.name for q in got] == ['UNKNOWN', 'KEEP_LAST']
        assert [q.durability.name for q in got] == ['VOLATILE', 'TRANSIENT_LOCAL']
        assert got[0].deadline.sec == 9223372036 and got[0].deadline.nsec == 854775807


def test_pre_jazzy_integer_enums_are_read() -> None:
    (q,) = qos_list_from_yaml(HUMBLE_STRING)
    assert (q.history, q.depth, q.reliability, q.durability, q.liveliness) == (
        'unknown',
        0,
        'reliable',
        'transient_local',
        'automatic',
    )
    assert q.deadline_ns == DURATION_INFINITE_NS


def test_foxy_infinities_map_to_rmw_duration_infinite() -> None:
    # rosbag2_storage qos.cpp: Fast DDS {0x7FFFFFFF, 0xFFFFFFFF}, Connext {0x7FFFFFFF, 0x7FFFFFFF}
    item = QOS_CLOCK.to_dict()
    item['deadline'] = {'sec': 0x7FFFFFFF, 'nsec': 0xFFFFFFFF}
    item['lifespan'] = {'sec': 0x7FFFFFFF, 'nsec': 0x7FFFFFFF}
    q = QosProfile.from_dict(item)
    assert q.deadline_ns == q.lifespan_ns == DURATION_INFINITE_NS


def test_from_rclpy_profile() -> None:
    p = QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=5,
        reliability=ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL,
        liveliness=LivelinessPolicy.AUTOMATIC,
    )
    p.deadline = Infinite
    q = QosProfile.from_rclpy(p)
    assert q == QosProfile(
        history='keep_last',
        depth=5,
        reliability='best_effort',
        durability='transient_local',
        deadline_ns=DURATION_INFINITE_NS,
        liveliness='automatic',
    )


@pytest.mark.parametrize(
    'kwargs',
    [{'history': 'keep_some'}, {'depth': -1}, {'deadline_ns': 2**63}, {'lifespan_ns': 1.5},
     {'avoid_ros_namespace_conventions': 1}],
)  # fmt: skip
def test_invalid_profiles(kwargs: dict[str, object]) -> None:
    with pytest.raises(ConfigError):
        QosProfile(**kwargs)  # type: ignore[arg-type]


def test_invalid_yaml_is_a_format_error() -> None:
    with pytest.raises(BagFormatError):
        qos_list_from_yaml('- history: [unclosed')
    with pytest.raises(BagFormatError):
        qos_list_from_yaml('just a string')
    with pytest.raises(BagFormatError, match='invalid QoS profile'):
        qos_list_from_yaml([{'history': 'keep_last'}])
