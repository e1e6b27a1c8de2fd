"""The Fast DDS profile the launcher gives the loop's processes, and its parts.

The launcher writes :data:`FASTDDS_XML` to ``<run dir>/fastdds.xml`` and points
``FASTRTPS_DEFAULT_PROFILES_FILE`` at it, unless the environment names a profile of its own;
the fault tests' profiles (:mod:`servo_ros.faults.dds`) are built from the same parts.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

__all__ = [
    'FASTDDS_XML',
    'HEARTBEAT_NS',
    'LEASE_S',
    'PROFILE_VARS',
    'UDP_TRANSPORT_XML',
    'WRITER_XML',
    'fastdds_xml',
    'lease_builtin_xml',
    'profile_env',
    'udp_participant_xml',
]

PROFILE_VARS = ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE')
"""The environment variables by which Fast DDS finds a profile file."""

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


def lease_builtin_xml(lease_s: float = LEASE_S) -> str:
    """The ``<builtin>`` element of a participant lease ``lease_s`` [s], announced every
    ``lease_s / 4``."""
    return (
        '      <builtin>\n'
        '        <discovery_config>\n'
        f'          {_duration("leaseDuration", lease_s)}\n'
        f'          {_duration("leaseAnnouncement", lease_s / 4)}\n'
        '        </discovery_config>\n'
        '      </builtin>\n'
    )


UDP_TRANSPORT_XML = """\
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>servo_ros_udp</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>
"""
"""Fast DDS transport ``servo_ros_udp``: UDPv4 on every interface (used with
:func:`udp_participant_xml`)."""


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


def fastdds_xml(lease_s: float = LEASE_S, *, what: str = 'Fast DDS defaults for the loop') -> str:
    """The launcher's profile (UDPv4 only, 20 ms heartbeats) with a participant lease
    ``lease_s`` [s]; ``what`` goes into the comment at the top."""
    return (
        f"""\
<?xml version="1.0" encoding="UTF-8" ?>
<!-- servo_ros: {what} -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
"""
        + UDP_TRANSPORT_XML
        + udp_participant_xml(lease_builtin_xml(lease_s))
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

**Not under** ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` (the launcher's default): there
rmw_fastrtps replaces the profile's transports with its own (UDPv4 on loopback plus shared
memory), so the nodes do use shared memory -- seen here as ``/dev/shm/fastrtps_port*`` open
in every node process with ``LOCALHOST``, none with ``SUBNET``.  The heartbeat and the lease
apply in both cases.
"""


def profile_env(env: Mapping[str, str], path: Path | str) -> dict[str, str]:
    """The variables that point Fast DDS at the profile file ``path``.

    Empty when ``env`` names a profile of its own (:data:`PROFILE_VARS`): the user's wins.
    Used by ``servo-ros run`` (the launcher) and by ``servo_loop.launch.py`` alike.
    """
    if any(env.get(v) for v in PROFILE_VARS):
        return {}
    return {PROFILE_VARS[0]: str(path)}
