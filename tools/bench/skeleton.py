"""The same-graph skeleton's run: its five processes started, measured and stopped.

:func:`run_skeleton` starts the roles of :mod:`tools.bench.skeleton_nodes` (the loop's graph
with no work) in a domain of their own, with the launcher's Fast DDS profile and CPU layout,
and measures them as :func:`tools.bench.loop_bench.lockstep` measures the real loop: plant
steps over its wall time, CPU per step per process.
"""

from __future__ import annotations

import json
import math
import os
import select
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from servo_ros.errors import ConfigError, TransportError
from servo_ros.interface import (
    NS_PER_S,
    STARTUP_TIMEOUT,
)
from servo_ros.ros.dds_profile import profile_env, profile_xml_for
from servo_ros.ros.node import ENV_NODES
from servo_ros.ros.run_options import cpu_layout
from servo_ros.ros.spawn import spawn, stop_groups
from servo_ros.ros.spinning import ENV_CPUS
from tools.bench.loop_bench import LOCKSTEP_SAMPLE_PERIOD, SCENARIO, _per_step
from tools.bench.skeleton_nodes import ROLES, payloads
from tools.bench.system import Domain, Sampler, loadavg, ros_env

__all__ = ['run_skeleton']

IDLE_SKIP, IDLE_S = 0.2, 3.0
"""Once the plant finished, the other roles spin on with nothing to do: their CPU time over
``IDLE_S`` [s] after the first ``IDLE_SKIP`` [s] is their cost per wall second (the batched
readers' wake-ups, heartbeats, diagnostics), which a step pays ``1 / steps_per_s`` of."""


def _json_lines(text: bytes) -> list[dict[str, Any]]:
    out = []
    for line in text.decode(errors='replace').splitlines():
        if line.startswith('{'):
            out.append(json.loads(line))
    return out


def _tail(path: Path, n: int = 3) -> str:
    try:
        text = path.read_text(errors='replace').strip()
    except OSError:
        return ''
    return ' | '.join(text.splitlines()[-n:])


class _Run:
    """The five processes of one skeleton run and what the plant printed."""

    def __init__(self, steps: int, scenario: str, work: Path, *, pin: bool) -> None:
        self.work = work
        self.dom = Domain.allocate()
        env = ros_env(self.dom.domain_id, {ENV_NODES: ','.join(ROLES)})
        xml = work / 'fastdds.xml'  # the launcher's Fast DDS profile
        xml.write_text(profile_xml_for(env))
        env.update(profile_env(env, xml))
        self.cpus = cpu_layout(ROLES, sorted(os.sched_getaffinity(0))) if pin else {}
        cmd = [sys.executable, '-m', 'tools.bench.skeleton_nodes', '--steps', str(steps)]
        cmd += ['--scenario', scenario]
        self.procs: dict[str, subprocess.Popen[bytes]] = {}
        self._buf = b''
        try:
            for role in ROLES:
                e = dict(env)
                if self.cpus.get(role):  # applied by the node itself, once it is set up
                    e[ENV_CPUS] = ','.join(str(c) for c in self.cpus[role])
                self.procs[role] = self._spawn([*cmd, '--role', role], e, role)
        except BaseException:
            stop_groups(self.procs.values())
            self.dom.close()
            raise

    def _spawn(self, cmd: list[str], env: dict[str, str], role: str) -> subprocess.Popen[bytes]:
        """One role: stderr to ``<role>.log``; stdout a pipe (the plant) or ``<role>.out``."""
        with (self.work / f'{role}.log').open('wb') as log:
            if role == 'plant':
                return spawn(cmd, env, stdout=subprocess.PIPE, stderr=log)
            with (self.work / f'{role}.out').open('wb') as out:
                return spawn(cmd, env, stdout=out, stderr=log)

    @property
    def pids(self) -> dict[str, int]:
        """Process ids by role."""
        return {r: p.pid for r, p in self.procs.items()}

    def events(self, timeout: float) -> list[dict[str, Any]]:
        """The plant's event lines that arrive within ``timeout`` [s] (TransportError if a
        process ended)."""
        p = self.procs['plant']
        assert p.stdout is not None
        fd = p.stdout.fileno()
        ready, _, _ = select.select([fd], [], [], timeout)
        if ready:
            chunk = os.read(fd, 65536)
            self._buf += chunk
            if not chunk and p.wait() != 0:
                self._failed('plant')
        for role, q in self.procs.items():
            if q.poll() is not None and role != 'plant':
                self._failed(role)
        lines, _, self._buf = self._buf.rpartition(b'\n')
        return _json_lines(lines)

    def _failed(self, role: str) -> None:
        rc = self.procs[role].poll()
        msg = f'skeleton {role} exited with status {rc}: {_tail(self.work / f"{role}.log")}'
        raise TransportError(msg)

    def stop(self) -> dict[str, dict[str, Any]]:
        """Stop every role (the readers of the last samples last); their final counts."""
        first = [self.procs[r] for r in ROLES if r not in ('plant', 'recorder')]
        try:
            stop_groups(first)
            stop_groups([self.procs['recorder']])
            stop_groups([self.procs['plant']])  # it ends by itself once finished
        finally:
            self.dom.close()
        out: dict[str, dict[str, Any]] = {}
        for role in ROLES:
            path = self.work / f'{role}.out'
            lines = _json_lines(path.read_bytes()) if path.is_file() else []
            if lines:
                out[role] = lines[-1]
        return out


