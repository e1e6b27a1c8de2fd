"""Soak test: the loop in real time for minutes, with recorder and monitor.

``python -m tools.faults.soak [--minutes 10] [--scenario large_step] [--out DIR]
[--sample-every S] [--lockstep-samples N] [--json]`` (``make soak [MINUTES=10]``) runs the
whole loop in real time (1 kHz) with the recorder and the monitor and judges three things:

* **memory**: the resident set of every node process is sampled every ``--sample-every``
  seconds; after a warm-up (the first 10 % of the run, at least 5 s) it may grow by at most
  :data:`RSS_BOUND_MIB`, the same for every node: none keeps anything per step in RAM (the
  plant's step records and real-time statistics go to a temporary file, one block in RAM:
  ``servo_ros.ros.spill``).  The least-squares RSS slope after the warm-up is reported in
  MiB/min and, in runs of :data:`SLOPE_MIN_MINUTES` or more, may not exceed
  :data:`SLOPE_BOUND_MIB_PER_MIN` (flat memory for hours).  Only samples of the running
  loop are judged (see :func:`_memory`);
* **missed-step drift**: the plant steps on an absolute schedule ``t0 + k h``; the run must
  hold ``round(duration / h)`` steps, the least-squares period of the step times must equal
  ``h`` to :data:`PERIOD_REL_TOL`, the last step may lag the schedule by at most
  :data:`LAG_BOUND_MS`, and (runs of 10 minutes or more: tenths of at least
  :data:`RATE_WINDOW_S`) the missed-step rate of the last tenth of the run may not exceed the
  first tenth's by more than :data:`MISSED_RATE_SLACK` (no slow drift into overload);
* **the bag**: ``servo-ros check`` (``run_checks``) must pass it.

``--lockstep-samples N`` runs N samples in lockstep at full speed instead (the endurance run
of issue 13: ~20M samples in two hours, recorder on): memory is judged the same way over the
wall time, the plant must take all N steps, and the throughput of the first and the last
tenth is reported in place of the schedule drift.  In both modes ``check`` runs in a child
process (:func:`check_bag`), whose wall time and peak RSS are reported with the bag's size.

The figures go to ``<out>/soak.json`` and stdout; exit status 0 when every criterion holds,
1 otherwise, 2 for bad arguments.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    'LAG_BOUND_MS',
    'MISSED_RATE_SLACK',
    'PERIOD_REL_TOL',
    'RATE_WINDOW_S',
    'RSS_BOUND_MIB',
    'SLOPE_BOUND_MIB_PER_MIN',
    'SLOPE_MIN_MINUTES',
    'check_bag',
    'judge',
    'main',
    'soak',
]

RSS_BOUND_MIB = 16.0
"""Largest RSS growth of any node after the warm-up [MiB].

What may legitimately still grow is bounded and small: the plant's spill blocks, touched as
they fill (``StepLog`` 16384 x 40 B = 640 KiB, ``PeriodStats`` 2 x 16384 x 8 B = 256 KiB),
the recorder's open chunk (``chunk_size`` = 1 MiB), and allocator granularity (Python's
1 MiB arenas, glibc heap extensions): ~3 MiB together, independent of the run length.  The
bound is 5 times that, yet the smallest per-step leak Python can make -- one float kept in a
list, 8 B pointer + 24 B object = 32 B per step, what ``PeriodStats`` used to do -- exceeds
it in a 10-minute soak: 32 B x 530 000 steps = 16.2 MiB over the judged span (60 s warm-up
to the last-but-one 5 s sample, 590 s).  The 20 s smoke run (~14 s judged) catches only
leaks above ~1.2 kB per step."""
SLOPE_BOUND_MIB_PER_MIN = 0.02
"""Largest RSS slope of any node after the warm-up [MiB/min] (issue 13: flat for hours).

