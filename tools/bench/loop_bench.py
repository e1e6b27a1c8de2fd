"""The loop itself, through the launcher API: lockstep rate, real time, memory, bag throughput.

Every run goes through :class:`servo_ros.ros.launcher.LoopRun` (what ``servo-ros run``
does) and :func:`servo_ros.ros.summary.run_summary`, in its own ROS domain, with the monitor
and the recorder attached.  While a run goes on, the harness samples ``/proc/<pid>/status``
of every node process (the launcher's ``procs``) once per :data:`SAMPLE_PERIOD`: VmRSS for
the growth over the run and VmHWM, whose last reading is the node's peak RSS.
"""

from __future__ import annotations

import contextlib
import json
import shutil
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from servo_ros.errors import ConfigError, TransportError
from servo_ros.interface import CLOCK, COMMAND, CONTROLLER_STATE, JOINT_STATES, LYAPUNOV, resolve
from tools.bench.floor import period_errors_us
from tools.bench.system import BusyLoad, Sampler

__all__ = [
    'SAMPLE_PERIOD',
    'bag_read_speed',
    'check_speed',
    'lockstep',
    'realtime',
]

SCENARIO = 'large_step'
SAMPLE_PERIOD = 0.5
"""Memory sampling period during a real-time run [s] (wall)."""
LOCKSTEP_SAMPLE_PERIOD = 0.1
"""... and during a lockstep run (short runs: CPU time per step is taken from the samples)."""


@contextlib.contextmanager
def _workdir(keep: Path | None) -> Iterator[Path]:
    d = Path(tempfile.mkdtemp(prefix='servo_ros_bench_')) if keep is None else keep
    d.mkdir(parents=True, exist_ok=True)
    try:
        yield d
    finally:
        if keep is None:
            shutil.rmtree(d, ignore_errors=True)


def _run(
    *,
    duration: float,
    realtime: bool,
    composed: bool,
    bag: Path | None,
    run_dir: Path,
    pin_cpus: bool = True,
    rt_priority: int | None = None,
    foxglove: int | None = None,
    before_start: Callable[[Any], None] | None = None,
) -> tuple[dict[str, Any], Any, Sampler, float]:
    """One launcher run; returns the run summary, the LoopRun, the memory sampler and wall.

    ``foxglove``: also the bridge on that port; ``before_start(lr)`` runs once the nodes are
    up, before the plant is started.
    """
    from servo_ros.ros.launcher import LoopRun
    from servo_ros.ros.run_options import RunOptions
    from servo_ros.ros.summary import run_summary

    opts = RunOptions(
        scenario=SCENARIO,
        duration=duration,
        realtime=realtime,
        composed=composed,
        bag=bag,
        run_dir=run_dir,
        pin_cpus=pin_cpus,
        rt_priority=rt_priority,
        foxglove=foxglove,
    )
    lr = LoopRun(opts)
    mem = Sampler()
    t0 = time.monotonic()
    period = SAMPLE_PERIOD if realtime else LOCKSTEP_SAMPLE_PERIOD
    with lr:
        if before_start is not None:
            before_start(lr)
        lr.wait_ready()
        t_run = time.monotonic()
        limit = t_run + max(120.0, 20.0 * duration)  # lockstep may run slower than real time
        pids = {n: p.pid for n, p in lr.procs.items()}
        mem.sample(pids)
        while not lr.wait_done(timeout=period):
            mem.sample(pids)
            if time.monotonic() > limit:
                msg = f'the loop did not finish {duration:g} s within {limit - t_run:.0f} s'
                raise TransportError(msg)
        mem.sample(pids)  # the end reading: a run shorter than one period has only these two
        t_done = time.monotonic()
    out = run_summary(lr)
    out['startup_s'] = t_run - t0
    out['cpu_s'] = mem.cpu_between(t_run, t_done)
    return out, lr, mem, time.monotonic() - t0


def _per_step(cpu_s: dict[str, float], steps: int) -> dict[str, float]:
    """CPU microseconds per step of each process (sampled while the plant ran)."""
    if steps <= 0:
        return {}
    out = {n: 1e6 * c / steps for n, c in cpu_s.items()}
    out['total'] = sum(out.values())
    return out


