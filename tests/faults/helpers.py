"""Helpers of the fault-injection tests: parameter files, waiting, status logs, injectors."""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from servo_ros.core.config import load_scenario
from servo_ros.core.simulate import Trajectory, simulate
from servo_ros.ros.launcher import LoopRun, NodeStatus
from tests.nodes.loop_helpers import processes_with_env

OK, WARN, ERROR = 0, 1, 2
GENEROUS = {'plant': {'watchdog_timeout': 5.0}, 'controller': {'stale_timeout': 5.0}}
"""Wall-time timeouts for runs whose trajectory must equal ``simulate`` bit for bit: a loaded
2-core machine stalls a process for up to ~0.3 s at times, which (correctly) trips a 50 ms
watchdog; faults that are not about timing must not depend on the machine's scheduling."""


def params_file(path: Path, values: Mapping[str, Mapping[str, object]]) -> Path:
    """Write a ROS parameter file ``{node: {name: value}}``; returns ``path``."""
    doc = {node: {'ros__parameters': dict(v)} for node, v in values.items()}
    path.write_text(yaml.safe_dump(doc, sort_keys=True))
    return path


def merge(*dicts: Mapping[str, Mapping[str, object]]) -> dict[str, dict[str, object]]:
    """Merge ``{node: {name: value}}`` mappings (later ones win)."""
    out: dict[str, dict[str, object]] = {}
    for d in dicts:
        for node, vals in d.items():
            out.setdefault(node, {}).update(vals)
    return out


def wait_for(lr: LoopRun, cond: Callable[[], bool], timeout: float, what: str) -> float:
    """Spin the launcher until ``cond()``; returns the time it took [s].

    Raises :class:`SetupError` on timeout (never mistaken for an expected failure).
    """
    t0 = time.monotonic()
    while not cond():
        if time.monotonic() - t0 > timeout:
            raise SetupError(f'timed out after {timeout:g} s: {what}')
        lr.spin(0.01)
    return time.monotonic() - t0


def value(lr: LoopRun, node: str, key: str, default: str = '') -> str:
    """Latest ``/diagnostics`` key value of a node."""
    st = lr.status.get(node)
    return st.values.get(key, default) if st is not None else default


def steps(lr: LoopRun) -> int:
    """Steps the plant reported last."""
    try:
        return int(value(lr, 'plant', 'steps', '0'))
    except ValueError:
        return 0


@dataclass
class Seen:
    """One ``/diagnostics`` status as the launcher received it."""

    t: float
    node: str
    level: int
    message: str
    values: dict[str, str]


@dataclass
class StatusLog:
    """Every status received (an ``on_status`` callback for LoopRun)."""

    t0: float = field(default_factory=time.monotonic)
    seen: list[Seen] = field(default_factory=list)

    def __call__(self, node: str, st: NodeStatus) -> None:
        self.seen.append(
            Seen(time.monotonic() - self.t0, node, int(st.level), st.message, dict(st.values))
        )

    def of(self, node: str, level: int | None = None) -> list[Seen]:
        return [s for s in self.seen if s.node == node and (level is None or s.level == level)]

    def first(self, node: str, level: int, text: str = '', after: float = -1.0) -> Seen | None:
        for s in self.of(node, level):
            if s.t > after and text in s.message:
                return s
        return None


def offline(
    scenario: str, extra: Sequence[Path] = (), duration: float | None = None
) -> Trajectory:
    """``simulate`` of a scenario, exactly as ``servo-ros simulate`` runs it."""
    s = load_scenario(scenario, extra_files=tuple(extra), duration=duration)
    return simulate(
        s.loop, theta0=s.theta0, omega0=s.omega0, profile=s.profile, duration=s.duration
    )


def plant_log(run_dir: Path) -> dict[str, np.ndarray]:
    """The plant's per-step record (``plant.npz``)."""
    with np.load(run_dir / 'plant.npz') as d:
        return {k: np.asarray(d[k]) for k in d.files}


def live_pids(run_dir: Path) -> list[int]:
    """Live processes started for a run (environment ``SERVO_ROS_RUN_DIR=<run_dir>``)."""
    return processes_with_env(f'SERVO_ROS_RUN_DIR={run_dir}')


