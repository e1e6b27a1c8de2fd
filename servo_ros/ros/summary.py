"""The summary of a finished run: what ``servo-ros run --json`` prints.

Built from the node summaries the launcher collected (:class:`~servo_ros.ros.launcher.LoopRun`)
and the plant's trajectory: convergence, settle time, the lockstep run against ``simulate``
bit for bit, real-time figures, and the alarms and warnings every node reported.  Used by
``servo-ros run``, the bench and the fault suite.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from servo_ros.core.simulate import ARCSEC, settle_time, simulate
from servo_ros.core.verdict import scenario_converged, tracking_summary
from servo_ros.errors import TransportError

__all__ = ['as_float', 'run_summary']


def as_float(x: Any) -> float:
    """``x`` as a float; NaN if it is none (a missing summary figure)."""
    try:
        return float(x)
    except (TypeError, ValueError):
        return float('nan')


def _alarms(lr: Any, summaries: dict[str, Any], steps: int) -> tuple[list[str], list[str]]:
    alarms: list[str] = []
    warnings: list[str] = []
    for n in lr.node_names:
        rc = lr.exit_codes.get('container' if lr.opts.composed else n)
        if n not in summaries and n != 'recorder':
            alarms.append(f'{n}: no summary (exit status {rc})')
        elif rc not in (0, None):
            alarms.append(f'{n}: exit status {rc}')
    pl = summaries.get('plant', {})
    c = pl.get('counters', {})
    if c.get('watchdog_trips'):
        alarms.append(
            f'plant: watchdog tripped {c["watchdog_trips"]} time(s), drive set to 0 '
            f'({as_float(pl.get("watchdog_latency_s")):.3g} s without a valid command)'
        )
    rej = _rejected(c)
    cmd = {k: v for k, v in rej.items() if not k.startswith('progress_')}
    if cmd:
        alarms.append(f'plant: {sum(cmd.values())} command(s) rejected ({_counts(cmd)})')
    prog = {k: v for k, v in rej.items() if k.startswith('progress_')}
    if prog:
        warnings.append(
            f'plant: {sum(prog.values())} progress report(s) rejected ({_counts(prog)})'
        )
    for what in ('flow_dropped', 'flow_timeouts', 'failed_resumes'):
        if c.get(what):
            warnings.append(f'plant: {what} {c[what]}')
    if c.get('missed_steps'):
        warnings.append(f'plant: {c["missed_steps"]} step(s) without a fresh command')
    if as_float(pl.get('late_steps')) > 0:
        warnings.append(f'plant: {int(as_float(pl.get("late_steps")))} late step(s)')
    cc = summaries.get('controller', {}).get('counters', {})
    if cc.get('unanswered_no_reference'):
        alarms.append('controller: states left unanswered for lack of a reference')
    if cc.get('stale_events'):
        warnings.append(f'controller: stale state {cc["stale_events"]} time(s)')
    for node in ('controller', 'monitor', 'reference', 'recorder'):
        rn = _rejected(summaries.get(node, {}).get('counters', {}))
        if rn:
            warnings.append(f'{node}: {sum(rn.values())} input(s) rejected ({_counts(rn)})')
    mon = summaries.get('monitor')
    if mon is not None:
        for a in mon.get('alarms', {}).values():
            alarms.append(f'monitor: {a["message"]} ({a["count"]} sample(s))')
        seen = mon.get('counters', {}).get('samples', 0)
        sent = cc.get('commands', steps)
        if not seen and 'controller' not in lr.node_names:
            warnings.append('monitor: no controller/state from the external controller')
        elif seen < sent:
            alarms.append(f'monitor: saw {seen} of the {sent} controller samples')
        missing = mon.get('counters', {}).get('missing_samples', 0)
        if missing:
            warnings.append(
                f'monitor: {missing} controller sample(s) missing in '
                f'{mon.get("gap_count", "?")} gap(s)'
            )
        sat = mon.get('counters', {}).get('saturated_samples', 0)
        if sat:
            warnings.append(f'monitor: saturated in {sat} sample(s)')
    return alarms, warnings


def _rejected(counters: dict[str, Any]) -> dict[str, int]:
    """The ``rejected.<reason>`` counters of a node summary, by reason."""
    return {
        k.removeprefix('rejected.'): v for k, v in counters.items() if k.startswith('rejected.')
    }


def _counts(d: dict[str, int]) -> str:
    return ', '.join(f'{k} {v}' for k, v in sorted(d.items()))


def run_summary(lr: Any) -> dict[str, Any]:
    """The summary of a finished :class:`~servo_ros.ros.launcher.LoopRun`."""
    scn = lr.scenario
    h = scn.loop.sample_period
    summaries = lr.summaries()
    pl = summaries.get('plant')
    npz = lr.run_dir / 'plant.npz'
    if pl is None or not npz.is_file():
        msg = f'the plant left no summary in {lr.run_dir} ({lr.log_tail("plant")})'
        raise TransportError(msg)
    with np.load(npz) as d:
        theta = np.asarray(d['theta'])
    n = int(theta.size)
    t = np.arange(n) * h
    ref = np.array([scn.profile.sample(k * h)[0] for k in range(n)])
    st = settle_time(t, theta - ref) if n else None
    conv, track = scenario_converged(scn, t, theta - ref, ref) if n else (False, None)
    mon = summaries.get('monitor', {})
    alarms, warnings = _alarms(lr, summaries, n)
    out: dict[str, Any] = {
        'scenario': scn.name,
        'mode': 'lockstep' if lr.lockstep else 'realtime',
        'composed': lr.opts.composed,
        'converged': conv,
        'settle_time_s': st,
        'final_theta_rad': float(theta[-1]) if n else None,
        'final_error_arcsec': float((theta[-1] - ref[-1]) / ARCSEC) if n else None,
        'steps': n,
        'steps_per_s': as_float(pl.get('steps_per_s')),
        'wall_s': as_float(pl.get('wall_s')),
        'real_time_factor': as_float(pl.get('real_time_factor')),
        'max_V': mon.get('max_V'),
        'c_star': mon.get('c_star'),
        'alarms': alarms,
        'warnings': warnings,
        'domain_id': lr.domain_id,
    }
    if track is not None:
        out.update(tracking_summary(track))
    ours = {'controller', 'reference'} <= set(lr.node_names)  # else no simulate to match
    if lr.lockstep and ours:
        sim = simulate(
            scn.loop,
            theta0=scn.theta0,
            omega0=scn.omega0,
            profile=scn.profile,
            duration=scn.duration,
        )
        same = sim.theta.size == n
        diff = float(np.max(np.abs(sim.theta - theta))) if same and n else float('inf')
        out['matches_simulate'] = bool(same and np.array_equal(sim.theta, theta))
        out['simulate_max_abs_diff_rad'] = diff
        if not out['matches_simulate']:
            alarms.append(
                f'lockstep trajectory differs from simulate (max |d theta| = {diff:.3g} rad)'
            )
    elif not lr.lockstep:
        keys = (
            'period_mean_s',
            'period_fit_s',
            'period_std_s',
            'jitter_p50_s',
            'jitter_p99_s',
            'jitter_max_s',
            'latency_p50_s',
            'latency_p99_s',
            'latency_max_s',
            'late_steps',
        )
        out['realtime'] = {k: pl.get(k) for k in keys}
        out['realtime']['missed_steps'] = pl.get('counters', {}).get('missed_steps', 0)
    out['nodes'] = {
        n: {
            'level': s.get('level'),
            'worst_level': s.get('worst_level'),
            'message': s.get('message'),
            'exit_code': lr.exit_codes.get('container' if lr.opts.composed else n),
        }
        for n, s in summaries.items()
    }
    return out
