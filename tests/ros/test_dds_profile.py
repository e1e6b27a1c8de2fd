"""The launcher's Fast DDS profile: well-formed, UDPv4 only, the 20 ms heartbeat, a 2 s lease,
and no shared memory in the nodes of a LOCALHOST run."""

from __future__ import annotations

import contextlib
import os
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from servo_ros.ros.dds_profile import (
    FASTDDS_XML,
    HEARTBEAT_NS,
    LEASE_S,
    LOCALHOST_XML,
    MAX_PEERS,
    PROFILE_VARS,
    RANGE_VAR,
    profile_env,
    profile_xml_for,
    udp_participant_xml,
)
from servo_ros.ros.launcher import LoopRun
from servo_ros.ros.run_options import RunOptions
from tests.faults.helpers import steps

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


def test_localhost_profile_finds_the_peers_on_this_host_only() -> None:
    root = ET.fromstring(LOCALHOST_XML)
    builtin = root.find('p:participant/p:rtps/p:builtin', NS)
    assert builtin is not None
    # as rmw_fastrtps does for LOCALHOST: no multicast, the participants at 127.0.0.1
    meta = builtin.findall('p:metatrafficUnicastLocatorList/p:locator/p:udpv4', NS)
    assert len(meta) == 1 and meta[0].findtext('p:address', namespaces=NS) is None
    peers = builtin.findall('p:initialPeersList/p:locator/p:udpv4', NS)
    assert [u.findtext('p:address', namespaces=NS) for u in peers] == ['127.0.0.1']
    assert builtin.find('p:metatrafficMulticastLocatorList', NS) is None
    assert root.findtext('.//p:maxInitialPeersRange', namespaces=NS) == str(MAX_PEERS) == '32'
    # and the rest is the launcher's profile: UDP only, the heartbeat, the lease
    kinds = [
        t.findtext('p:type', namespaces=NS) for t in root.findall('.//p:transport_descriptor', NS)
    ]
    assert kinds == ['UDPv4']
    assert root.findtext('.//p:heartbeatPeriod/p:nanosec', namespaces=NS) == str(HEARTBEAT_NS)
    assert ET.fromstring(FASTDDS_XML).find('.//p:initialPeersList', NS) is None


def test_profile_env_keeps_rmw_from_adding_shared_memory() -> None:
    f = 'run/fastdds.xml'
    lo = {RANGE_VAR: 'LOCALHOST'}
    assert profile_env(lo, f) == {PROFILE_VARS[0]: f, RANGE_VAR: 'SYSTEM_DEFAULT'}
    assert profile_xml_for(lo) == LOCALHOST_XML
    for other in ({RANGE_VAR: 'SUBNET'}, {}):  # unset is SUBNET: as ROS has it
        assert profile_env(other, f) == {PROFILE_VARS[0]: f}
        assert profile_xml_for(other) == FASTDDS_XML
    for var in PROFILE_VARS:  # the user's profile wins, and the range stays theirs
        assert profile_env({**lo, var: 'mine.xml'}, f) == {}


def _shm_files(pid: int) -> list[str]:
    out = []
    for fd in Path(f'/proc/{pid}/fd').iterdir():
        with contextlib.suppress(OSError):
            target = os.readlink(fd)
            if target.startswith('/dev/shm/fastrtps'):
                out.append(target)
    return out


@pytest.mark.ros
def test_the_nodes_use_no_shared_memory_under_localhost(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # a SIGKILLed peer's shared-memory port blocks publish() (FASTDDS_XML): the nodes of a
    # LOCALHOST run must talk UDP only, while a process on rmw's LOCALHOST defaults (this
    # one: the launcher's own node) still finds them
    monkeypatch.setenv(RANGE_VAR, 'LOCALHOST')
    for var in PROFILE_VARS:
        monkeypatch.delenv(var, raising=False)
    opts = RunOptions(scenario='large_step', duration=60.0, run_dir=tmp_path / 'run')
    with LoopRun(opts) as lr:
        lr.wait_ready()
        t_end = time.monotonic() + 60
        while steps(lr) < 200 and time.monotonic() < t_end:
            lr.spin(0.01)
        assert steps(lr) >= 200  # the loop runs: every node found its peers
        shm = {n: _shm_files(p.pid) for n, p in lr.procs.items()}
        assert shm and all(v == [] for v in shm.values()), shm
        assert _shm_files(os.getpid())  # the control: rmw's LOCALHOST transports here
