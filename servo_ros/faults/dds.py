"""Fast DDS profiles of the fault tests (``FASTRTPS_DEFAULT_PROFILES_FILE``).

The launcher writes a profile of its own (20 ms heartbeats of reliable writers) unless the
environment names one; these profiles keep that setting and add what a fault test needs:

* :func:`profile_xml`: DDS over one IPv4 interface only (no shared memory), for the loop
  across namespaces or hosts;
* :func:`lease_xml`: a short participant lease, so that a killed process's endpoints are
  removed from the graph after ``lease_s`` instead of Fast DDS's default 20 s.
"""

from __future__ import annotations

from servo_ros.nodes.dds_profile import (
    HEARTBEAT_NS,
    UDP_TRANSPORT_XML,
    WRITER_XML,
    udp_participant_xml,
)

__all__ = ['HEARTBEAT_NS', 'lease_xml', 'profile_xml']

_HEAD = """\
<?xml version="1.0" encoding="UTF-8" ?>
<!-- servo_ros fault tests: {what} -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
"""
_WRITER = WRITER_XML


def _duration(tag: str, seconds: float) -> str:
    sec = int(seconds)
    ns = round((seconds - sec) * 1e9)
    return f'<{tag}><sec>{sec}</sec><nanosec>{ns}</nanosec></{tag}>'


def profile_xml(address: str) -> str:
    """UDPv4 on ``address`` only, no shared memory, 20 ms heartbeats.

    The same profile serves two real machines (see ``MULTIHOST.md``): give each its own
    address, and ``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET`` plus ``ROS_STATIC_PEERS`` in the
    environment.
    """
    return (
        _HEAD.format(what=f'DDS over {address} only, no shared memory')
        + f"""\
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>servo_ros_link</transport_id>
      <type>UDPv4</type>
      <maxInitialPeersRange>32</maxInitialPeersRange>
      <interfaceWhiteList>
        <address>{address}</address>
      </interfaceWhiteList>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="servo_ros_participant" is_default_profile="true">
    <rtps>
      <useBuiltinTransports>false</useBuiltinTransports>
      <userTransports>
        <transport_id>servo_ros_link</transport_id>
      </userTransports>
    </rtps>
  </participant>
"""
        + _WRITER
    )


def lease_xml(lease_s: float = 1.0) -> str:
    """The launcher's transports (UDPv4 only), 20 ms heartbeats, participant lease ``lease_s``.

    A participant announces itself every ``lease_s / 4``; one silent for ``lease_s`` (a
    SIGKILLed process) is dropped with its endpoints.
    """
    return (
        _HEAD.format(what=f'participant lease {lease_s:g} s')
        + UDP_TRANSPORT_XML
        + udp_participant_xml(
            '      <builtin>\n'
            '        <discovery_config>\n'
            f'          {_duration("leaseDuration", lease_s)}\n'
            f'          {_duration("leaseAnnouncement", lease_s / 4)}\n'
            '        </discovery_config>\n'
            '      </builtin>\n'
        )
        + _WRITER
    )