1.2 MiB per hour, 20 B per second of the loop's 1 kHz: what is left once nothing grows
with the run (the leaks it caught: the EventsExecutor's ``spin_until_future_complete``,
~140 B per drain, 0.4-0.5 MiB/min in each batched reader; mcap's list of chunk indexes,
0.03 MiB/min in the recorder)."""
SLOPE_MIN_MINUTES = 15.0
"""The slope is judged in runs at least this long [min]: in a shorter one a single step of
the allocator (a 1 MiB arena, a heap extension of a few 100 KiB) moves the fitted slope by
more than the bound (a step of s in the middle of a span T adds ~1.5 s / T)."""
RATE_WINDOW_S = 60.0
"""The missed-step trend is judged only on windows (tenths of the run) at least this long [s]:
shorter ones follow the machine's momentary load, not the loop."""
PERIOD_REL_TOL = 1e-3
"""The fitted period over >= 10^4 steps must equal h to 0.1 %: 1 us per step, far above the
clock's resolution; a schedule that slips by one missed step per second would be off by
0.1 %."""
MISSED_RATE_SLACK = 0.05
"""Missed steps per step: the last tenth of the run may exceed the first tenth by at most 5
points.  Misses come in bursts (a scheduling stall of 10-30 ms misses 10-30 steps in a row),
so two windows of 2000 steps (the 20 s smoke run) differ by a few points without any trend."""
LAG_BOUND_MS = 50.0
"""The last step may run at most this late against the absolute schedule ``t0 + k h`` [ms]:
the plant catches up after a stall (late steps, not lost ones), so the lag does not grow
with the run; 50 ms is above the longest stalls seen on the test machine (~30 ms)."""


def _sample(lr: Any, t0: float) -> dict[str, Any]:
    from tools.faults.run import rss_kib

    st = lr.status.get('plant')
    vals = st.values if st is not None else {}

    def num(key: str) -> float:
        try:
            return float(vals.get(key, 'nan'))
        except ValueError:
            return math.nan

    return {
        't': time.monotonic() - t0,
        'rss_kib': {n: rss_kib(p.pid) for n, p in lr.procs.items()},
        'steps': num('steps'),
        'missed': num('count.missed_steps'),
    }


def soak(
    minutes: float,
    out: Path,
    *,
    scenario: str = 'large_step',
    sample_every: float = 5.0,
    progress: bool = True,
    lockstep_samples: int | None = None,
) -> dict[str, Any]:
    """Run the soak; returns the raw figures (see :func:`judge` for the verdicts).

    ``lockstep_samples``: instead of ``minutes`` in real time, that many samples in
    lockstep at full speed (``minutes`` is then ignored).
    """
    from servo_ros.core.config import load_scenario
    from servo_ros.ros.launcher import LoopRun
    from servo_ros.ros.run_options import RunOptions
    from servo_ros.ros.summary import run_summary

    lockstep = lockstep_samples is not None
    h = load_scenario(scenario).loop.sample_period
    duration = lockstep_samples * h if lockstep_samples is not None else minutes * 60.0
    out.mkdir(parents=True, exist_ok=True)
    opts = RunOptions(
        scenario=scenario,
        duration=duration,
        realtime=not lockstep,
        bag=out / 'bag',
        run_dir=out / 'run',
    )
    samples: list[dict[str, Any]] = []
    t_wall = time.monotonic()
    with LoopRun(opts) as lr:
        lr.wait_ready()
        t0 = time.monotonic()
        nxt = t0
        while not lr.wait_done(max(0.0, nxt - time.monotonic())):
            samples.append(_sample(lr, t0))
            nxt += sample_every
            if progress:
                s = samples[-1]
                rss = sum(s['rss_kib'].values()) / 1024
                print(
                    f'  t = {s["t"]:7.1f} s  steps = {s["steps"]:9.0f}  missed = '
                    f'{s["missed"]:7.0f}  RSS = {rss:7.1f} MiB',
                    file=sys.stderr,
                    flush=True,
                )
    summary = run_summary(lr)
    figures: dict[str, Any] = {
        'minutes': minutes if not lockstep else (time.monotonic() - t0) / 60.0,
        'lockstep_samples': lockstep_samples,
        'scenario': scenario,
        'wall_s': time.monotonic() - t_wall,
        'samples': samples,
        'summary': summary,
        'plant': lr.summaries().get('plant', {}),
        'bag': str(out / 'bag'),
        'run_dir': str(out / 'run'),
    }
    rt = out / 'run' / 'plant_realtime.npz'
    if rt.is_file():
        with np.load(rt) as d:
            figures['step_s'] = np.asarray(d['step_s'])
    return figures


