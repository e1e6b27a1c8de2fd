"""Process and machine plumbing of the benchmarks: ROS domains, children, /proc, the machine.

No rclpy import here: the harness process itself stays free of ROS unless a benchmark needs
the launcher.
"""

from __future__ import annotations

import contextlib
import importlib.metadata
import os
import platform
import subprocess
import sys
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO

from servo_ros.errors import TransportError
from servo_ros.ros.spawn import spawn, stop_groups

__all__ = [
    'BusyLoad',
    'Domain',
    'Sampler',
    'git_commit',
    'loadavg',
    'machine_info',
    'proc_status_kb',
    'ros_env',
]

REPO = Path(__file__).resolve().parents[2]


@dataclass
class Domain:
    """A ROS domain id held for one benchmark run (release with :meth:`close`)."""

    domain_id: int
    lock: IO[str]

    @classmethod
    def allocate(cls) -> Domain:
        """A free domain id, locked like the launcher locks its own (shared lock files)."""
        from servo_ros.ros.domain import allocate_domain

        did, fh = allocate_domain()
        return cls(did, fh)

    def close(self) -> None:
        """Release the id."""
        self.lock.close()

    def __enter__(self) -> Domain:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def ros_env(domain_id: int, extra: Mapping[str, str] | None = None) -> dict[str, str]:
    """Environment of a benchmark child: its own domain, localhost discovery, unbuffered."""
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(domain_id)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['PYTHONUNBUFFERED'] = '1'
    env.update(extra or {})
    return env


def proc_status_kb(pid: int, keys: Sequence[str] = ('VmHWM', 'VmRSS')) -> dict[str, int]:
    """Fields of ``/proc/<pid>/status`` in kB (empty if the process is gone or a zombie)."""
    out: dict[str, int] = {}
    try:
        text = Path(f'/proc/{pid}/status').read_text()
    except OSError:
        return out
    for line in text.splitlines():
        name, _, rest = line.partition(':')
        if name in keys:
            out[name] = int(rest.split()[0])
    return out


def proc_cpu_s(pid: int) -> float | None:
    """User + system CPU time [s] of a process and all its threads (None if it is gone)."""
    try:
        stat = Path(f'/proc/{pid}/stat').read_text()
    except OSError:
        return None
    fields = stat[stat.rindex(')') + 2 :].split()
    if fields[0] == 'Z':
        return None
    return (int(fields[11]) + int(fields[12])) / _TICKS


_TICKS = float(os.sysconf('SC_CLK_TCK'))


class Sampler:
    """Memory and CPU time of a set of processes sampled over time.

    VmHWM (the kernel's peak resident set) only grows, so its last reading before a process
    exits is its peak over the run (to within one sampling interval of growth).  CPU time
    (``/proc/<pid>/stat`` utime + stime, all threads) is kept per sample, so that a run's
    CPU cost per step can be taken between two readings.
    """

    def __init__(self) -> None:
        self.t0 = time.monotonic()
        self.trace: dict[str, list[tuple[float, float]]] = {}
        self.peak_kb: dict[str, int] = {}
        self.cpu: dict[str, list[tuple[float, float]]] = {}

    def sample(self, pids: Mapping[str, int]) -> None:
        """Read every process once."""
        t = time.monotonic() - self.t0
        for name, pid in pids.items():
            st = proc_status_kb(pid)
            if not st:
                continue
            self.trace.setdefault(name, []).append((t, st.get('VmRSS', 0) / 1024.0))
            self.peak_kb[name] = max(self.peak_kb.get(name, 0), st.get('VmHWM', 0))
            cpu = proc_cpu_s(pid)
            if cpu is not None:
                self.cpu.setdefault(name, []).append((t, cpu))

    def cpu_between(self, t_from: float, t_to: float) -> dict[str, float]:
        """CPU seconds each process used between two sample times (monotonic [s]).

        Taken from the first reading at or after ``t_from`` and the last one at or before
        ``t_to`` (a process that exited early counts up to its last reading).
        """
        a, b = t_from - self.t0, t_to - self.t0
        out: dict[str, float] = {}
        for name, tr in sorted(self.cpu.items()):
            first = [c for t, c in tr if t >= a][:1]
            last = [c for t, c in tr if t <= b]
            if first and last:
                out[name] = last[-1] - first[-1]
        return out

    def peak_mb(self) -> dict[str, float]:
        """Peak RSS per process [MB] (MiB)."""
        return {n: kb / 1024.0 for n, kb in sorted(self.peak_kb.items())}

    def growth(self, *, skip: float) -> dict[str, dict[str, float]]:
        """RSS growth per process after the first ``skip`` seconds of samples.

        ``slope_mb_per_min`` is the least-squares slope of VmRSS [MB/min];
        ``rss_first_mb``/``rss_last_mb`` the first and last RSS after ``skip``.
        """
        out: dict[str, dict[str, float]] = {}
        for name, tr in sorted(self.trace.items()):
            if not tr:
                continue
            t_start = tr[0][0] + skip
            pts = [p for p in tr if p[0] >= t_start] or tr[-1:]
            n = len(pts)
            tm = sum(p[0] for p in pts) / n
            rm = sum(p[1] for p in pts) / n
            sxx = sum((p[0] - tm) ** 2 for p in pts)
            sxy = sum((p[0] - tm) * (p[1] - rm) for p in pts)
            slope = 60.0 * sxy / sxx if sxx > 0 else 0.0
            out[name] = {
                'rss_first_mb': pts[0][1],
                'rss_last_mb': pts[-1][1],
                'span_s': pts[-1][0] - pts[0][0],
                'slope_mb_per_min': slope,
                'samples': float(n),
            }
        return out


