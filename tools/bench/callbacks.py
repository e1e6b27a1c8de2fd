"""Per-callback CPU split of the composed lockstep loop [us per plant step].

``python -m tools.bench.callbacks [--steps N] [--no-bag] [--profiler pyspy|cprofile]
[--rate HZ] [--json]`` runs ``servo-ros run --composed`` (with ``--bag``: the recorder in
the container) through :class:`~servo_ros.ros.launcher.LoopRun`, with the container process
under a profiler, and splits the time of its spin loop (``spin_nodes``: the run, not the
imports, the set-up or the final drain) over the callbacks that did it.

``pyspy`` (default when ``py-spy`` is on ``PATH`` or in ``$PY_SPY``): sampling, the process
runs nearly at full speed; each sample goes to the innermost of the :data:`BUCKETS` on its
stack (``other``: the spin loop's own work, the executor, ``poll``, diagnostics).
``cprofile``: deterministic, inflated by the profiler (a Python call costs several times as
much); each bucket is the cumulative time of its functions, the clock's without the
reference's ``on_clock`` it calls (functions of one name in one file, e.g. two classes'
``write``: the largest, the outer of nested calls).  The split is also given scaled
to the container's main-thread CPU time per step (``schedstat``), which the profile's
wall-clock samples overstate on a loaded machine.

Both also give a few figures that cut across the buckets (:data:`INCLUSIVE`: the DDS
publishes, the numeric steps, the bag writer).  Not a timed test: a diagnosis tool.
"""

from __future__ import annotations

import argparse
import cProfile
import json
import os
import pstats
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

__all__ = ['BUCKETS', 'INCLUSIVE', 'main', 'profile_composed']

BUCKETS: tuple[tuple[str, str, str], ...] = (
    # (bucket, file suffix, function name); the innermost match on a stack wins
    ('bus', 'ros/bus.py', 'run'),
    ('clock', 'ros/node.py', '_on_clock_data'),
    ('clock', 'ros/bus.py', 'on_clock'),
    ('clock', 'ros/clockwatch.py', 'ClockGroup.feed'),
    ('plant', 'nodes/plant.py', '_on_command'),
    ('controller', 'nodes/controller.py', '_on_state'),
    ('controller', 'nodes/controller.py', '_on_ref'),
    ('reference', 'nodes/reference.py', 'on_clock'),
    ('reference', 'nodes/reference.py', '_on_state'),
    ('monitor', 'nodes/monitor.py', '_on_state'),
    ('monitor', 'nodes/monitor.py', 'poll'),  # a batch flushed after FLUSH_AFTER
    ('recorder', 'nodes/recorder.py', '_record_local'),
    ('recorder', 'nodes/recorder.py', '_record'),
    ('recorder', 'nodes/recorder.py', 'poll'),
)
INCLUSIVE: tuple[tuple[str, str, str], ...] = (
    ('dds publish', '', 'publish_raw'),
    ('Controller.step', 'core/controller.py', 'step_values'),
    ('Plant.step', 'core/plant.py', 'step'),
    ('BagWriter.write', 'bag/writer.py', 'write'),
    ('set clocks', '', 'set_ros_time_override'),
)
SPIN = ('ros/spinning.py', 'spin_nodes')


def _spawn_profiled(lr: Any, wrap: list[str]) -> None:
    """Replace ``lr.spawn`` for the container by one that runs it under ``wrap``."""
    from servo_ros.ros.spawn import spawn

    plain = lr.spawn

    def spawn_container(name: str) -> Any:
        if name != 'container':
            return plain(name)
        nodes = ','.join(lr.node_names)
        cmd = [*wrap, '-m', 'servo_ros.ros.container', '--nodes', nodes, '--sim-time']
        log = (lr.run_dir / 'container.log').open('ab')
        p = spawn([*cmd, *lr.ros_args(name)], lr.env(), stdout=log, stderr=subprocess.STDOUT)
        log.close()
        lr.procs[name] = p
        return p

    lr.spawn = spawn_container


def _match(frame: str, rules: Sequence[tuple[str, str, str]]) -> str | None:
    """The bucket of a py-spy frame ``'func (path:line)'`` (None: none)."""
    func, _, where = frame.partition(' (')
    path = where.rsplit(':', 1)[0]
    name = func.rsplit('.', 1)[-1]
    for bucket, suffix, fn in rules:
        if (name == fn or func == fn) and path.endswith(suffix):
            return bucket
    return None