def _memory(samples: list[dict[str, Any]], duration: float, steps_per_s: float) -> dict[str, Any]:
    """RSS growth of each node over the samples after the warm-up, against :data:`RSS_BOUND_MIB`,
    and its slope [MiB/min], against :data:`SLOPE_BOUND_MIB_PER_MIN` (in long runs only).

    Judged are the samples of the running loop: not those taken once the plant reported its
    last step, nor the last sample (it may fall on the plant's end-of-run report, which reads
    the whole record back once, 16 B per step, after the loop has stopped).
    """
    warm = max(5.0, 0.1 * duration)
    slope_judged = duration >= SLOPE_MIN_MINUTES * 60.0
    target = round(duration * steps_per_s)
    post = [s for s in samples if s['t'] >= warm and not s['steps'] >= target][:-1]
    out: dict[str, Any] = {}
    if len(post) < 2:
        return {'error': f'fewer than 2 memory samples after the {warm:g} s warm-up'}
    for node in post[0]['rss_kib']:
        r = np.array([s['rss_kib'].get(node, 0) for s in post], dtype=np.float64)
        t = np.array([s['t'] for s in post])
        growth_mib = float(r[-1] - r[0]) / 1024
        slope = float(np.polyfit(t, r, 1)[0]) / 1024 * 60 if t.size > 2 else math.nan
        steps = (t[-1] - t[0]) * steps_per_s
        out[node] = {
            'rss_after_warmup_mib': float(r[0]) / 1024,
            'rss_max_mib': float(r.max()) / 1024,
            'rss_last_mib': float(r[-1]) / 1024,
            'growth_mib': growth_mib,
            'slope_mib_per_min': slope,
            'growth_bytes_per_step': growth_mib * 2**20 / steps if steps > 0 else math.nan,
            'bound': f'<= {RSS_BOUND_MIB:g} MiB',
            'slope_bound': f'<= {SLOPE_BOUND_MIB_PER_MIN:g} MiB/min',
            'slope_judged': slope_judged,
            'slope_ok': bool(not slope_judged or slope <= SLOPE_BOUND_MIB_PER_MIN),
            'ok': bool(growth_mib <= RSS_BOUND_MIB)
            and bool(not slope_judged or slope <= SLOPE_BOUND_MIB_PER_MIN),
        }
    return out


