"""Two network namespaces joined by a veth pair: the loop "across hosts" on one machine.

Layout (``relay=False``)::

    netns A  [dev_a 10.213.7.1/30] ===== veth ===== [dev_b 10.213.7.2/30]  netns B

With ``relay=True`` a third namespace R sits in the middle and the two veth pairs end there
without addresses; :mod:`tools.faults.netem` bridges them in user space and delays or
drops frames (the kernel of the test machine has no ``sch_netem``)::

    netns A [dev_a .1/30] == veth == [ra] R (netem bridge) [rb] == veth == [dev_b .2/30] netns B

The namespaces hold nothing but these interfaces and ``lo``: there is no route out of them,
so no DDS traffic can leave.  DDS is pinned to the link by a Fast DDS profile per side
(:meth:`NetnsLink.profile_xml`): no shared-memory transport (two namespaces on one machine
would otherwise talk through ``/dev/shm`` and never touch the link), one UDPv4 transport
whitelisted to the side's own address, and the two addresses as static peers
(``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET``, ``ROS_STATIC_PEERS``).

Everything here needs root (``CAP_NET_ADMIN``, ``CAP_SYS_ADMIN``); :func:`unavailable` says
why namespaces cannot be made, for a clean skip.
"""

from __future__ import annotations

import contextlib
import ctypes
import fcntl
import os
import shutil
import signal
import socket
import struct
import subprocess
import time
from collections.abc import Iterator, Mapping
from dataclasses import asdict, dataclass
from pathlib import Path

from servo_ros.errors import ConfigError, TransportError
from servo_ros.ros.spawn import spawn
from tools.faults.dds import profile_xml

__all__ = [
    'NETNS_DIR',
    'PREFIX',
    'NetnsLink',
    'cleanup_stale',
    'enter_netns',
    'netns_pids',
    'profile_xml',
    'tx_checksum_off',
    'udp_rtt',
    'unavailable',
]

NETNS_DIR = Path('/run/netns')
PREFIX = 'sfz'
"""Namespace and interface names start with this, then the creating pid (stale ones of dead
creators are removed by :func:`cleanup_stale`)."""
_CLONE_NEWNET = 0x40000000
_SIOCETHTOOL = 0x8946
_ETHTOOL_STXCSUM = 0x17


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    p = subprocess.run(['ip', *args], capture_output=True, text=True, check=False)
    if check and p.returncode != 0:
        err = (p.stderr.strip() or p.stdout.strip()).splitlines()
        msg = f'ip {" ".join(args)}: {err[0] if err else f"exit status {p.returncode}"}'
        raise TransportError(msg)
    return p


def unavailable() -> str:
    """``''`` if this process can create network namespaces, else the reason it cannot."""
    if shutil.which('ip') is None:
        return 'iproute2 (ip) is not installed'
    if os.geteuid() != 0:
        return 'network namespaces need root'
    probe = f'{PREFIX}{os.getpid()}probe'
    p = _ip('netns', 'add', probe, check=False)
    if p.returncode != 0:
        return f'ip netns add failed: {(p.stderr.strip() or "?").splitlines()[0]}'
    _ip('netns', 'del', probe, check=False)
    return ''


def _libc() -> ctypes.CDLL:
    return ctypes.CDLL('libc.so.6', use_errno=True)


@contextlib.contextmanager
def enter_netns(path: Path) -> Iterator[None]:
    """Move the calling *thread* into the network namespace ``path`` for the block.

    A child forked inside the block (``subprocess.Popen``) starts in that namespace; the
    thread returns to its own namespace afterwards.  Open no sockets in the block.
    """
    libc = _libc()
    own = os.open('/proc/thread-self/ns/net', os.O_RDONLY)
    target = os.open(path, os.O_RDONLY)
    try:
        if libc.setns(target, _CLONE_NEWNET) != 0:
            err = ctypes.get_errno()
            msg = f'setns({path}): {os.strerror(err)}'
            raise TransportError(msg)
        try:
            yield
        finally:
            if libc.setns(own, _CLONE_NEWNET) != 0:  # pragma: no cover - would be fatal
                err = ctypes.get_errno()
                msg = f'setns back to the own namespace: {os.strerror(err)}'
                raise TransportError(msg)
    finally:
        os.close(target)
        os.close(own)


