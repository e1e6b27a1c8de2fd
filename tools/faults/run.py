"""A launcher run with the hooks the fault tests need: extra environment and topic remaps.

:class:`FaultRun` is a :class:`~servo_ros.ros.launcher.LoopRun` whose node processes get

* extra environment variables (e.g. ``FASTRTPS_DEFAULT_PROFILES_FILE`` with a short
  participant lease, :func:`tools.faults.dds.lease_xml`), without changing the
  environment of the calling process;
* per-node ROS remap rules (``-r from:=to``), e.g. the monitor reading
  ``/controller/state`` through a lossy relay (:mod:`tools.faults.relay`).
"""

from __future__ import annotations

import contextlib
import os
import signal
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

from servo_ros.ros.launcher import LoopRun
from servo_ros.ros.run_options import RunOptions
from tools.faults.dds import lease_xml

__all__ = ['FaultRun', 'paused', 'rss_kib']


class FaultRun(LoopRun):
    """A LoopRun with extra environment and remaps for its node processes.

    Parameters
    ----------
    opts : RunOptions
        What to run.
    env : mapping, optional
        Extra environment of every node process.
    remaps : mapping, optional
        ``{node: [(from, to), ...]}`` remap rules.
    lease_s : float, optional
        Write a Fast DDS profile with this participant lease [s] into the run directory and
        give it to the nodes (unless ``env`` names a profile).
    on_status : callable, optional
        As for LoopRun.
    """

    def __init__(
        self,
        opts: RunOptions,
        *,
        env: Mapping[str, str] | None = None,
        remaps: Mapping[str, Sequence[tuple[str, str]]] | None = None,
        lease_s: float | None = None,
        on_status: Callable[[str, Any], None] | None = None,
    ) -> None:
        super().__init__(opts, on_status=on_status)
        self.extra_env = dict(env or {})
        self.remaps = {k: list(v) for k, v in (remaps or {}).items()}
        if lease_s is not None and 'FASTRTPS_DEFAULT_PROFILES_FILE' not in self.extra_env:
            prof = self.run_dir / 'fastdds_lease.xml'
            prof.write_text(lease_xml(lease_s))
            self.extra_env['FASTRTPS_DEFAULT_PROFILES_FILE'] = str(prof)

    def env(self) -> dict[str, str]:
        """The launcher's node environment plus the extra variables."""
        env = super().env()
        env.update(self.extra_env)
        return env

    def ros_args(self, name: str) -> list[str]:
        """The launcher's ROS arguments plus the node's remap rules."""
        out = super().ros_args(name)
        for src, dst in self.remaps.get(name, ()):
            out += ['-r', f'{src}:={dst}']
        return out


@contextlib.contextmanager
def paused(pgid: int) -> Iterator[None]:
    """SIGSTOP a process group for the block, SIGCONT after (also on an exception)."""
    os.killpg(pgid, signal.SIGSTOP)
    try:
        yield
    finally:
        os.killpg(pgid, signal.SIGCONT)


def rss_kib(pid: int) -> int:
    """Resident set size of a process [KiB] (0 if it is gone)."""
    try:
        for line in Path(f'/proc/{pid}/status').read_text().splitlines():
            if line.startswith('VmRSS:'):
                return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        pass
    return 0