def _scheduling(lr: Any) -> dict[str, Any]:
    """Policy, priority and CPUs of each node process, from the node summaries."""
    out: dict[str, Any] = {}
    for n, summ in lr.summaries().items():
        p = summ.get('process') or {}
        out[n] = {k: p.get(k) for k in ('policy', 'priority', 'cpus')}
    return out


def _published(summaries: dict[str, Any], steps: int, *, lockstep: bool) -> dict[str, int]:
    """How many messages the loop sent on each per-sample topic (from the node summaries)."""

    def counter(node: str, key: str) -> int:
        return int(summaries.get(node, {}).get('counters', {}).get(key, steps))

    out = {
        resolve(JOINT_STATES): steps,
        resolve(COMMAND): counter('controller', 'commands'),
        resolve(CONTROLLER_STATE): counter('controller', 'commands'),
        resolve(LYAPUNOV): counter('monitor', 'samples'),
    }
    if lockstep:
        out[resolve(CLOCK)] = steps
    return out


def _recorder_figures(lr: Any, steps: int, wall: float, *, lockstep: bool) -> dict[str, Any]:
    summaries = lr.summaries()
    rec = summaries.get('recorder')
    if rec is None:
        return {'recorder': 'not available: the recorder left no summary'}
    counts = rec.get('messages', {})
    sent = _published(summaries, steps, lockstep=lockstep)
    lost = {t: max(0, n - int(counts.get(t, 0))) for t, n in sent.items()}
    total = int(rec.get('message_count', 0))
    return {
        'recorder_messages': total,
        'recorder_msgs_per_s': total / wall if wall > 0 else None,
        'recorder_lost_messages': sum(lost.values()),
        'recorder_lost_by_topic': {t: n for t, n in lost.items() if n},
        'recorder_messages_by_topic': counts,
        'recorder_error': rec.get('error') or None,
    }


def _health(out: dict[str, Any]) -> dict[str, Any]:
    keys = ('alarms', 'warnings', 'matches_simulate', 'simulate_max_abs_diff_rad', 'domain_id')
    return {k: out[k] for k in keys if k in out}


def lockstep(
    *,
    steps: int,
    composed: bool,
    record: bool = True,
    keep: Path | None = None,
    pin_cpus: bool = True,
) -> dict[str, Any]:
    """The loop in lockstep for ``steps`` samples (monitor and recorder on).

    Returns ``steps_per_s`` (the plant's steps over its wall time from start to finish),
    the recorder throughput and losses, peak RSS per process [MB], the node health and
    whether the trajectory equals ``simulate``.  With ``keep`` the run directory and the
    bag are kept there (``bag/``), else removed.
    """
    from servo_ros.core.config import load_scenario

    if steps < 1:
        msg = f'parameter {"steps"!r} = {steps} is out of range: must be >= 1'
        raise ConfigError(msg)
    from servo_ros.ros.run_options import recorder_available

    h = load_scenario(SCENARIO).loop.sample_period
    with _workdir(keep) as d:
        bag = d / 'bag' if record and recorder_available() else None
        out, lr, mem, total = _run(
            duration=steps * h,
            realtime=False,
            composed=composed,
            bag=bag,
            run_dir=d / 'run',
            pin_cpus=pin_cpus,
        )
        res: dict[str, Any] = {
            'layout': 'composed' if composed else 'multiprocess',
            'processes': sorted(lr.procs),
            'steps': out['steps'],
            'steps_per_s': out['steps_per_s'],
            'wall_s': out['wall_s'],
            'real_time_factor': out['real_time_factor'],
            'startup_s': out['startup_s'],
            'total_s': total,
            'peak_rss_mb': mem.peak_mb(),
            'cpu_us_per_step': _per_step(out['cpu_s'], out['steps']),
            **_health(out),
        }
        if bag is None:
            res['recorder'] = 'not available: recorder node missing' if record else 'off'
        else:
            res.update(_recorder_figures(lr, out['steps'], out['wall_s'], lockstep=True))
            res['bag'] = str(bag)
    return res