def _idle(mem: Sampler, pids: dict[str, int]) -> dict[str, float]:
    """CPU [ms] per wall second of ``pids`` with nothing to do (see :data:`IDLE_S`)."""
    time.sleep(IDLE_SKIP)
    t_from = time.monotonic()
    mem.sample(pids)
    while time.monotonic() - t_from < IDLE_S:
        time.sleep(LOCKSTEP_SAMPLE_PERIOD)
        mem.sample(pids)
    t_to = time.monotonic()
    return {n: 1e3 * c / (t_to - t_from) for n, c in mem.cpu_between(t_from, t_to).items()}


def run_skeleton(*, steps: int, scenario: str = SCENARIO, pin: bool = True) -> dict[str, Any]:
    """Run the skeleton for ``steps`` plant steps; its rate and CPU per step per process.

    Parameters
    ----------
    steps : int
        Plant steps (lockstep samples) of the run.
    scenario : str
        The loop whose message layouts the payloads take (the controller state's size).
    pin : bool
        Pin the processes as the launcher pins the loop's (:func:`cpu_layout`).

    Returns
    -------
    dict
        ``steps_per_s`` (plant steps over the plant's wall time from its first state to the
        last command, as the real plant counts), ``wall_s`` [s], ``cpu_us_per_step``
        {role: [us], 'total'} (``/proc/<pid>/stat`` read when the plant starts and when it
        finishes), ``steps_by_role`` (steps each role counted: plant commands, controller
        states answered, reference's newest clock sample + 1, monitor samples, recorder
        states), ``messages_by_topic`` (what the recorder received), ``peak_rss_mb``,
        ``cpus``, ``startup_s`` [s], ``loadavg`` (at the start), ``domain_id``, and
        ``idle_cpu_ms_per_s`` {role: [ms/s]}: the CPU the roles but the plant use per wall
        second once the plant has finished (:data:`IDLE_S`).
    """
    if steps < 1:
        msg = f'parameter {"steps"!r} = {steps} is out of range: must be >= 1'
        raise ConfigError(msg)
    h = payloads(scenario).h_ns / NS_PER_S
    load = loadavg()
    mem = Sampler()
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory(prefix='servo_ros_skeleton_') as tmp:
        run = _Run(steps, scenario, Path(tmp), pin=pin)
        done: dict[str, Any] | None = None
        t_run = t_done = math.nan
        try:
            t_limit = t0 + STARTUP_TIMEOUT
            while done is None:
                for ev in run.events(LOCKSTEP_SAMPLE_PERIOD):
                    if ev.get('event') == 'started':
                        t_run = time.monotonic()
                        mem.sample(run.pids)
                        t_limit = t_run + max(120.0, 20.0 * steps * h)
                    elif ev.get('event') == 'done':
                        mem.sample(run.pids)
                        t_done = time.monotonic()
                        done = ev
                if done is None and not math.isnan(t_run):
                    mem.sample(run.pids)
                if time.monotonic() > t_limit:
                    what = 'start' if math.isnan(t_run) else f'finish {steps} steps'
                    msg = f'the skeleton did not {what} within {t_limit - t0:.0f} s'
                    raise TransportError(msg)
            idle = _idle(mem, {r: p for r, p in run.pids.items() if r != 'plant'})
        finally:
            final = run.stop()
    if not done.get('finished'):
        msg = f'the skeleton plant stopped after {done.get("steps")} of {steps} steps'
        raise TransportError(msg)
    n = int(done['steps'])
    rec = final.get('recorder', {}).get('counters', {})
    return {
        'layout': 'multiprocess skeleton',
        'processes': sorted(ROLES),
        'steps': n,
        'steps_per_s': done['steps_per_s'],
        'wall_s': done['wall_s'],
        'real_time_factor': n * h / done['wall_s'] if done['wall_s'] > 0 else None,
        'startup_s': t_run - t0,
        'cpu_us_per_step': _per_step(mem.cpu_between(t_run, t_done), n),
        'steps_by_role': {'plant': n} | {r: final[r].get('steps') for r in ROLES if r in final},
        'messages_by_topic': {
            k.removeprefix('messages.'): v for k, v in rec.items() if k.startswith('messages.')
        },
        'plant_counters': done.get('counters', {}),
        'idle_cpu_ms_per_s': idle,
        'peak_rss_mb': mem.peak_mb(),
        'cpus': {r: list(c) for r, c in run.cpus.items()},
        'loadavg': load,
        'domain_id': run.dom.domain_id,
    }
