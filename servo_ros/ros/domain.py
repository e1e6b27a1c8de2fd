"""Which ROS domain a run takes: one no other participant on this machine uses.

A run of servo_ros holds its domain id with a lock file (other servo_ros runs and tests skip
it) and skips ids on which some process has bound DDS ports already (nodes of other
programs).  Used by the launcher, ``servo-ros replay``, the bench and the tests.
"""

from __future__ import annotations

import fcntl
import os
import random
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import IO

from servo_ros.errors import ConfigError, TransportError

__all__ = [
    'DOMAIN_LIMIT',
    'DOMAIN_RANGE',
    'DomainChoice',
    'allocate_domain',
    'check_domain_id',
    'choose_domain',
    'domain_ports_in_use',
]

DOMAIN_RANGE = (1, 101)
"""ROS domain ids a run picks from (inclusive): safe with the default Fast DDS port mapping on
Linux (their ports stay below the ephemeral range, 32768 and up)."""
DOMAIN_LIMIT = 232
"""Largest valid ROS domain id for Fast DDS on Linux (port 7400 + 250 d + 10 + 2 p < 65536)."""
PORT_BASE, DOMAIN_GAIN = 7400, 250
"""RTPS port mapping (DDSI-RTPS 9.6.1.1, Fast DDS and Cyclone DDS defaults): every participant
of domain ``d`` binds UDP ports in ``[7400 + 250 d, 7400 + 250 (d + 1))``."""


def check_domain_id(value: object, option: str = '--domain-id') -> int:
    """``value`` as a valid ROS domain id (0..232), else :class:`ConfigError` naming ``option``."""
    try:
        did = int(str(value), 10)
    except ValueError:
        msg = f'{option} {value!r} is not an integer (a ROS domain id, 0..{DOMAIN_LIMIT})'
        raise ConfigError(msg) from None
    if not 0 <= did <= DOMAIN_LIMIT:
        msg = f'{option} {did} is out of range: allowed [0, {DOMAIN_LIMIT}] (Fast DDS on Linux)'
        raise ConfigError(msg)
    return did


def domain_ports_in_use(did: int) -> list[int]:
    """UDP ports of domain ``did`` bound on this machine: DDS participants already on it.

    Read from ``/proc/net/udp`` and ``/proc/net/udp6`` (any process, any user); empty where
    those are not readable.
    """
    lo = PORT_BASE + DOMAIN_GAIN * did
    out: set[int] = set()
    for table in ('/proc/net/udp', '/proc/net/udp6'):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            try:
                port = int(line.split()[1].rsplit(':', 1)[1], 16)
            except (IndexError, ValueError):
                continue
            if lo <= port < lo + DOMAIN_GAIN:
                out.add(port)
    return sorted(out)


@dataclass(frozen=True)
class DomainChoice:
    """The ROS domain of a run, its lock and why it was taken.

    Attributes
    ----------
    domain_id : int
        The domain id.
    lock : file
        Keep it open for the run (closing it releases the id for other servo_ros runs).
    reason : str
        One line: why this domain (free, or pinned and who else is on it).
    others : int
        UDP ports of other DDS participants found on it (0 for a chosen domain).
    """

    domain_id: int
    lock: IO[str]
    reason: str
    others: int = 0


def _lock_dir() -> Path:
    d = Path(tempfile.gettempdir()) / 'servo_ros_domains'
    d.mkdir(exist_ok=True)
    return d


def _try_lock(did: int) -> IO[str] | None:
    fh = (_lock_dir() / f'{did}.lock').open('w')
    try:
        fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        fh.close()
        return None
    return fh


def choose_domain(preferred: int | None = None) -> DomainChoice:
    """A ROS domain no other participant on this machine uses, or the ``preferred`` one.

    Without ``preferred``: the first id of :data:`DOMAIN_RANGE` (from a random start) that no
    other servo_ros run holds (a lock file per id under ``$TMPDIR/servo_ros_domains``) and on
    which no process has bound a DDS port (:func:`domain_ports_in_use`: nodes of other
    programs, or of a run that has just ended and whose processes are still going).  With
    ``preferred`` (``--domain-id``): that id, unless another servo_ros run holds it; other
    participants on it are reported in ``reason`` (they share the graph: cross-talk).
    Participants on other hosts are not seen (localhost discovery keeps them out).

    Raises
    ------
    ConfigError
        ``preferred`` out of 0..232.
    TransportError
        ``preferred`` held by another servo_ros run, or no free id left.
    """
    if preferred is not None:
        did = check_domain_id(preferred)
        fh = _try_lock(did)
        if fh is None:
            msg = (
                f'ROS domain {did} is in use by another servo_ros run (lock '
                f'{_lock_dir() / f"{did}.lock"}): pass another --domain-id or leave it out'
            )
            raise TransportError(msg)
        ports = domain_ports_in_use(did)
        why = (
            f'pinned by --domain-id; {len(ports)} UDP port(s) of other DDS participants are '
            'bound on it: they share this graph'
            if ports
            else 'pinned by --domain-id; no other DDS participant on this machine'
        )
        return DomainChoice(did, fh, why, len(ports))
    lo, hi = DOMAIN_RANGE
    n = hi - lo + 1
    start = (os.getpid() * 7919 + random.randrange(n)) % n
    locked = busy = 0
    for i in range(n):
        did = lo + (start + i) % n
        fh = _try_lock(did)
        if fh is None:
            locked += 1
            continue
        if domain_ports_in_use(did):
            fh.close()
            busy += 1
            continue
        skipped = []
        if locked:
            skipped.append(f'{locked} held by other servo_ros runs')
        if busy:
            skipped.append(f'{busy} with other DDS participants')
        why = 'free: no other DDS participant on this machine' + (
            f' (skipped {", ".join(skipped)})' if skipped else ''
        )
        return DomainChoice(did, fh, why)
    msg = (
        f'no free ROS domain id in {lo}..{hi}: {locked} held by servo_ros runs (locks under '
        f'{_lock_dir()}), {busy} with other DDS participants; pin one with --domain-id N'
    )
    raise TransportError(msg)


def allocate_domain(preferred: int | None = None) -> tuple[int, IO[str]]:
    """:func:`choose_domain` as ``(domain id, lock)``; keep the lock open for the run."""
    c = choose_domain(preferred)
    return c.domain_id, c.lock
