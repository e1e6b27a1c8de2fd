"""Starting and stopping the processes servo_ros runs: one owner for every spawner.

Every node process (the launcher's, ``servo-ros replay``'s live nodes, the benchmarks' and
the fault suite's) starts in a process group of its own, with its stdin closed, and gets
SIGTERM when the process that spawned it dies (``PR_SET_PDEATHSIG``).  Stopping is SIGINT
to the group (the node's own clean shutdown), then SIGTERM, then SIGKILL.  No rclpy.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import subprocess
import time
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import IO

__all__ = ['STOP_STEPS', 'die_with_parent', 'group_alive', 'spawn', 'stop_groups']

STOP_STEPS = ((signal.SIGINT, 3.0), (signal.SIGTERM, 2.0), (signal.SIGKILL, 2.0))
"""Signals of :func:`stop_groups` and how long [s] each may take before the next."""


def die_with_parent() -> None:
    """Ask the kernel to send this process SIGTERM when its parent dies (PR_SET_PDEATHSIG).

    The ``preexec_fn`` of :func:`spawn`: it runs in the child between fork and exec, so it
    only calls ``prctl`` and ignores any failure (not Linux, no libc.so.6).
    """
    with contextlib.suppress(Exception):
        ctypes.CDLL('libc.so.6', use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


def spawn(
    cmd: Sequence[str],
    env: Mapping[str, str],
    *,
    stdout: int | IO[bytes] = subprocess.PIPE,
    stderr: int | IO[bytes] = subprocess.PIPE,
) -> subprocess.Popen[bytes]:
    """Start ``cmd`` in its own process group; it gets SIGTERM if this process dies.

    Call it before this process starts threads of its own where possible: the
    ``preexec_fn`` runs between fork and exec.
    """
    return subprocess.Popen(
        list(cmd),
        env=dict(env),
        stdin=subprocess.DEVNULL,
        stdout=stdout,
        stderr=stderr,
        start_new_session=True,
        preexec_fn=die_with_parent,
    )


def group_alive(pgid: int) -> bool:
    """Whether any process of process group ``pgid`` is still alive (not a zombie)."""
    for d in Path('/proc').iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / 'stat').read_text()
        except OSError:
            continue
        fields = stat[stat.rindex(')') + 2 :].split()
        if fields[0] != 'Z' and int(fields[2]) == pgid:
            return True
    return False


def stop_groups(
    procs: Iterable[subprocess.Popen[bytes]],
    *,
    grace: float = STOP_STEPS[0][1],
    poll: float = 0.02,
) -> list[int]:
    """SIGINT to the process group of each of ``procs``, SIGTERM after ``grace`` [s], SIGKILL
    after 2 s more; then SIGKILL to anything left in the groups.  Returns the exit statuses."""
    procs = list(procs)
    steps = [(STOP_STEPS[0][0], grace), *STOP_STEPS[1:]]
    for sig, wait in steps:
        alive = [p for p in procs if p.poll() is None]
        if not alive:
            break
        for p in alive:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, sig)
        t_end = time.monotonic() + wait
        while time.monotonic() < t_end and any(p.poll() is None for p in alive):
            time.sleep(poll)
    codes = [p.wait() for p in procs]
    for p in procs:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(p.pid, signal.SIGKILL)  # anything a node left in its group
    return codes
