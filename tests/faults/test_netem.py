"""The user-space netem bridge and the namespace harness, measured with plain UDP.

The kernel of this machine has no ``sch_netem``; the bridge must do what ``tc netem`` would:
add a constant delay per direction, drop a given fraction, and cut the link.
"""

from __future__ import annotations

import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from servo_ros.errors import ConfigError
from tools.faults.netem import Bridge, Netem
from tools.faults.netns import NetnsLink, netns_pids, udp_echo, udp_rtt

pytestmark = [pytest.mark.faults, pytest.mark.netns]

MakeLink = Callable[..., NetnsLink]

_COUNT = """
import socket, sys, time
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
dst, n, wait = (sys.argv[1], int(sys.argv[4])), int(sys.argv[2]), float(sys.argv[3])
got = set()
def take(timeout):
    s.settimeout(timeout)
    try:
        d = s.recvfrom(65536)[0]
        got.add(int.from_bytes(d[:4], 'big'))
    except OSError:
        pass
for i in range(n):
    s.sendto(i.to_bytes(4, 'big') + b'x' * 96, dst)
    take(0.001)
end = time.monotonic() + wait
while len(got) < n and time.monotonic() < end:
    take(max(0.001, end - time.monotonic()))
print(len(got))
"""


def _echoed(link: NetnsLink, n: int, wait: float = 2.0) -> int:
    """Datagrams of ``n`` (numbered, one per ms) sent from A that came back from B's echo.

    Each counts once, however late, until all are back or ``wait`` [s] after the last was
    sent: a datagram is dropped or delivered, and a loaded machine only delays it (a 20 ms
    wait per datagram counted 7 of 20 as lost after the cut was lifted, at load average 7).
    """
    with udp_echo(link) as port:  # bound before the first datagram is sent
        p = subprocess.run(
            [
                *link.nsenter('a'),
                sys.executable,
                '-c',
                _COUNT,
                link.address('b'),
                str(n),
                str(wait),
                str(port),
            ],
            capture_output=True,
            text=True,
            timeout=120,
            check=True,
        )
    return int(p.stdout)


@pytest.mark.fast_faults
def test_bridge_delays_drops_and_cuts(netns_link: MakeLink, tmp_path: Path) -> None:
    link = netns_link(relay=True)
    with Netem(link.nsenter('r'), link.dev('ra'), link.dev('rb'), tmp_path) as ne:
        rtt0 = udp_rtt(link, 100)
        ne.set(delay_ms=2.0)
        rtt2 = udp_rtt(link, 100)
        late = ne.set()['late_p99_ms'] * 1e-3
        # 2 ms each way, plus the bridge's own lateness (measured) and the echo processes'
        # wake-up on a busy machine (< 0.5 ms)
        assert 4e-3 <= rtt2 - rtt0 < 4e-3 + 2 * late + 0.5e-3
        ne.set(delay_ms=0.0, loss=0.5)
        n = 400
        got = _echoed(link, n)
        # a round trip survives two independent 50 % draws: p = 0.25; 400 trials have a
        # standard deviation of sqrt(400 * 0.25 * 0.75) = 8.7, so 100 +- 5 sigma
        assert 100 - 44 <= got <= 100 + 44
        ne.set(loss=0.0, cut=True)
        assert _echoed(link, 20) == 0
        stats = ne.set(cut=False)
        assert sum(stats['cut_dropped']) >= 20 and sum(stats['dropped']) > 0
        assert _echoed(link, 20) == 20  # restored
    assert netns_pids(link.path('r')) == []  # the bridge process is gone


def test_bridge_rejects_bad_settings() -> None:
    br = Bridge.__new__(Bridge)  # configure() only: no interfaces needed
    br.delay_s, br.loss, br.cut = 0.0, 0.0, False
    for bad in ({'delay_ms': -1.0}, {'delay_ms': float('nan')}, {'loss': 1.5}):
        with pytest.raises(ConfigError, match=r'is out of range|must be a finite number'):
            br.configure(bad)
    br.configure({'delay_ms': 3.0, 'loss': 0.25, 'cut': True})
    assert (br.delay_s, br.loss, br.cut) == (3e-3, 0.25, True)


@pytest.mark.fast_faults
def test_namespaces_are_removed_with_their_processes(netns_link: MakeLink) -> None:
    link = netns_link()
    p = subprocess.Popen([*link.nsenter('a'), 'sleep', '60'])
    try:
        t_end = time.monotonic() + 5.0
        while p.pid not in netns_pids(link.path('a')):  # nsenter enters, then execs sleep
            assert time.monotonic() < t_end
            time.sleep(0.02)
        link.destroy()  # kills what is left inside, then deletes the namespaces
        assert p.wait(5) != 0
        assert not link.path('a').exists() and not link.path('b').exists()
    finally:
        if p.poll() is None:
            p.kill()