def tx_checksum_off(path: Path, ifname: str) -> None:
    """Turn off transmit checksum offload of ``ifname`` in namespace ``path`` (ethtool -K tx off).

    A veth leaves the UDP checksum to the peer (``CHECKSUM_PARTIAL``); a frame that the
    user-space bridge copies to the other veth arrives with the checksum unfinished and the
    receiver drops it (``InCsumErrors``).  Fragmented datagrams are not affected (fragmenting
    computes the checksum), which is why only small DDS packets would vanish.
    """
    value = ctypes.create_string_buffer(struct.pack('II', _ETHTOOL_STXCSUM, 0))
    ifr = struct.pack('16sP', ifname.encode(), ctypes.addressof(value))
    with enter_netns(path), socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            fcntl.ioctl(s.fileno(), _SIOCETHTOOL, ifr)
        except OSError as exc:
            msg = f'cannot turn off tx checksumming of {ifname}: {exc.strerror or exc}'
            raise TransportError(msg) from None


def netns_pids(path: Path) -> list[int]:
    """Pids of the processes whose network namespace is ``path``."""
    try:
        ino = path.stat().st_ino
    except OSError:
        return []
    out = []
    for d in Path('/proc').iterdir():
        if not d.name.isdigit():
            continue
        with contextlib.suppress(OSError):
            if (d / 'ns' / 'net').stat().st_ino == ino:
                out.append(int(d.name))
    return out


def _kill_all(path: Path) -> None:
    for _ in range(50):
        pids = netns_pids(path)
        if not pids:
            return
        for pid in pids:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        time.sleep(0.02)


def cleanup_stale() -> list[str]:
    """Delete namespaces of this harness whose creating process is gone; their names."""
    p = _ip('netns', 'list', check=False)
    gone = []
    for line in p.stdout.splitlines():
        name = line.split()[0] if line.split() else ''
        if not name.startswith(PREFIX):
            continue
        digits = ''.join(ch for ch in name[len(PREFIX) :] if ch.isdigit())
        if digits and not Path(f'/proc/{digits}').exists():
            _kill_all(NETNS_DIR / name)
            _ip('netns', 'del', name, check=False)
            gone.append(name)
    return gone


