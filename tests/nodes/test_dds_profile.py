"""The launcher's Fast DDS profile: well-formed, UDPv4 only, the 20 ms heartbeat, a 2 s lease."""

from __future__ import annotations

import xml.etree.ElementTree as ET

from servo_ros.nodes.dds_profile import FASTDDS_XML, HEARTBEAT_NS, LEASE_S, udp_participant_xml

NS = {'p': 'http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles'}


def test_profile_is_udp_only_with_the_short_heartbeat() -> None:
    root = ET.fromstring(FASTDDS_XML)
    kinds = [
        t.findtext('p:type', namespaces=NS) for t in root.findall('.//p:transport_descriptor', NS)
    ]
    assert kinds == ['UDPv4']  # no shared memory: a dead peer's SHM port blocks publish()
    part = root.find('p:participant', NS)
    assert part is not None and part.get('is_default_profile') == 'true'
    assert part.findtext('.//p:useBuiltinTransports', namespaces=NS) == 'false'
    used = [t.text for t in part.findall('.//p:userTransports/p:transport_id', NS)]
    assert used == ['servo_ros_udp']
    assert root.findtext('.//p:heartbeatPeriod/p:nanosec', namespaces=NS) == str(HEARTBEAT_NS)
    assert HEARTBEAT_NS == 20_000_000  # 20 ms, far below Fast DDS's default of 3 s


def test_participant_takes_a_builtin_section() -> None:
    xml = udp_participant_xml('      <builtin><discovery_config/></builtin>\n')
    part = ET.fromstring(xml.replace('<participant', '<participant xmlns="x"', 1))
    assert part.find('.//{x}builtin/{x}discovery_config') is not None


def test_profile_has_the_short_participant_lease() -> None:
    root = ET.fromstring(FASTDDS_XML)
    disc = root.find('p:participant/p:rtps/p:builtin/p:discovery_config', NS)
    assert disc is not None

    def seconds(tag: str) -> float:
        el = disc.find(f'p:{tag}', NS)
        assert el is not None, tag
        return int(el.findtext('p:sec', namespaces=NS) or '') + 1e-9 * int(
            el.findtext('p:nanosec', namespaces=NS) or ''
        )

    # a dead participant's ports are free for a restart long before Fast DDS's 20 s
    assert seconds('leaseDuration') == LEASE_S == 2.0
    assert seconds('leaseAnnouncement') == LEASE_S / 4
