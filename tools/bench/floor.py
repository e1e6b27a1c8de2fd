"""The real-time loop judged against the machine's own floor: a bare 1 kHz wait loop.

:func:`timing_floor` measures what the machine allows, scheduled like the plant;
:func:`against_floor` puts the loop's period errors and missed steps beside the floor's and
counts those the floor does not explain.  The rule is in docs/benchmarks.md (*Real time
against the floor*).
"""

from __future__ import annotations

import json
import subprocess
import sys
from typing import Any

import numpy as np
from numpy.typing import NDArray

from servo_ros.errors import TransportError

__all__ = ['OVERRUN_US', 'SAME_SIZE', 'against_floor', 'period_errors_us', 'timing_floor']

F64 = NDArray[np.float64]

OVERRUN_US = 100.0
"""A period error above this is an *overrun* [us] (the idle p99 target)."""
SAME_SIZE = 0.5
"""A floor stall of at least this part of an overrun's size counts as one of the same size."""

_FLOOR_CODE = """
import ctypes, json, os, sys, time
cpu, prio, dur, h, margin = int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3]), 1e-3, %r
os.sched_setaffinity(0, {cpu})
ctypes.CDLL('libc.so.6').prctl(29, 1, 0, 0, 0)
if prio > 0:
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
perf = time.perf_counter
t0 = prev = perf()
errs = []
k = 0
while prev - t0 < dur:
    k += 1
    dl = t0 + k * h
    w = dl - perf() - margin
    if w > 0:
        time.sleep(w)
    while perf() < dl:
        pass
    now = perf()
    errs.append(abs(now - prev - h))
    prev = now
print(json.dumps(errs[1:]))
"""


def period_errors_us(step_s: F64, h: float) -> F64:
    """``|period - h|`` of each step [us], from the step times ``step_s`` [s]."""
    t = np.asarray(step_s, dtype=np.float64)
    out: F64 = np.abs(np.diff(t) - h) * 1e6 if t.size > 1 else np.empty(0)
    return out


def _figures(err_us: F64) -> dict[str, Any]:
    p50, p99 = np.percentile(err_us, [50.0, 99.0]) if err_us.size else (np.nan, np.nan)
    return {
        'steps': int(err_us.size),
        'p50_period_error_us': float(p50),
        'p99_period_error_us': float(p99),
        'max_period_error_us': float(err_us.max()) if err_us.size else None,
        'overruns': int(np.count_nonzero(err_us > OVERRUN_US)),
        'periods_over_1ms': int(np.count_nonzero(err_us > 1000.0)),
    }


def timing_floor(*, duration: float, cpu: int, rt_priority: int | None) -> dict[str, Any]:
    """What the machine allows: a bare 1 kHz wait loop, no ROS, scheduled like the plant.

    A child process pinned to ``cpu`` (with ``SCHED_FIFO`` at ``rt_priority``, if given)
    waits for each deadline ``t0 + k h`` as the plant's spin loop does (a timed sleep up
    to ``SPIN_MARGIN`` before it, then a busy wait) and measures ``|period - h|``.  The
    loop cannot keep a better period than this.  ``stalls_us`` keeps every period error of
    at least ``SAME_SIZE * OVERRUN_US`` [us], the smallest stall :func:`against_floor` asks
    about (the caller drops it once compared: it can be long).
    """
    from servo_ros.ros.spinning import SPIN_MARGIN

    code = _FLOOR_CODE % SPIN_MARGIN
    cmd = [sys.executable, '-S', '-c', code, str(cpu), str(rt_priority or 0), str(duration)]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=duration + 60)
    if p.returncode != 0:
        msg = f'timing floor exited with status {p.returncode}: {p.stderr.strip()[-200:]}'
        raise TransportError(msg)
    err = np.asarray(json.loads(p.stdout), dtype=np.float64) * 1e6
    return {
        'cpu': cpu,
        'rt_priority': rt_priority,
        'duration_s': duration,
        **_figures(err),
        'stalls_us': np.sort(err[err >= SAME_SIZE * OVERRUN_US]).tolist(),
    }


def against_floor(
    loop_err_us: F64,
    *,
    loop_duration: float,
    missed: int,
    latency_p50_us: float | None,
    floor: dict[str, Any],
    h: float = 1e-3,
) -> dict[str, Any]:
    """The loop's overruns and missed steps beside the floor's stalls, and those unexplained.

    Parameters
    ----------
    loop_err_us : ndarray
        The loop's period error of each step [us] (:func:`period_errors_us`).
    loop_duration : float
        How long the loop ran [s].
    missed : int
        Steps the plant took without a fresh command (its ``missed_steps``).
    latency_p50_us : float or None
        Median command latency of the loop [us].
    floor : dict
        :func:`timing_floor` of the same condition.
    h : float
        Period [s].

    Returns
    -------
    dict
        ``loop`` (its figures, as the floor's), ``floor`` (without ``stalls_us``),
        ``unexplained_overruns``, ``unexplained_missed`` and the ``rule``.

    Notes
    -----
    Over its run of ``T_l`` the loop has overruns ``e_1 >= e_2 >= ...`` (period errors above
    :data:`OVERRUN_US`); the floor ran ``T_f`` and stalled ``n_f(x)`` times by ``x`` or more.
    The ``i``-th overrun is explained when ``n_f(SAME_SIZE e_i) T_l / T_f >= i``: at the
    floor's rate, the machine alone stalls at least that often by at least half that size.
    A missed step needs a stall of at least the answer's slack, ``h - latency_p50``; at most
    ``n_f(h - latency_p50) T_l / T_f`` of them are explained.
    """
    stalls = np.sort(np.asarray(floor.get('stalls_us') or [], dtype=np.float64))
    t_f = float(floor['duration_s'])
    scale = loop_duration / t_f if t_f > 0 else np.inf

    def at_least(x: float) -> float:
        return float(stalls.size - np.searchsorted(stalls, x, side='left')) * scale

    over = np.sort(loop_err_us[loop_err_us > OVERRUN_US])[::-1]
    unexplained = sum(
        1 for i, e in enumerate(over.tolist(), start=1) if at_least(SAME_SIZE * e) < i
    )
    slack = h * 1e6 - (latency_p50_us if latency_p50_us is not None else 0.0)
    slack = max(slack, SAME_SIZE * OVERRUN_US)  # smaller stalls are not kept: a lower bound
    missed_ok = min(missed, int(at_least(slack))) if missed else 0
    return {
        'loop': {'duration_s': loop_duration, **_figures(loop_err_us), 'missed_steps': missed},
        'floor': {k: v for k, v in floor.items() if k != 'stalls_us'},
        'unexplained_overruns': int(unexplained),
        'unexplained_missed': int(missed - missed_ok),
        'missed_slack_us': slack,
        'rule': (
            f'an overrun (period error > {OVERRUN_US:g} us) of size e is explained while the '
            f"floor, at its rate over the loop's run, stalls at least as often by "
            f'>= {SAME_SIZE:g} e; a missed step while it stalls by >= h - latency p50'
        ),
    }
