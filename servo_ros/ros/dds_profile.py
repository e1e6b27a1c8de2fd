"""The Fast DDS profile the launcher gives the loop's processes, and its parts.

The launcher writes :func:`profile_xml_for` the nodes' environment to ``<run dir>/fastdds.xml``
and sets :func:`profile_env` (``FASTRTPS_DEFAULT_PROFILES_FILE``; with localhost discovery
also ``ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT``), unless the environment names a
profile of its own; the fault tests' profiles (:mod:`tools.faults.dds`) are built from
the same parts.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

__all__ = [
    'FASTDDS_XML',
    'HEARTBEAT_NS',
    'LEASE_S',
    'LOCALHOST_DISCOVERY_XML',
    'LOCALHOST_XML',
    'MAX_PEERS',
    'PROFILE_VARS',
    'RANGE_VAR',
    'UDP_TRANSPORT_XML',
    'WRITER_XML',
    'fastdds_xml',
    'lease_builtin_xml',
    'profile_env',
    'profile_xml_for',
    'udp_participant_xml',
]

PROFILE_VARS = ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE')
"""The environment variables by which Fast DDS finds a profile file."""
RANGE_VAR = 'ROS_AUTOMATIC_DISCOVERY_RANGE'
"""ROS 2's discovery range (``LOCALHOST``, ``SUBNET``, ``OFF``, ``SYSTEM_DEFAULT``; unset is
``SUBNET``; the launcher makes it ``LOCALHOST`` unless it is set)."""
MAX_PEERS = 32
"""Participant ids probed at each initial peer (``maxInitialPeersRange``): rmw_fastrtps's own
value for ``LOCALHOST``, the number of ROS processes that can find each other on one host
(Fast DDS's default is 4)."""

HEARTBEAT_NS = 20_000_000
"""Fast DDS heartbeat period of the reliable writers [ns] (default 3 s).  In lockstep a lost
sample is only noticed at the writer's next heartbeat, because nothing else follows it until
it is answered: with the default the loop would stall for up to 3 s."""
LEASE_S = 2.0
"""Participant lease of the loop's processes [s] (Fast DDS default 20 s), announced every
quarter of it.  A process restarted within the lease of the one it replaces takes the dead
participant's ports (the lowest free participant id) while its peers still hold the dead
participant at those ports.  Measured here (a controller SIGKILLed and restarted after 0.7 s,
load 5-13 on 2 CPUs), the restarted controller then got no states or no references for the
whole minute of the test although every endpoint was matched: 11 of 49 runs with the default
20 s lease, 0 of 17 with 2 s.  The announcements come from a middleware thread, so a busy node
is not dropped; a process stopped (SIGSTOP) for longer than the lease is."""


def _duration(tag: str, seconds: float) -> str:
    sec = int(seconds)
    ns = round((seconds - sec) * 1e9)
    return f'<{tag}><sec>{sec}</sec><nanosec>{ns}</nanosec></{tag}>'


LOCALHOST_DISCOVERY_XML = """\
        <metatrafficUnicastLocatorList>
          <locator><udpv4/></locator>
        </metatrafficUnicastLocatorList>
        <initialPeersList>
          <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
        </initialPeersList>
"""
"""Discovery on this host only, as rmw_fastrtps configures it for ``LOCALHOST``: no multicast
(a unicast metatraffic locator of the default port), the participants at 127.0.0.1 as
initial peers (ids 0 to :data:`MAX_PEERS` - 1)."""


def lease_builtin_xml(lease_s: float = LEASE_S, *, localhost: bool = False) -> str:
    """The ``<builtin>`` element of a participant lease ``lease_s`` [s], announced every
    ``lease_s / 4``; with ``localhost``, discovery on this host only
    (:data:`LOCALHOST_DISCOVERY_XML`)."""
    return (
        '      <builtin>\n'
        '        <discovery_config>\n'
        f'          {_duration("leaseDuration", lease_s)}\n'
        f'          {_duration("leaseAnnouncement", lease_s / 4)}\n'
        '        </discovery_config>\n'
        + (LOCALHOST_DISCOVERY_XML if localhost else '')
        + '      </builtin>\n'
    )


UDP_TRANSPORT_XML = f"""\
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>servo_ros_udp</transport_id>
      <type>UDPv4</type>
      <maxInitialPeersRange>{MAX_PEERS}</maxInitialPeersRange>
    </transport_descriptor>
  </transport_descriptors>
"""
"""Fast DDS transport ``servo_ros_udp``: UDPv4 on every interface, :data:`MAX_PEERS` per
initial peer (used with :func:`udp_participant_xml`)."""


def udp_participant_xml(builtin: str = '') -> str:
    """The default participant profile on ``servo_ros_udp`` only (no shared memory).

    ``builtin``: the XML of a ``<builtin>`` element (discovery settings), if any.
    """
    return f"""\
  <participant profile_name="servo_ros_participant" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>servo_ros_udp</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
{builtin}    </rtps>
  </participant>
"""


WRITER_XML = f"""\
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
"""The default writer profile (20 ms heartbeat, :data:`HEARTBEAT_NS`) and the end of the file."""


def fastdds_xml(
    lease_s: float = LEASE_S,
    *,
    what: str = 'Fast DDS defaults for the loop',
    localhost: bool = False,
) -> str:
    """The launcher's profile (UDPv4 only, 20 ms heartbeats) with a participant lease
    ``lease_s`` [s]; ``what`` goes into the comment at the top; ``localhost``: discovery on
    this host only (for ``ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT``)."""
    return (
        f"""\
<?xml version="1.0" encoding="UTF-8" ?>
<!-- servo_ros: {what} -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
"""
        + UDP_TRANSPORT_XML
        + udp_participant_xml(lease_builtin_xml(lease_s, localhost=localhost))
        + WRITER_XML
    )


FASTDDS_XML = fastdds_xml()
"""The launcher's Fast DDS profile: the 20 ms heartbeat (:data:`HEARTBEAT_NS`), UDPv4 only,
the participant lease :data:`LEASE_S`.

Fast DDS's shared-memory transport is off.  A SIGKILLed process leaves its shared-memory
ports behind; once such a port's queue is full, a send to it waits for the port's health
check (``healthy_check_timeout_ms``, 1 s by default) inside ``publish()``, so a live node
blocks after a peer died (measured with shared memory: the controller's ``publish()`` of its
stale report blocked 2.9 s after a plant SIGKILL).  UDP on loopback keeps no such state, and
for the loop's small messages it is as fast here (bare ping-pong 9.2k against 9.8k round
trips/s, lockstep 3.1k against 2.8k steps/s: within the run-to-run spread).
"""
LOCALHOST_XML = fastdds_xml(what='the loop on this host only', localhost=True)
""":data:`FASTDDS_XML` with discovery on this host only, for the nodes of a run with
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` (the launcher's default), which
:func:`profile_env` starts with ``SYSTEM_DEFAULT`` instead.

Under ``LOCALHOST`` rmw_fastrtps replaces a profile's transports with its own (UDPv4 plus
shared memory): with :data:`FASTDDS_XML` and ``LOCALHOST`` every node process had
``/dev/shm/fastrtps_port*`` open, none with ``SUBNET`` or with this profile and
``SYSTEM_DEFAULT``.  ``SYSTEM_DEFAULT`` leaves the transports and the discovery to the
profile, which does what rmw_fastrtps does for ``LOCALHOST`` (:data:`LOCALHOST_DISCOVERY_XML`)
without the shared memory.  Processes of the same graph under ``LOCALHOST`` (the ``ros2`` CLI,
a test's own node) find the nodes as before, over UDP.
"""


def _localhost(env: Mapping[str, str]) -> bool:
    return env.get(RANGE_VAR) == 'LOCALHOST'  # unset is SUBNET


def profile_xml_for(env: Mapping[str, str]) -> str:
    """The profile the loop's processes with environment ``env`` get: :data:`LOCALHOST_XML`
    under localhost discovery (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``),
    :data:`FASTDDS_XML` otherwise."""
    return LOCALHOST_XML if _localhost(env) else FASTDDS_XML


def profile_env(env: Mapping[str, str], path: Path | str) -> dict[str, str]:
    """The variables that point Fast DDS at the profile file ``path`` (written with
    :func:`profile_xml_for` the same ``env``).

    Under localhost discovery also ``ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT``, so that
    rmw_fastrtps leaves the profile's transports alone (:data:`LOCALHOST_XML`).  Empty when
    ``env`` names a profile of its own (:data:`PROFILE_VARS`): the user's wins.
    """
    if any(env.get(v) for v in PROFILE_VARS):
        return {}
    out = {PROFILE_VARS[0]: str(path)}
    if _localhost(env):
        out[RANGE_VAR] = 'SYSTEM_DEFAULT'
    return out