def realtime(
    *,
    duration: float,
    load: bool,
    keep: Path | None = None,
    rt_priority: int | None = None,
    pin_cpus: bool = True,
) -> dict[str, Any]:
    """The loop at wall pace (1/h) for ``duration`` [s] with the recorder, idle or loaded.

    ``load``: one busy-looping process pinned to the last CPU for the whole run.  Returns
    period error (``|period - h|``) p50/p99/max and command latency p50/p99/max [us], missed
    and late steps as the plant counts them, peak RSS and RSS growth per node.
    """
    from servo_ros.ros.run_options import recorder_available

    with _workdir(keep) as d:
        bag = d / 'bag' if recorder_available() else None
        busy = BusyLoad() if load else contextlib.nullcontext()
        with busy:
            out, lr, mem, total = _run(
                duration=duration,
                realtime=True,
                composed=False,
                bag=bag,
                run_dir=d / 'run',
                pin_cpus=pin_cpus,
                rt_priority=rt_priority,
            )
        rt = out.get('realtime') or {}

        def us(key: str) -> float | None:
            v = rt.get(key)
            return None if v is None else 1e6 * float(v)

        res: dict[str, Any] = {
            'load': f'busy process on CPU {busy.cpu}' if isinstance(busy, BusyLoad) else 'idle',
            'duration_s': duration,
            'steps': out['steps'],
            'p50_period_error_us': us('jitter_p50_s'),
            'p99_period_error_us': us('jitter_p99_s'),
            'max_period_error_us': us('jitter_max_s'),
            'p50_latency_us': us('latency_p50_s'),
            'p99_latency_us': us('latency_p99_s'),
            'max_latency_us': us('latency_max_s'),
            'period_mean_us': us('period_mean_s'),
            'missed_steps': rt.get('missed_steps'),
            'late_steps': rt.get('late_steps'),
            'startup_s': out['startup_s'],
            'total_s': total,
            'peak_rss_mb': mem.peak_mb(),
            'memory_growth': mem.growth(skip=min(10.0, 0.25 * duration)),
            'cpu_us_per_step': _per_step(out['cpu_s'], out['steps']),
            'rt_priority': rt_priority,
            'scheduling': _scheduling(lr),
            **_health(out),
        }
        if bag is not None:
            res.update(_recorder_figures(lr, out['steps'], out['wall_s'], lockstep=False))
        npz = d / 'run' / 'plant_realtime.npz'
        if npz.exists():  # each step's period error, for the floor comparison
            from servo_ros.core.config import load_scenario

            h = load_scenario(SCENARIO).loop.sample_period
            with np.load(npz) as z:
                res['period_errors_us'] = period_errors_us(z['step_s'], h)
    return res


def bag_read_speed(bag: Path) -> dict[str, Any]:
    """Raw read of every message of ``bag`` with :class:`servo_ros.bag.BagReader`."""
    from servo_ros.bag import BagReader

    t0 = time.perf_counter()
    n = 0
    nbytes = 0
    with BagReader(bag) as r:
        for m in r.messages():
            n += 1
            nbytes += len(m.data)
    dt = time.perf_counter() - t0
    return {
        'messages': n,
        'bytes': nbytes,
        'read_s': dt,
        's_per_million_messages': dt / n * 1e6 if n else None,
    }


def check_speed(bag: Path) -> dict[str, Any]:
    """``servo-ros check <bag> --json`` wall time per million messages.

    Times what the command does (:func:`~servo_ros.offline.record.load_run`,
    :func:`~servo_ros.offline.checks.run_checks` and the JSON text) in this process, after
    importing it once, so that interpreter start-up and imports are not counted.
    """
    from servo_ros.offline.checks import run_checks
    from servo_ros.offline.record import load_run

    n = bag_read_speed(bag)['messages']
    t0 = time.perf_counter()
    report = run_checks(load_run(bag))
    json.dumps(report.to_dict(), default=str)
    dt = time.perf_counter() - t0
    rc = 0 if report.passed else 1  # the command's exit status
    verdict: Any = report.passed
    return {
        'messages': n,
        'check_s': dt,
        'check_exit_status': rc,
        'check_passed': verdict,
        's_per_million_messages': dt / n * 1e6 if n else None,
    }
