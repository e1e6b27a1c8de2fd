"""Shared helpers of the ROS integration tests (real processes, own ROS domain per run)."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from servo_ros.core.config import load_scenario
from servo_ros.core.simulate import Trajectory, simulate

GENEROUS_TIMEOUTS = """\
# Lockstep equality tests: the watchdog and the stale-state timeouts are wall times.  A loaded
# 2-core test machine (a VM with other jobs) stalls a process for up to ~0.3 s at times; a
# trip then (correctly) zeroes the drive and the trajectory leaves simulate's.  These tests
# check the protocol, not the machine's scheduling, so the timeouts are 5 s here.
plant:
  ros__parameters:
    watchdog_timeout: 5.0
controller:
  ros__parameters:
    stale_timeout: 5.0
"""


def write(path: Path, text: str) -> Path:
    """Write ``text`` to ``path`` and return it."""
    path.write_text(text)
    return path


def processes_with_env(needle: str) -> list[int]:
    """Pids of live (non-zombie) processes whose environment contains ``needle``."""
    out = []
    for d in Path('/proc').iterdir():
        if not d.name.isdigit() or int(d.name) == os.getpid():
            continue
        try:
            env = (d / 'environ').read_bytes()
            stat = (d / 'stat').read_text()
        except OSError:
            continue
        if needle.encode() in env.split(b'\0') and stat[stat.rindex(')') + 2] != 'Z':
            out.append(int(d.name))
    return out


def assert_no_process_left(run_dir: Path) -> None:
    """No process started for the run (environment ``SERVO_ROS_RUN_DIR``) is alive."""
    left = processes_with_env(f'SERVO_ROS_RUN_DIR={run_dir}')
    assert left == [], f'processes left behind: {left}'


def plant_log(run_dir: Path) -> dict[str, Any]:
    """The plant's per-step record (``plant.npz``)."""
    with np.load(run_dir / 'plant.npz') as d:
        return {k: np.asarray(d[k]) for k in d.files}


def offline(name: str, extra: tuple[Path, ...] = (), duration: float | None = None) -> Trajectory:
    """``simulate`` of the scenario, exactly as ``servo-ros simulate`` runs it."""
    s = load_scenario(name, extra_files=extra, duration=duration)
    return simulate(
        s.loop, theta0=s.theta0, omega0=s.omega0, profile=s.profile, duration=s.duration
    )


def run_loop(
    opts: Any, during: Callable[[Any], None] | None = None, timeout: float = 120.0
) -> tuple[dict[str, Any], Any]:
    """Run a loop to its end (``during(run)`` right after the start); summary and run."""
    from servo_ros.ros.launcher import LoopRun
    from servo_ros.ros.summary import run_summary

    with LoopRun(opts) as lr:
        lr.wait_ready()
        if during is not None:
            during(lr)
        assert lr.wait_done(timeout), 'the run did not finish in time'
    out = run_summary(lr)
    assert_no_process_left(lr.run_dir)
    return out, lr