class BusyLoad:
    """A busy-looping child process pinned to one CPU (the "one core loaded" condition)."""

    def __init__(self, cpu: int | None = None) -> None:
        n = os.cpu_count() or 1
        self.cpu = (n - 1) if cpu is None else cpu
        self.proc: subprocess.Popen[bytes] | None = None

    def __enter__(self) -> BusyLoad:
        code = f'import os\nos.sched_setaffinity(0, {{{self.cpu}}})\nwhile True:\n    pass\n'
        self.proc = spawn(
            [sys.executable, '-S', '-c', code], dict(os.environ), stdout=subprocess.DEVNULL
        )
        time.sleep(0.2)
        if self.proc.poll() is not None:
            msg = f'the busy load process exited at once (status {self.proc.returncode})'
            raise TransportError(msg)
        return self

    def __exit__(self, *exc: object) -> None:
        if self.proc is not None:
            stop_groups([self.proc], grace=0.5)
            self.proc = None


def _cpu_model() -> str:
    with contextlib.suppress(OSError):
        for line in Path('/proc/cpuinfo').read_text().splitlines():
            if line.startswith('model name'):
                return line.partition(':')[2].strip()
    return platform.processor() or 'unknown'


def _version(dist: str) -> str:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return 'not installed'


def git_commit() -> str:
    """``git rev-parse HEAD`` of the source tree, ``-dirty`` appended if it has changes."""
    try:
        head = subprocess.run(
            ['git', 'rev-parse', 'HEAD'], cwd=REPO, capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ['git', '--no-optional-locks', 'status', '--porcelain'],
            cwd=REPO,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return 'unknown'
    return head + ('-dirty' if dirty else '')


def loadavg() -> list[float]:
    """The 1, 5 and 15 minute load averages (empty if unknown)."""
    with contextlib.suppress(OSError, ValueError):
        return [float(x) for x in Path('/proc/loadavg').read_text().split()[:3]]
    return []


def machine_info() -> dict[str, object]:
    """The machine and software the figures were measured on."""
    return {
        'nproc': os.cpu_count(),
        'cpus_usable': len(os.sched_getaffinity(0)),
        'cpu_model': _cpu_model(),
        'kernel': platform.release(),
        'python': platform.python_version(),
        'rclpy': _version('ros-rclpy'),
        'rmw': os.environ.get('RMW_IMPLEMENTATION') or 'rmw_fastrtps_cpp (default)',
        'numpy': _version('numpy'),
        'scipy': _version('scipy'),
        'loadavg_at_start': loadavg(),
        'git_commit': git_commit(),
    }


@contextlib.contextmanager
def timed() -> Iterator[list[float]]:
    """``with timed() as t: ...`` then ``t[0]`` is the elapsed wall time [s]."""
    out = [0.0]
    t0 = time.perf_counter()
    try:
        yield out
    finally:
        out[0] = time.perf_counter() - t0
