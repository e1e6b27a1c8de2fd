"""Run every benchmark once on this machine and put the figures side by side.

:func:`run_benchmarks` runs the selected benchmarks in a fixed order (the transport limit
first), each guarded: a benchmark that cannot run is reported as ``None`` with a note
``'not available: <reason>'``, never with a made-up number.
:func:`tools.bench.summary.summarize` turns the raw results into the flat figures of
``make bench ARGS=--json`` (the keys of issue 5), the ratios and the targets with pass/fail.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

from servo_ros.errors import ConfigError, check_int_range, check_positive

__all__ = ['BENCHMARKS', 'Sizes', 'run_benchmarks']

BENCHMARKS = (
    'pingpong',
    'core',
    'batch',
    'field',
    'lockstep',
    'skeleton',
    'composed',
    'realtime',
    'realtime_loaded',
    'realtime_no_fifo',
    'realtime_loaded_no_fifo',
    'realtime_loaded_unpinned',
    'check',
    'bridge',
    'robust',
)
"""Benchmark names in run order (``--only`` takes a comma-separated subset)."""

REFERENCE_EXECUTOR_COUNT = 5000
"""Round trips of the reference ping-pongs (other executor, listeners), at most."""
REFERENCE_LISTENERS = 2
"""Passive reader processes of the reference ping-pong (the loop's monitor and recorder)."""
RT_PRIORITY = 50
"""``SCHED_FIFO`` priority of the real-time runs (``--rt-priority``), where it is allowed."""
FLOOR_FRACTION = 1.0 / 3.0
"""The bare timing loop (:func:`tools.bench.floor.timing_floor`) of each real-time
benchmark lasts this part of the loop's run."""
NO_FIFO_FRACTION = 1.0 / 3.0
"""The real-time runs without ``SCHED_FIFO`` or without pinning (for reference) last this
part of the others."""


@dataclass(frozen=True)
class Sizes:
    """How much every benchmark does.

    Attributes
    ----------
    pingpong_count, pingpong_warmup : int
        Timed and untimed round trips.
    lockstep_steps : int
        Steps of each lockstep run (multi-process and composed).
    simulate_repeats : int
        Runs of the offline ``simulate`` (the median counts).
    batch_m, batch_duration, ivp_sample : int, float [s], int
        Batch size and horizon of the sampled comparison, trajectories given to solve_ivp.
    field_m, field_duration, field_sample : int, float [s], int
        The same for the continuous-field comparison.
    realtime_duration : float
        Wall length of each real-time run [s].
    """

    pingpong_count: int = 20_000
    pingpong_warmup: int = 500
    lockstep_steps: int = 20_000
    simulate_repeats: int = 5
    batch_m: int = 100_000
    batch_duration: float = 3.0
    ivp_sample: int = 20
    field_m: int = 10_000
    field_duration: float = 3.0
    field_sample: int = 10
    realtime_duration: float = 60.0

    def __post_init__(self) -> None:
        check_int_range('pingpong_count', self.pingpong_count, 1, 10_000_000)
        check_int_range('pingpong_warmup', self.pingpong_warmup, 1, 1_000_000)
        check_int_range('lockstep_steps', self.lockstep_steps, 1, 100_000_000)
        check_int_range('simulate_repeats', self.simulate_repeats, 1, 1000)
        check_int_range('batch_m', self.batch_m, 1, 10_000_000)
        check_int_range('ivp_sample', self.ivp_sample, 1, self.batch_m)
        check_int_range('field_m', self.field_m, 1, 10_000_000)
        check_int_range('field_sample', self.field_sample, 1, self.field_m)
        check_positive('batch_duration', self.batch_duration)
        check_positive('field_duration', self.field_duration)
        check_positive('realtime_duration', self.realtime_duration)

    @classmethod
    def quick(cls) -> Sizes:
        """Small sizes: the whole harness in well under two minutes."""
        return cls(
            pingpong_count=2000,
            pingpong_warmup=200,
            lockstep_steps=2000,
            simulate_repeats=3,
            batch_m=2000,
            batch_duration=0.5,
            ivp_sample=5,
            field_m=500,
            field_duration=0.5,
            field_sample=3,
            realtime_duration=5.0,
        )

    def override(self, values: Mapping[str, object]) -> Sizes:
        """A copy with the given fields replaced (``None`` values are ignored)."""
        known = set(asdict(self))
        bad = sorted(set(values) - known)
        if bad:
            msg = f'unknown size(s) {", ".join(bad)} (known: {", ".join(sorted(known))})'
            raise ConfigError(msg)
        return replace(self, **{k: v for k, v in values.items() if v is not None})  # type: ignore[arg-type]


Progress = Callable[[str], None]


class _Context:
    """What the benchmarks of one harness run share: sizes, a scratch dir, the bag."""

    def __init__(self, sizes: Sizes, scratch: Path) -> None:
        self.sizes = sizes
        self.scratch = scratch
        self.bag: Path | None = None


def loop_cpus() -> tuple[int, ...] | None:
    """The CPU(s) of the loop's round trip (plant and controller) in the launcher's layout."""
    from servo_ros.ros.run_options import cpu_layout

    return cpu_layout(('plant', 'controller'), sorted(os.sched_getaffinity(0))).get('plant')


def _pingpong(ctx: _Context) -> dict[str, Any]:
    """The limit (the loop's way: CDR bytes, both ends on the round trip's CPU) and variants."""
    from tools.bench.pingpong import run_pingpong

    s = ctx.sizes
    pin = loop_cpus()
    w = s.pingpong_warmup
    out: dict[str, Any] = {
        'multiprocess': run_pingpong(count=s.pingpong_count, warmup=w, raw=True, cpus=pin),
        'inprocess': run_pingpong(count=s.pingpong_count, warmup=w, inprocess=True, raw=True),
    }
    n_ref = min(s.pingpong_count, REFERENCE_EXECUTOR_COUNT)
    out['multiprocess_typed'] = run_pingpong(count=n_ref, warmup=w, raw=False)
    if pin:
        out['multiprocess_unpinned'] = run_pingpong(count=n_ref, warmup=w, raw=True)
    out['multiprocess_single_executor'] = run_pingpong(
        count=n_ref, warmup=w, executor='single', raw=True, cpus=pin
    )
    out['multiprocess_listeners'] = run_pingpong(
        count=n_ref, warmup=w, listeners=REFERENCE_LISTENERS, raw=True, cpus=pin
    )
    return out


def _core(ctx: _Context) -> dict[str, Any]:
    from tools.bench.core_bench import simulate_speed

    return simulate_speed(repeats=ctx.sizes.simulate_repeats)


def _batch(ctx: _Context) -> dict[str, Any]:
    from tools.bench.core_bench import batch_vs_solve_ivp

    s = ctx.sizes
    return batch_vs_solve_ivp(m=s.batch_m, duration=s.batch_duration, sample=s.ivp_sample)


def _field(ctx: _Context) -> dict[str, Any]:
    from tools.bench.core_bench import field_vs_solve_ivp

    s = ctx.sizes
    return field_vs_solve_ivp(m=s.field_m, duration=s.field_duration, sample=s.field_sample)


def _lockstep(ctx: _Context, *, composed: bool) -> dict[str, Any]:
    """One process per node (monitor and recorder on), or composed: the loop nodes in the
    container, then all five, the recorder in the container too (``out['recording']``)."""
    from tools.bench.loop_bench import lockstep

    steps = ctx.sizes.lockstep_steps
    if composed:
        out = lockstep(steps=steps, composed=True, record=False, keep=ctx.scratch / 'composed')
        rec = lockstep(steps=steps, composed=True, keep=ctx.scratch / 'composed_recording')
        out['recording'] = rec
    else:
        out = rec = lockstep(steps=steps, composed=False, keep=ctx.scratch / 'lockstep')
    if ctx.bag is None and rec.get('bag'):
        ctx.bag = Path(rec['bag'])
    return out


def _skeleton(ctx: _Context) -> dict[str, Any]:
    """The loop's graph with no work (:mod:`tools.bench.skeleton`), as many steps as lockstep."""
    from tools.bench.skeleton import run_skeleton

    return run_skeleton(steps=ctx.sizes.lockstep_steps)


def fifo_allowed(priority: int = RT_PRIORITY) -> bool:
    """Whether a process of this user may switch to ``SCHED_FIFO`` at ``priority``."""
    code = f'import os; os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param({priority}))'
    try:
        p = subprocess.run([sys.executable, '-c', code], capture_output=True, timeout=30)
    except (OSError, subprocess.SubprocessError):
        return False
    return p.returncode == 0


def _realtime(ctx: _Context, *, load: bool, fifo: bool = True, pin: bool = True) -> dict[str, Any]:
    from tools.bench.floor import against_floor, timing_floor
    from tools.bench.loop_bench import realtime
    from tools.bench.system import BusyLoad

    prio = RT_PRIORITY if fifo and fifo_allowed() else None
    full = fifo and pin
    duration = ctx.sizes.realtime_duration * (1.0 if full else NO_FIFO_FRACTION)
    cpu = (loop_cpus() or (0,))[0]
    busy = BusyLoad() if load else contextlib.nullcontext()
    with busy:  # the machine alone, in the same condition, first
        floor = timing_floor(duration=duration * FLOOR_FRACTION, cpu=cpu, rt_priority=prio)
    out = realtime(duration=duration, load=load, rt_priority=prio, pin_cpus=pin)
    err = out.pop('period_errors_us', None)
    if err is not None:
        out['against_floor'] = against_floor(
            err,
            loop_duration=duration,
            missed=int(out.get('missed_steps') or 0),
            latency_p50_us=out.get('p50_latency_us'),
            floor=floor,
        )
    floor.pop('stalls_us', None)
    out['timing_floor'] = floor
    if fifo and prio is None:
        out['rt_note'] = 'SCHED_FIFO not allowed here: ordinary scheduling'
    return out


def _check(ctx: _Context) -> dict[str, Any]:
    from tools.bench.loop_bench import bag_read_speed, check_speed, lockstep

    if ctx.bag is None:  # record one
        keep = ctx.scratch / 'check'
        out = lockstep(steps=ctx.sizes.lockstep_steps, composed=False, keep=keep)
        if not out.get('bag'):
            msg = f'no bag to check (recorder: {out.get("recorder")})'
            raise ConfigError(msg)
        ctx.bag = Path(out['bag'])
    res: dict[str, Any] = {'bag_read': bag_read_speed(ctx.bag)}
    try:
        res['check'] = check_speed(ctx.bag)
    except Exception as exc:
        res['check'] = None
        res['check_note'] = f'not available: {exc}'
    return res


def _bridge(ctx: _Context) -> dict[str, Any]:
    from tools.bench.bridge_bench import bridge_cost

    return bridge_cost(steps=ctx.sizes.lockstep_steps, scratch=ctx.scratch)


def _robust(ctx: _Context) -> dict[str, Any]:
    from tools.bench.robust_bench import robust_bench

    s = ctx.sizes  # (parameter set, initial condition) trajectories: a tenth of the batch
    return robust_bench(trajectories=max(1, s.batch_m // 10), duration=s.batch_duration)


_RUNNERS: dict[str, Callable[[_Context], dict[str, Any]]] = {
    'pingpong': _pingpong,
    'core': _core,
    'batch': _batch,
    'field': _field,
    'lockstep': lambda c: _lockstep(c, composed=False),
    'skeleton': _skeleton,
    'composed': lambda c: _lockstep(c, composed=True),
    'realtime': lambda c: _realtime(c, load=False),
    'realtime_loaded': lambda c: _realtime(c, load=True),
    'realtime_no_fifo': lambda c: _realtime(c, load=False, fifo=False),
    'realtime_loaded_no_fifo': lambda c: _realtime(c, load=True, fifo=False),
    'realtime_loaded_unpinned': lambda c: _realtime(c, load=True, fifo=False, pin=False),
    'check': _check,
    'bridge': _bridge,
    'robust': _robust,
}


def parse_only(text: str | None) -> tuple[str, ...]:
    """``'core,batch'`` -> the names in run order (ConfigError for an unknown one)."""
    if not text:
        return BENCHMARKS
    names = [n.strip() for n in text.split(',') if n.strip()]
    bad = [n for n in names if n not in BENCHMARKS]
    if bad or not names:
        msg = f'--only {text!r}: unknown benchmark(s) {bad} (known: {", ".join(BENCHMARKS)})'
        raise ConfigError(msg)
    return tuple(n for n in BENCHMARKS if n in names)


def run_benchmarks(
    sizes: Sizes, *, only: Sequence[str] = BENCHMARKS, progress: Progress | None = None
) -> dict[str, Any]:
    """Run the benchmarks ``only`` (in :data:`BENCHMARKS` order); raw results and notes.

    Returns ``{'details': {name: dict or None}, 'notes': {name: str}, 'elapsed_s': {...}}``.
    """
    details: dict[str, Any] = {}
    notes: dict[str, str] = {}
    elapsed: dict[str, float] = {}
    with tempfile.TemporaryDirectory(prefix='servo_ros_bench_') as tmp:
        ctx = _Context(sizes, Path(tmp))
        for name in BENCHMARKS:
            if name not in only:
                continue
            if progress is not None:
                progress(f'{name} ...')
            t0 = time.monotonic()
            try:
                details[name] = _RUNNERS[name](ctx)
            except KeyboardInterrupt:
                raise
            except Exception as exc:
                details[name] = None
                text = str(exc).strip().splitlines()[0] if str(exc).strip() else ''
                notes[name] = f'not available: {type(exc).__name__}: {text}'
            elapsed[name] = time.monotonic() - t0
            if progress is not None:
                state = 'done' if details[name] is not None else notes[name]
                progress(f'{name}: {state} ({elapsed[name]:.1f} s)')
    return {'details': details, 'notes': notes, 'elapsed_s': elapsed}