@dataclass(frozen=True)
class NetnsLink:
    """Names and addresses of a namespace pair (create with :meth:`create`).

    Attributes
    ----------
    tag : str
        Unique part of every name (``sfz<pid><n>``); at most 10 characters.
    relay : bool
        Put namespace R with the user-space bridge between A and B.
    subnet : str
        First address of the private /30 (``.1`` is A, ``.2`` is B).
    """

    tag: str
    relay: bool = False
    subnet: str = '10.213.7.0'

    def __post_init__(self) -> None:
        if not self.tag.startswith(PREFIX) or len(self.tag) > 10 or not self.tag.isalnum():
            msg = f'parameter tag = {self.tag!r}: must start with {PREFIX!r}, alphanumeric, <= 10'
            raise ConfigError(msg)
        parts = self.subnet.split('.')
        if len(parts) != 4 or parts[0] != '10' or int(parts[3]) % 4 != 0:
            msg = f'parameter subnet = {self.subnet!r}: must be a 10.x.y.z /30 network address'
            raise ConfigError(msg)

    @classmethod
    def new(cls, *, relay: bool = False, n: int = 0) -> NetnsLink:
        """A link named after this process (``n`` distinguishes several per process)."""
        return cls(f'{PREFIX}{os.getpid() % 10**6}{n % 10}', relay=relay)

    # -- names ------------------------------------------------------------------------------
    def ns(self, side: str) -> str:
        """Namespace name of side ``'a'``, ``'b'`` or ``'r'``."""
        return f'{self.tag}{side}'

    def path(self, side: str) -> Path:
        """``/run/netns/<name>`` of a side."""
        return NETNS_DIR / self.ns(side)

    def dev(self, side: str) -> str:
        """Interface name: ``a``/``b`` (the addressed ends), ``ra``/``rb`` (relay ends)."""
        return f'{self.tag}{side}0' if side in ('a', 'b') else f'{self.tag}{side}'

    def address(self, side: str) -> str:
        """IPv4 address of side ``'a'`` (.1) or ``'b'`` (.2)."""
        base = self.subnet.rsplit('.', 1)
        return f'{base[0]}.{int(base[1]) + (1 if side == "a" else 2)}'

    def nsenter(self, side: str) -> list[str]:
        """Command prefix that runs a program in a side's namespace."""
        return ['nsenter', f'--net={self.path(side)}', '--']

    def to_dict(self) -> dict[str, object]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: Mapping[str, object]) -> NetnsLink:
        return cls(str(d['tag']), relay=bool(d['relay']), subnet=str(d['subnet']))

    # -- life cycle -------------------------------------------------------------------------
    def create(self) -> NetnsLink:
        """Create the namespaces, the veth pair(s), addresses and routes."""
        sides = ('a', 'b', 'r') if self.relay else ('a', 'b')
        try:
            for s in sides:
                _ip('netns', 'add', self.ns(s))
                self._sysctl(s, 'net/ipv6/conf/all/disable_ipv6', '1')
                self._sysctl(s, 'net/ipv6/conf/default/disable_ipv6', '1')
                _ip('-n', self.ns(s), 'link', 'set', 'lo', 'up')
            if self.relay:
                for s in ('a', 'b'):
                    r = 'r' + s
                    _ip('link', 'add', self.dev(s), 'type', 'veth', 'peer', 'name', self.dev(r))
                    _ip('link', 'set', self.dev(s), 'netns', self.ns(s))
                    _ip('link', 'set', self.dev(r), 'netns', self.ns('r'))
                    _ip('-n', self.ns('r'), 'link', 'set', self.dev(r), 'up')
            else:
                _ip('link', 'add', self.dev('a'), 'type', 'veth', 'peer', 'name', self.dev('b'))
                for s in ('a', 'b'):
                    _ip('link', 'set', self.dev(s), 'netns', self.ns(s))
            for s in ('a', 'b'):
                addr = f'{self.address(s)}/30'
                _ip('-n', self.ns(s), 'addr', 'add', addr, 'dev', self.dev(s))
                _ip('-n', self.ns(s), 'link', 'set', self.dev(s), 'up')
                self._multicast_route(s)
                if self.relay:
                    tx_checksum_off(self.path(s), self.dev(s))
        except BaseException:
            self.destroy()
            raise
        return self

    def _sysctl(self, side: str, key: str, value: str) -> None:
        p = subprocess.run(
            [*self.nsenter(side), 'sh', '-c', f'echo {value} > /proc/sys/{key}'],
            capture_output=True,
            check=False,
        )
        del p  # best effort: a kernel without IPv6 has no such key

    def _multicast_route(self, side: str) -> None:
        # SPDP also announces on 239.255.0.1 (rmw_fastrtps adds it with static peers)
        _ip('-n', self.ns(side), 'route', 'replace', '224.0.0.0/4', 'dev', self.dev(side))

    def destroy(self) -> None:
        """Kill every process left in the namespaces and delete them (idempotent)."""
        for s in ('a', 'b', 'r'):
            path = self.path(s)
            if path.exists():
                _kill_all(path)
                _ip('netns', 'del', self.ns(s), check=False)

    def __enter__(self) -> NetnsLink:
        return self.create()

    def __exit__(self, *exc: object) -> None:
        self.destroy()

    # -- faults -----------------------------------------------------------------------------
    def set_link(self, up: bool, side: str = 'a') -> None:
        """``ip link set <dev> up|down`` on one side (the cable pulled out of that host)."""
        _ip('-n', self.ns(side), 'link', 'set', self.dev(side), 'up' if up else 'down')
        if up:
            self._multicast_route(side)  # routes over a device go when it goes down

    def link_is_up(self, side: str = 'a') -> bool:
        """Whether the side's interface is administratively up."""
        out = _ip('-n', self.ns(side), '-o', 'link', 'show', self.dev(side)).stdout
        flags = out.split('<', 1)[1].split('>', 1)[0].split(',') if '<' in out else []
        return 'UP' in flags

    # -- DDS --------------------------------------------------------------------------------
    def profile_xml(self, side: str) -> str:
        """The Fast DDS profile of a side (see :func:`profile_xml`)."""
        return profile_xml(self.address(side))

    def write_profiles(self, directory: Path) -> dict[str, Path]:
        """Write ``fastdds_<side>.xml`` for both sides into ``directory``."""
        directory.mkdir(parents=True, exist_ok=True)
        out = {}
        for s in ('a', 'b'):
            p = directory / f'fastdds_{s}.xml'
            p.write_text(self.profile_xml(s))
            out[s] = p
        return out

    def ros_env(self, profile: Path) -> dict[str, str]:
        """Environment of a node process on either side (with that side's profile)."""
        return {
            'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET',
            'ROS_STATIC_PEERS': f'{self.address("a")};{self.address("b")}',
            'FASTRTPS_DEFAULT_PROFILES_FILE': str(profile),
            'RMW_IMPLEMENTATION': 'rmw_fastrtps_cpp',
        }

    def link_counters(self, side: str) -> dict[str, int]:
        """rx/tx packets and bytes of a side's interface (``/sys`` seen from inside)."""
        script = (
            f'for f in rx_packets tx_packets rx_bytes tx_bytes; do '
            f'printf "%s=%s\\n" $f $(cat /sys/class/net/{self.dev(side)}/statistics/$f); done'
        )
        p = subprocess.run(
            ['ip', 'netns', 'exec', self.ns(side), 'sh', '-c', script],
            capture_output=True,
            text=True,
            check=False,
        )
        out = {}
        for line in p.stdout.split():
            k, _, v = line.partition('=')
            if v.isdigit():
                out[k] = int(v)
        return out