class Injector:
    """A fault-injector process (``python -m tools.faults.<module> ...``) in a run's domain.

    Started with the run's environment (domain id, discovery range, DDS profile); ``ready``
    on its stdout means its publishers are matched.
    """

    def __init__(self, lr: LoopRun, module: str, args: Sequence[str], name: str) -> None:
        self.out = lr.run_dir / f'{name}.json'
        self.log = lr.run_dir / f'{name}.log'
        env = lr.env()
        env.pop('SERVO_ROS_RUN_DIR', None)  # not a loop process: never counted as one
        with self.log.open('ab') as log:
            self.proc = subprocess.Popen(
                [
                    sys.executable,
                    '-m',
                    f'tools.faults.{module}',
                    *args,
                    '--out',
                    str(self.out),
                ],
                env=env,
                stdout=subprocess.PIPE,
                stderr=log,
                stdin=subprocess.DEVNULL,
                start_new_session=True,
            )

    def wait_ready(self, lr: LoopRun, timeout: float = 30.0) -> None:
        """Spin the run until the injector prints ``ready``."""
        require(self.proc.stdout is not None, 'no stdout pipe')
        assert self.proc.stdout is not None
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            r, _, _ = select.select([self.proc.stdout], [], [], 0.0)
            if r:
                line = self.proc.stdout.readline().strip()
                require(line == b'ready', f'injector said {line!r}: {self.tail()}')
                return
            require(self.proc.poll() is None, f'injector died: {self.tail()}')
            lr.spin(0.02)
        raise SetupError(f'injector not ready after {timeout:g} s: {self.tail()}')

    def done(self) -> bool:
        return self.proc.poll() is not None

    def result(self, lr: LoopRun | None = None, timeout: float = 60.0) -> dict[str, Any]:
        """Wait for the injector to end (spinning ``lr``); its record."""
        t_end = time.monotonic() + timeout
        while self.proc.poll() is None:
            require(time.monotonic() < t_end, f'injector still running: {self.tail()}')
            if lr is not None:
                lr.spin(0.05)
            else:
                time.sleep(0.05)
        require(self.proc.returncode == 0, f'injector failed: {self.tail()}')
        out: dict[str, Any] = json.loads(self.out.read_text())
        return out

    def stop(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGINT)
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait()

    def tail(self) -> str:
        try:
            return ' | '.join(self.log.read_text(errors='replace').strip().splitlines()[-3:])
        except OSError:
            return ''


REPORT_ENV = 'SERVO_ROS_FAULTS_REPORT'


def report(fault: str, **figures: object) -> None:
    """Append the figures of a fault to ``$SERVO_ROS_FAULTS_REPORT`` (JSON lines), if set."""
    path = os.environ.get(REPORT_ENV, '')
    if path:
        with open(path, 'a') as f:
            f.write(json.dumps({'fault': fault, **figures}, default=str) + '\n')


def longest_stall(log: StatusLog, *, excluding: tuple[float, float] | None = None) -> float:
    """Longest wall time [s] over which the plant reported no new step (2 Hz reports).

    ``excluding`` is a (start, end) interval (status-log times) that does not count, e.g. a
    deliberate pause.
    """
    pts = [(s.t, int(s.values.get('steps', '0'))) for s in log.of('plant')]
    pts = [(t, n) for t, n in pts if n > 0]  # from the first step on (not the start-up)
    worst, since, last = 0.0, None, -1
    for t, n in pts:
        if n != last:
            if since is not None and n > last:
                gap = t - since
                if excluding is not None and since < excluding[1] and t > excluding[0]:
                    gap -= min(t, excluding[1]) - max(since, excluding[0])
                worst = max(worst, gap)
            since, last = t, n
    return worst


class SetupError(RuntimeError):
    """The fault run itself failed (not the outcome under test).

    Raised instead of ``assert`` in fixtures and in the set-up part of the strict-xfail tests:
    those are marked ``raises=AssertionError``, so a broken run is reported as an error and
    never counted as the expected failure.
    """


def require(cond: object, what: str) -> None:
    """Raise :class:`SetupError` unless ``cond``."""
    if not cond:
        raise SetupError(what)
