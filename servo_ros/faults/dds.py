"""Fast DDS profiles of the fault tests (``FASTRTPS_DEFAULT_PROFILES_FILE``).

The launcher writes a profile of its own (20 ms heartbeats of reliable writers) unless the
environment names one; these profiles keep that setting and add what a fault test needs:

* :func:`profile_xml`: DDS over one IPv4 interface only (no shared memory), for the loop
  across namespaces or hosts;
* :func:`lease_xml`: a short participant lease, so that a killed process's endpoints are
  removed from the graph after ``lease_s`` instead of Fast DDS's default 20 s.
"""

from __future__ import annotations

__all__ = ['HEARTBEAT_NS', 'lease_xml', 'profile_xml']

HEARTBEAT_NS = 20_000_000
"""Reliable writers' heartbeat period [ns], as the launcher's own profile sets it."""

_HEAD = """\
<?xml version="1.0" encoding="UTF-8" ?>
<!-- servo_ros fault tests: {what} -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
"""
_WRITER = f"""\
  <publisher profile_name="servo_ros_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod>
        <sec>0</sec>
        <nanosec>{HEARTBEAT_NS}</nanosec>
      </heartbeatPeriod>
    </times>
  </publisher>
</profiles>
"""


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
        + f"""\
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>servo_ros_udp</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="servo_ros_participant" is_default_profile="true">
    <rtps>
      <useBuiltinTransports>false</useBuiltinTransports>
      <userTransports>
        <transport_id>servo_ros_udp</transport_id>
      </userTransports>
      <builtin>
        <discovery_config>
          {_duration('leaseDuration', lease_s)}
          {_duration('leaseAnnouncement', lease_s / 4)}
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
"""
        + _WRITER
    )