def _split_pyspy(raw: Path, rate: float, steps: int) -> dict[str, Any]:
    buckets: dict[str, float] = {}
    incl: dict[str, float] = {}
    total = 0
    for line in raw.read_text().splitlines():
        stack, _, n_s = line.rpartition(' ')
        if not stack or not n_s.isdigit():
            continue
        frames = stack.split(';')
        if not any(_match(f, [('spin', *SPIN)]) for f in frames):
            continue
        n = int(n_s)
        total += n
        bucket = 'other'
        for f in frames:  # outermost first
            b = _match(f, BUCKETS)
            if b is not None:
                bucket = b
        buckets[bucket] = buckets.get(bucket, 0) + n
        for name in {_match(f, INCLUSIVE) for f in frames} - {None}:
            assert name is not None
            incl[name] = incl.get(name, 0) + n
    us = 1e6 / rate / max(1, steps)
    return {
        'samples': total,
        'total_us_per_step': total * us,
        'callbacks_us_per_step': {k: v * us for k, v in sorted(buckets.items())},
        'inclusive_us_per_step': {k: v * us for k, v in sorted(incl.items())},
    }


def _split_cprofile(stats_file: Path, steps: int) -> dict[str, Any]:
    st: Any = pstats.Stats(str(stats_file))
    cum: dict[tuple[str, str, str], float] = {}
    for (path, _line, fn), (_cc, _nc, _tt, ct, _callers) in st.stats.items():
        for rules in (BUCKETS, INCLUSIVE, (('spin', *SPIN),)):
            for bucket, suffix, name in rules:
                short = name.rsplit('.', 1)[-1]
                builtin = path == '~' and fn.rstrip('>').endswith('.' + short)  # C function
                if builtin or (fn == short and suffix and path.endswith(suffix)):
                    key = (bucket, suffix, name)  # several of one name: nested, the outer
                    cum[key] = max(cum.get(key, 0.0), ct)
    us = 1e6 / max(1, steps)

    def total(rules: Sequence[tuple[str, str, str]]) -> dict[str, float]:
        out: dict[str, float] = {}
        for r in rules:
            out[r[0]] = out.get(r[0], 0.0) + cum.get(r, 0.0) * us
        return out

    buckets = total(BUCKETS)
    buckets.pop('bus', None)  # every callback runs inside bus.run: not its own
    ref_clock = cum.get(('reference', 'nodes/reference.py', 'on_clock'), 0.0) * us
    buckets['clock'] = buckets.get('clock', 0.0) - ref_clock
    spin = cum.get(('spin', *SPIN), 0.0) * us
    buckets['other'] = spin - sum(buckets.values())
    return {
        'total_us_per_step': spin,
        'callbacks_us_per_step': dict(sorted(buckets.items())),
        'inclusive_us_per_step': total(INCLUSIVE),
    }


def profile_composed(
    *,
    steps: int,
    bag: bool = True,
    profiler: str = 'pyspy',
    rate: float = 250.0,
    keep: Path | None = None,
) -> dict[str, Any]:
    """One composed lockstep run of ``steps`` samples, profiled; the split [us/step].

    ``keep``: the run directory, the bag and the profile stay there (else in a temporary
    directory, removed).
    """
    if keep is not None:
        keep.mkdir(parents=True, exist_ok=True)
        return _profile(keep, steps=steps, bag=bag, profiler=profiler, rate=rate)
    with tempfile.TemporaryDirectory(prefix='servo_ros_prof_') as d:
        return _profile(Path(d), steps=steps, bag=bag, profiler=profiler, rate=rate)


