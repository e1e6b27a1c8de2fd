"""Fast DDS profiles of the fault tests (``FASTRTPS_DEFAULT_PROFILES_FILE``).

The launcher writes a profile of its own (:func:`~servo_ros.ros.dds_profile.fastdds_xml`:
20 ms heartbeats, a 2 s participant lease) unless the environment names one; these profiles
keep the heartbeats and set what a fault test needs:

* :func:`profile_xml`: DDS over one IPv4 interface only (no shared memory), for the loop
  across namespaces or hosts;
* :func:`lease_xml`: the launcher's profile with the participant lease ``lease_s``: a killed
  process's endpoints leave the graph after it.
"""

from __future__ import annotations

from servo_ros.ros.dds_profile import HEARTBEAT_NS, WRITER_XML, fastdds_xml

__all__ = ['HEARTBEAT_NS', 'lease_xml', 'profile_xml']

_HEAD = """\
<?xml version="1.0" encoding="UTF-8" ?>
<!-- servo_ros fault tests: {what} -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
"""
_WRITER = WRITER_XML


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
    return fastdds_xml(lease_s, what=f'fault tests, participant lease {lease_s:g} s')
