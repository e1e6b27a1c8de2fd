"""The launcher's Fast DDS profile: well-formed, UDPv4 only, the 20 ms heartbeat."""

from __future__ import annotations

import xml.etree.ElementTree as ET

from servo_ros.nodes.dds_profile import FASTDDS_XML, HEARTBEAT_NS, udp_participant_xml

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
