"""The Fast DDS profiles of the fault tests: well-formed XML with the intended settings."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import pytest

from tools.faults.dds import HEARTBEAT_NS, lease_xml, profile_xml

pytestmark = [pytest.mark.faults, pytest.mark.fast_faults]
NS = {'p': 'http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles'}


def test_link_profile_pins_dds_to_one_address() -> None:
    root = ET.fromstring(profile_xml('10.213.7.1'))
    wl = root.findall('.//p:interfaceWhiteList/p:address', NS)
    assert [a.text for a in wl] == ['10.213.7.1']
    part = root.find('p:participant', NS)
    assert part is not None and part.get('is_default_profile') == 'true'
    assert part.findtext('.//p:useBuiltinTransports', namespaces=NS) == 'false'  # no SHM
    assert part.findtext('.//p:userTransports/p:transport_id', namespaces=NS) == 'servo_ros_link'
    assert root.findtext('.//p:heartbeatPeriod/p:nanosec', namespaces=NS) == str(HEARTBEAT_NS)


def test_lease_profile() -> None:
    root = ET.fromstring(lease_xml(1.5))
    lease = root.find('.//p:leaseDuration', NS)
    ann = root.find('.//p:leaseAnnouncement', NS)
    assert lease is not None and ann is not None
    assert (
        lease.findtext('p:sec', namespaces=NS),
        lease.findtext('p:nanosec', namespaces=NS),
    ) == (
        '1',
        '500000000',
    )
    assert ann.findtext('p:nanosec', namespaces=NS) == '375000000'  # a quarter of the lease
    assert root.findtext('.//p:heartbeatPeriod/p:nanosec', namespaces=NS) == str(HEARTBEAT_NS)