def _profile(work: Path, *, steps: int, bag: bool, profiler: str, rate: float) -> dict[str, Any]:
    from servo_ros.core.config import load_scenario
    from servo_ros.ros.launcher import LoopRun
    from servo_ros.ros.run_options import RunOptions
    from servo_ros.ros.summary import run_summary

    out_file = work / ('container.pyspy' if profiler == 'pyspy' else 'container.pstats')
    if profiler == 'pyspy':
        spy = os.environ.get('PY_SPY') or shutil.which('py-spy')
        if not spy:
            msg = 'py-spy not found (PATH or $PY_SPY); pip install py-spy, or --profiler cprofile'
            raise SystemExit(msg)
        wrap = [spy, 'record', '-r', f'{rate:g}', '-f', 'raw', '-o', str(out_file), '--']
        wrap.append(sys.executable)
    else:
        wrap = [sys.executable, '-m', 'tools.bench.callbacks', '--child', str(out_file), '--']
    h = load_scenario('large_step').loop.sample_period
    shutil.rmtree(work / 'bag', ignore_errors=True)
    opts = RunOptions(
        scenario='large_step',
        duration=steps * h,
        composed=True,
        bag=work / 'bag' if bag else None,
        run_dir=work / 'run',
    )
    lr = LoopRun(opts)
    _spawn_profiled(lr, wrap)
    with lr:
        lr.wait_ready()
        pid = _container_pid(lr.procs['container'].pid, profiler)
        cpu0 = _thread_cpu_ns(pid)
        while not lr.wait_done(timeout=0.5):
            pass
        cpu1 = _thread_cpu_ns(pid)
        lr.procs['container'].wait(timeout=60)
    summary = run_summary(lr)
    n = int(summary['steps'])
    if profiler == 'pyspy':
        split = _split_pyspy(out_file, rate, n)
    else:
        split = _split_cprofile(out_file, n)
    main_us = 1e-3 * (cpu1 - cpu0) / max(1, n)
    scale = main_us / split['total_us_per_step'] if split['total_us_per_step'] else 0.0
    return {
        'profiler': profiler,
        'bag': bag,
        'steps': n,
        'steps_per_s_profiled': summary['steps_per_s'],
        'matches_simulate': summary.get('matches_simulate'),
        'loadavg': Path('/proc/loadavg').read_text().split()[:3],
        'main_thread_cpu_us_per_step': main_us,
        **split,
        'callbacks_cpu_us_per_step': {
            k: v * scale for k, v in split['callbacks_us_per_step'].items()
        },
    }


def _container_pid(pid: int, profiler: str) -> int:
    """The container's pid: the profiled child of py-spy, or the process itself."""
    if profiler != 'pyspy':
        return pid
    kids = Path(f'/proc/{pid}/task/{pid}/children').read_text().split()
    return int(kids[0]) if kids else pid


def _thread_cpu_ns(pid: int) -> int:
    """CPU time [ns] of the main thread of ``pid`` so far (``schedstat``); 0 if gone."""
    try:
        return int(Path(f'/proc/{pid}/task/{pid}/schedstat').read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return 0


def _child(out: str, argv: list[str]) -> int:
    """Run the container (``-m servo_ros.ros.container ...``) under cProfile."""
    from servo_ros.ros import container

    args = argv[2:] if argv[:2] == ['-m', 'servo_ros.ros.container'] else argv
    sys.argv = ['container', *args]
    prof = cProfile.Profile()
    try:
        rc: int = prof.runcall(container.main, args)
    finally:
        prof.dump_stats(out)
    return rc


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; prints the split (``--json``: as JSON)."""
    args = list(sys.argv[1:] if argv is None else argv)
    if args[:1] == ['--child']:
        return _child(args[1], args[3:])
    ap = argparse.ArgumentParser(prog='python -m tools.bench.callbacks')
    ap.add_argument('--steps', type=int, default=50_000)
    ap.add_argument('--no-bag', action='store_true', help='no recorder')
    ap.add_argument('--profiler', choices=('pyspy', 'cprofile'), default='pyspy')
    ap.add_argument('--rate', type=float, default=250.0, help='py-spy samples per second')
    ap.add_argument('--keep', type=Path, help='keep the run directory, bag and profile here')
    ap.add_argument('--json', action='store_true')
    o = ap.parse_args(args)
    res = profile_composed(
        steps=o.steps, bag=not o.no_bag, profiler=o.profiler, rate=o.rate, keep=o.keep
    )
    if o.json:
        print(json.dumps(res, indent=2))
        return 0
    print(
        f'{res["profiler"]}: {res["steps"]} steps, bag {res["bag"]}, '
        f'{res["steps_per_s_profiled"]:.0f} steps/s under the profiler, '
        f'matches simulate: {res["matches_simulate"]}, load {" ".join(res["loadavg"])}'
    )
    print(
        f'  spin loop total        {res["total_us_per_step"]:7.1f} us/step (profile), main '
        f'thread CPU {res["main_thread_cpu_us_per_step"]:.1f} us/step: split [profile, CPU]'
    )
    cpu = res['callbacks_cpu_us_per_step']
    for k, v in sorted(res['callbacks_us_per_step'].items(), key=lambda kv: -kv[1]):
        print(f'  {k:22s} {v:7.1f} {cpu[k]:7.1f}')
    print('  across the callbacks:')
    for k, v in res['inclusive_us_per_step'].items():
        print(f'  {k:22s} {v:7.1f}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