_ECHO = """
import socket, sys
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.bind((sys.argv[1], 0))
print(s.getsockname()[1], flush=True)
s.settimeout(60.0)
try:
    while True:
        d, a = s.recvfrom(65536)
        s.sendto(d, a)
except OSError:
    pass
"""
_PING = """
import socket, sys, time
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.settimeout(1.0)
dst = (sys.argv[1], int(sys.argv[2]))
rtt = []
for _ in range(int(sys.argv[3])):
    t = time.perf_counter()
    s.sendto(b'x' * 200, dst)
    s.recvfrom(65536)
    rtt.append(time.perf_counter() - t)
    time.sleep(0.001)
print(min(rtt))
"""


@contextlib.contextmanager
def udp_echo(link: NetnsLink) -> Iterator[int]:
    """A UDP echo server in namespace B, bound before this yields its port.

    It echoes until the ``with`` block ends (or after 60 s without a datagram).
    """
    import sys

    echo = spawn([*link.nsenter('b'), sys.executable, '-c', _ECHO, link.address('b')], os.environ)
    try:
        assert echo.stdout is not None
        port = echo.stdout.readline().decode(errors='replace').strip()
        if not port.isdigit():
            msg = f'udp_echo: the echo in {link.path("b")} did not start (exit {echo.poll()})'
            raise TransportError(msg)
        yield int(port)
    finally:
        echo.kill()
        echo.wait()


def udp_rtt(link: NetnsLink, n: int = 200) -> float:
    """Shortest of ``n`` round trips [s] of a 200-byte UDP datagram from A to B and back.

    The shortest, not the median: on a loaded machine most round trips include a wait for
    the CPU (the echo's or the sender's wake-up), which differs between two measurements;
    the shortest is the path itself.
    """
    import sys

    with udp_echo(link) as port:
        p = subprocess.run(
            [
                *link.nsenter('a'),
                sys.executable,
                '-c',
                _PING,
                link.address('b'),
                str(port),
                str(n),
            ],
            capture_output=True,
            text=True,
            timeout=60,
            check=False,
        )
    if p.returncode != 0:
        msg = f'udp_rtt: {p.stderr.strip().splitlines()[-1:]}'
        raise TransportError(msg)
    return float(p.stdout)