def _drift(figures: dict[str, Any], h: float) -> dict[str, Any]:
    plant = figures['plant']
    duration = figures['minutes'] * 60.0
    want = round(duration / h)
    out: dict[str, Any] = {'steps': plant.get('steps'), 'steps_target': want}
    t = figures.get('step_s')
    if t is None or t.size < 3:
        return {**out, 'ok': False, 'error': 'no step times (plant_realtime.npz)'}
    k = np.arange(t.size, dtype=np.float64)
    slope, icept = np.polyfit(k, t - t[0], 1)
    resid = (t - t[0]) - (icept + slope * k)
    lag = (t - t[0]) - k * h  # lateness against the absolute schedule [s]
    missed = np.array([s['missed'] for s in figures['samples']], dtype=np.float64)
    steps = np.array([s['steps'] for s in figures['samples']], dtype=np.float64)
    ok_rows = np.isfinite(missed) & np.isfinite(steps)
    rate_first = rate_last = math.nan
    if ok_rows.sum() >= 4:
        m, s_ = missed[ok_rows], steps[ok_rows]
        n = max(2, m.size // 10)
        d_first, d_last = s_[n - 1] - s_[0], s_[-1] - s_[-n]
        rate_first = float((m[n - 1] - m[0]) / d_first) if d_first > 0 else math.nan
        rate_last = float((m[-1] - m[-n]) / d_last) if d_last > 0 else math.nan
    period_ok = abs(slope - h) <= PERIOD_REL_TOL * h
    judged = duration / 10.0 >= RATE_WINDOW_S
    rate_ok = not judged or not (rate_last - rate_first > MISSED_RATE_SLACK)  # NaN: no data
    lag_ok = bool(lag[-1] * 1e3 <= LAG_BOUND_MS)
    out.update(
        {
            'period_fit_s': float(slope),
            'period_rel_error': float(slope / h - 1.0),
            'schedule_lag_end_ms': float(lag[-1] * 1e3),
            'schedule_lag_max_ms': float(lag.max() * 1e3),
            'fit_residual_max_ms': float(np.abs(resid).max() * 1e3),
            'missed_steps': plant.get('counters', {}).get('missed_steps', 0),
            'missed_rate_first': rate_first,
            'missed_rate_last': rate_last,
            'missed_rate_judged': judged,
            'ok': bool(plant.get('steps') == want and period_ok and rate_ok and lag_ok),
        }
    )
    return out


def _throughput(samples: list[dict[str, Any]]) -> dict[str, Any]:
    """Lockstep: steps/s over the first and the last tenth of the run (from the samples)."""
    rows = [(s['t'], s['steps']) for s in samples if math.isfinite(s['steps'])]
    if len(rows) < 4:
        return {'error': 'fewer than 4 samples with a step count'}
    t, k = np.array(rows).T
    n = max(2, t.size // 10)

    def rate(a: int, b: int) -> float:
        return float((k[b] - k[a]) / (t[b] - t[a])) if t[b] > t[a] else math.nan

    running = np.flatnonzero(k < k[-1])  # samples before the last step
    last = int(running[-1]) if running.size else t.size - 1
    return {
        'steps_per_s': rate(0, last),
        'steps_per_s_first_tenth': rate(0, n - 1),
        'steps_per_s_last_tenth': rate(max(0, last - n + 1), last),
    }


def check_bag(bag: Path) -> dict[str, Any]:
    """``servo-ros check --json`` on ``bag`` in a child process: its report, wall time [s] and
    peak RSS [MiB] (``wait4``), and the bag's size [bytes]."""
    from servo_ros.ros.spawn import spawn

    t = time.monotonic()
    cmd = [sys.executable, '-m', 'servo_ros.cli.main', 'check', '--json', str(bag)]
    with tempfile.TemporaryFile() as so, tempfile.TemporaryFile() as se:
        p = spawn(cmd, os.environ, stdout=so, stderr=se)
        _, status, usage = os.wait4(p.pid, 0)
        p.returncode = os.waitstatus_to_exitcode(status)
        so.seek(0)
        se.seek(0)
        stdout, stderr = so.read().decode(), se.read().decode()
    out: dict[str, Any] = {
        'check_s': time.monotonic() - t,
        'check_max_rss_mib': usage.ru_maxrss / 1024,
        'bag_bytes': sum(f.stat().st_size for f in bag.iterdir() if f.is_file()),
        'exit_status': p.returncode,
    }
    try:
        rep = json.loads(stdout)
    except ValueError:
        return {**out, 'passed': False, 'error': (stderr.strip() or stdout.strip())[-500:]}
    out.update(
        passed=bool(rep['passed']) and p.returncode == 0,
        samples=rep['steps'],
        checks={c['name']: f'{c["verdict"]}: {c["reason"]}' for c in rep['checks']},
    )
    return out


def judge(figures: dict[str, Any]) -> dict[str, Any]:
    """Verdicts and figures of a soak run (memory, drift or throughput, bag)."""
    from servo_ros.core.config import load_scenario

    h = load_scenario(figures['scenario']).loop.sample_period
    n_lock = figures.get('lockstep_samples')
    samples = figures['samples']
    if n_lock is None:
        duration = figures['minutes'] * 60.0
        mem = _memory(samples, duration, 1.0 / h)
        drift = _drift(figures, h)
    else:  # wall time is what the memory is judged over; the run ends after n_lock steps
        wall = samples[-1]['t'] if samples else 0.0
        mem = _memory(samples, wall, n_lock / wall if wall > 0 else 1.0 / h)
        drift = {**_throughput(samples), 'steps': figures['plant'].get('steps')}
        drift['steps_target'] = n_lock
        drift['ok'] = drift['steps'] == n_lock
    bag = check_bag(Path(figures['bag']))
    mem_ok = 'error' not in mem and all(v['ok'] for v in mem.values())
    return {
        'minutes': figures['minutes'],
        'lockstep_samples': n_lock,
        'wall_s': figures['wall_s'],
        'memory': mem,
        'drift': drift,
        'bag': bag,
        'alarms': figures['summary'].get('alarms', []),
        'warnings': figures['summary'].get('warnings', []),
        'realtime': figures['summary'].get('realtime', {}),
        'passed': bool(mem_ok and drift['ok'] and bag['passed']),
        'verdicts': {'memory': mem_ok, 'drift': bool(drift['ok']), 'bag': bool(bag['passed'])},
    }


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m tools.faults.soak`` (see the module docstring)."""
    ap = argparse.ArgumentParser(prog='python -m tools.faults.soak')
    ap.add_argument('--minutes', type=float, default=10.0)
    ap.add_argument('--scenario', default='large_step')
    ap.add_argument('--out', type=Path, default=None, help='default: a new temp directory')
    ap.add_argument('--sample-every', type=float, default=5.0, help='memory samples [s]')
    ap.add_argument('--json', action='store_true', help='print the verdicts as JSON')
    ap.add_argument(
        '--lockstep-samples',
        type=float,
        default=None,
        metavar='N',
        help='N samples in lockstep at full speed instead of --minutes in real time',
    )
    a = ap.parse_args(argv)
    if not (a.minutes > 0 and math.isfinite(a.minutes)) or not a.sample_every > 0:
        print('soak: error: --minutes and --sample-every must be positive', file=sys.stderr)
        return 2
    n_lock = None
    if a.lockstep_samples is not None:
        if not (
            1e3 <= a.lockstep_samples <= 1e9 and a.lockstep_samples == int(a.lockstep_samples)
        ):
            print(
                f'soak: error: --lockstep-samples = {a.lockstep_samples:g}: allowed whole '
                'numbers in [1000, 1e9]',
                file=sys.stderr,
            )
            return 2
        n_lock = int(a.lockstep_samples)
    out = a.out or Path(tempfile.mkdtemp(prefix='servo_ros_soak_'))
    figures = soak(
        a.minutes, out, scenario=a.scenario, sample_every=a.sample_every, lockstep_samples=n_lock
    )
    verdict = judge(figures)
    (out / 'soak.json').write_text(json.dumps(verdict, indent=2, default=str) + '\n')
    if a.json:
        print(json.dumps(verdict, indent=2, default=str))
    else:
        v = verdict
        print(f'soak {v["minutes"]:g} min: {"PASS" if v["passed"] else "FAIL"}  ({out})')
        for node, m in v['memory'].items() if isinstance(v['memory'], dict) else []:
            if isinstance(m, dict):
                judged = '' if m['slope_judged'] else ', not judged'
                print(
                    f'  memory {node:10s} {m["rss_after_warmup_mib"]:7.1f} -> '
                    f'{m["rss_last_mib"]:7.1f} MiB ({m["growth_mib"]:+.2f}, {m["bound"]}) '
                    f'slope {m["slope_mib_per_min"]:+.4f} MiB/min ({m["slope_bound"]}{judged}) '
                    f'{"ok" if m["ok"] else "FAIL"}'
                )
        d = v['drift']
        if n_lock is None:
            print(
                f'  drift  steps {d.get("steps")} of {d.get("steps_target")}, period fit '
                f'{d.get("period_rel_error", math.nan):+.2e} rel, missed '
                f'{d.get("missed_steps")} {"ok" if d["ok"] else "FAIL"}'
            )
        else:
            print(
                f'  steps  {d.get("steps")} of {d.get("steps_target")} in '
                f'{v["minutes"]:.1f} min: {d.get("steps_per_s", math.nan):.0f} steps/s '
                f'(first tenth {d.get("steps_per_s_first_tenth", math.nan):.0f}, last '
                f'{d.get("steps_per_s_last_tenth", math.nan):.0f}) {"ok" if d["ok"] else "FAIL"}'
            )
        b = v['bag']
        print(
            f'  bag    {b["bag_bytes"] / 2**30:.2f} GiB, check {b["check_s"]:.1f} s, peak RSS '
            f'{b["check_max_rss_mib"]:.0f} MiB: {"passed" if b["passed"] else "FAILED"}'
        )
        for name, c in v['bag'].get('checks', {}).items():
            print(f'         {name}: {c}')
    return 0 if verdict['passed'] else 1


if __name__ == '__main__':
    raise SystemExit(main())
