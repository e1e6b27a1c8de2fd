"""Robustness sweep speed (issue 14): Monte Carlo trajectories per second on each layout, and
the linear worst case over a 2^8-corner box.

The trajectories are (parameter set, initial condition) pairs of the default loop: the
shipped box plus the switch-on state (``initial_theta`` 0.5 deg +-50 %, ``initial_omega``
+-0.01 rad/s), ``duration`` seconds each, one vectorised batch per chunk of
:data:`~servo_ros.core.uncertain.CHUNK`.  Each layout runs the same tasks; the figures are
checked to be identical (a layout that changes a number is a bug, not a speed).  The Dask
cluster's start-up is timed apart from the sweep.

``python -m tools.bench.robust_bench [--trajectories N] [--duration S]`` prints JSON.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import replace
from typing import Any

import numpy as np

from servo_ros.core.config import Scenario, load_scenario
from servo_ros.core.robust import McTask, mc_chunk
from servo_ros.core.robust_linear import linear_worst_case
from servo_ros.core.sweep import Layout, LayoutKind, Runner, default_workers
from servo_ros.core.uncertain import CHUNK, UncertainBox, UncertainParam, load_box, loop_at
from servo_ros.errors import check_int_range, check_positive

__all__ = ['bench_box', 'linear_corners', 'robust_bench', 'sweep_rates']


def bench_box(scn: Scenario) -> UncertainBox:
    """The shipped box plus the switch-on state: 8 parameters (2^8 corners)."""
    box = load_box(scn)
    th = scn.theta0 if scn.theta0 else math.radians(0.5)
    extra = (
        UncertainParam('initial_theta', th, 0.5 * th, 1.5 * th),
        UncertainParam('initial_omega', 0.0, -0.01, 0.01),
    )
    return UncertainBox(box.params + extra)


def _linear_box(scn: Scenario) -> UncertainBox:
    """The shipped box plus the lead's a and T (+-2 %): 8 loop parameters, 2^8 corners."""
    box = load_box(scn)
    d = scn.loop.derivative
    extra = (
        UncertainParam('lead_a', d.lead_a, 0.98 * d.lead_a, 1.02 * d.lead_a),
        UncertainParam('lead_t', d.lead_t, 0.98 * d.lead_t, 1.02 * d.lead_t),
    )
    return UncertainBox(box.params + extra)


def sweep_rates(
    *, trajectories: int = 4096, duration: float = 3.0, workers: int = 0
) -> dict[str, Any]:
    """Trajectories per second: this process, local processes, a 2-worker LocalCluster."""
    check_int_range('trajectories', trajectories, 1, 10**8)
    check_positive('duration', duration)
    scn = replace(load_scenario('large_step'), duration=duration)
    box = bench_box(scn)
    tasks = [
        McTask(scn, box, 0, c, min(CHUNK, trajectories - c * CHUNK), scn.loop.allocation)
        for c in range(math.ceil(trajectories / CHUNK))
    ]
    n_local = workers or default_workers()
    layouts = {
        'single_process': Layout(),
        'local_processes': Layout(LayoutKind.PROCESSES, workers=n_local),
        'dask_local_cluster_2': Layout(LayoutKind.DASK_LOCAL, workers=2),
    }
    out: dict[str, Any] = {
        'trajectories': trajectories,
        'duration_s': duration,
        'steps_per_trajectory': round(duration / scn.loop.sample_period),
        'chunk': CHUNK,
        'local_workers': n_local,
    }
    ref: list[Any] | None = None
    for name, layout in layouts.items():
        t0 = time.perf_counter()
        try:
            runner = Runner(layout).__enter__()
            runner.preload('servo_ros.core.robust')  # the workers' imports are start-up
        except Exception as exc:  # dask missing: the figure is absent, said so
            out[name] = {'error': f'{type(exc).__name__}: {exc}'}
            continue
        t1 = time.perf_counter()
        try:
            res = runner.run(mc_chunk, tasks)
            t2 = time.perf_counter()
        finally:
            runner.__exit__(None, None, None)
        got = [r.settle_time_s.tobytes() + r.peak_error_rad.tobytes() for r in res.results]
        ref = ref or got
        out[name] = {
            'startup_s': t1 - t0,
            'sweep_s': t2 - t1,
            'trajectories_per_s': trajectories / (t2 - t1),
            'missing': len(res.missing),
            'identical_to_single_process': got == ref,
        }
    rate = out['single_process']['trajectories_per_s']
    out['one_million_single_process_s'] = 1e6 / rate
    return out


def linear_corners(*, maxfev: int = 0) -> dict[str, Any]:
    """Seconds for the linear worst case over a 2^8-corner box (corners only by default)."""
    scn = load_scenario('large_step')
    box = _linear_box(scn)
    t0 = time.perf_counter()
    worst = linear_worst_case(box, lambda x: loop_at(scn, box, x), maxfev=maxfev)
    dt = time.perf_counter() - t0
    return {
        'parameters': list(box.names),
        'corners': worst.corners,
        'analyses': worst.evaluations,
        'seconds': dt,
        'worst_phase_margin_deg': worst.figures['phase_margin_deg'].value,
        'worst_gain_reduction_margin_db': worst.figures['gain_reduction_margin_db'].value,
        'maxfev': maxfev,
    }


def robust_bench(
    *, trajectories: int = 4096, duration: float = 3.0, maxfev: int = 0
) -> dict[str, Any]:
    """Both benchmarks, JSON-ready."""
    return {
        'sweep': sweep_rates(trajectories=trajectories, duration=duration),
        'linear_2_8_corners': linear_corners(maxfev=maxfev),
        'cpus': default_workers(),
        'numpy': np.__version__,
    }


def main() -> None:  # pragma: no cover - a command
    ap = argparse.ArgumentParser(prog='python -m tools.bench.robust_bench')
    ap.add_argument('--trajectories', type=int, default=4096)
    ap.add_argument('--duration', type=float, default=3.0)
    ap.add_argument('--maxfev', type=int, default=0)
    a = ap.parse_args()
    print(
        json.dumps(
            robust_bench(trajectories=a.trajectories, duration=a.duration, maxfev=a.maxfev),
            indent=2,
        )
    )


if __name__ == '__main__':  # pragma: no cover
    main()
