"""The flat figures of one harness run: the keys of ``make bench ARGS=--json``, the ratios
and the targets with pass or fail (:func:`summarize` of ``harness.run_benchmarks``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any

__all__ = ['RT_FIGURES', 'summarize']

TARGET_MULTIPROCESS_RATIO = 0.8
TARGET_COMPOSED_STEPS = 10_000.0
TARGET_BATCH_SPEEDUP = 300.0
TARGET_P99_PERIOD_US = 100.0
TARGET_MAX_PERIOD_US = 1000.0


def _get(d: Any, *path: str) -> Any:
    for p in path:
        if not isinstance(d, Mapping) or p not in d:
            return None
        d = d[p]
    return d


def _ratio(a: Any, b: Any) -> float | None:
    if isinstance(a, int | float) and isinstance(b, int | float) and b:
        out = float(a) / float(b)
        return out if math.isfinite(out) else None
    return None


RT_FIGURES = (
    'p50_period_error_us',
    'p99_period_error_us',
    'max_period_error_us',
    'p50_latency_us',
    'p99_latency_us',
    'max_latency_us',
    'missed_steps',
    'late_steps',
    'steps',
)
"""The figures of one real-time run, in the order the summary and RESULTS.md show them."""
_RT_KEYS = (*RT_FIGURES, 'duration_s', 'load', 'rt_priority')


def _rt(d: Any) -> dict[str, Any] | None:
    """A real-time run's figures, with ``floor`` (the bare loop's) beside them and the
    overruns and missed steps the floor does not explain (``floor.against_floor``)."""
    if not isinstance(d, Mapping):
        return None
    out = {k: d.get(k) for k in _RT_KEYS}
    cmp = d.get('against_floor') or {}
    out['floor'] = d.get('timing_floor')
    out['overruns'] = _get(cmp, 'loop', 'overruns')
    out['unexplained_overruns'] = cmp.get('unexplained_overruns')
    out['unexplained_missed'] = cmp.get('unexplained_missed')
    out['floor_rule'] = cmp.get('rule')
    return out


def _target(
    name: str, text: str, measured: Any, ok: Callable[[float], bool], unit: str = ''
) -> dict[str, Any]:
    good = None
    if isinstance(measured, int | float) and math.isfinite(float(measured)):
        good = bool(ok(float(measured)))
    return {'name': name, 'target': text, 'measured': measured, 'unit': unit, 'pass': good}


def _missing(notes: dict[str, str], key: str, bench: str, details: Mapping[str, Any]) -> None:
    if bench not in details:
        notes.setdefault(key, f'not available: benchmark {bench!r} not selected')
    elif details[bench] is None:
        notes.setdefault(key, notes.get(bench, 'not available'))


def summarize(raw: Mapping[str, Any]) -> dict[str, Any]:
    """The flat figures, ratios and targets of one harness run (``raw`` from run_benchmarks)."""
    d = raw['details']
    notes: dict[str, str] = dict(raw['notes'])
    pp = _get(d, 'pingpong', 'multiprocess', 'roundtrips_per_s')
    pp_in = _get(d, 'pingpong', 'inprocess', 'roundtrips_per_s')
    mp = _get(d, 'lockstep', 'steps_per_s')
    sk = _get(d, 'skeleton', 'steps_per_s')
    cp = _get(d, 'composed', 'steps_per_s')
    cpr = _get(d, 'composed', 'recording', 'steps_per_s')
    rt_idle = _rt(d.get('realtime'))
    rt_load = _rt(d.get('realtime_loaded'))
    pp_typed = _get(d, 'pingpong', 'multiprocess_typed', 'roundtrips_per_s')
    pp_free = _get(d, 'pingpong', 'multiprocess_unpinned', 'roundtrips_per_s')
    mem_src = 'realtime' if isinstance(d.get('realtime'), Mapping) else 'lockstep'
    rec_src = 'lockstep' if isinstance(d.get('lockstep'), Mapping) else 'composed'
    rec_path = ('lockstep',) if rec_src == 'lockstep' else ('composed', 'recording')
    out: dict[str, Any] = {
        'pingpong_roundtrips_per_s': pp,
        'pingpong_latency_us': _get(d, 'pingpong', 'multiprocess', 'latency_us'),
        'pingpong_inprocess_roundtrips_per_s': pp_in,
        'pingpong_inprocess_latency_us': _get(d, 'pingpong', 'inprocess', 'latency_us'),
        'pingpong_single_executor_roundtrips_per_s': _get(
            d, 'pingpong', 'multiprocess_single_executor', 'roundtrips_per_s'
        ),
        'pingpong_2_listeners_roundtrips_per_s': _get(
            d, 'pingpong', 'multiprocess_listeners', 'roundtrips_per_s'
        ),
        'pingpong_setup': {
            'messages': _get(d, 'pingpong', 'multiprocess', 'messages'),
            'cpus': _get(d, 'pingpong', 'multiprocess', 'cpus'),
        },
        'pingpong_typed_unpinned_roundtrips_per_s': pp_typed,
        'pingpong_unpinned_roundtrips_per_s': pp_free,
        'multiprocess_steps_per_s': mp,
        'multiprocess_cpu_us_per_step': _get(d, 'lockstep', 'cpu_us_per_step'),
        'skeleton_steps_per_s': sk,
        'skeleton_cpu_us_per_step': _get(d, 'skeleton', 'cpu_us_per_step'),
        'multiprocess_vs_skeleton': _ratio(mp, sk),
        'composed_steps_per_s': cp,
        'composed_cpu_us_per_step': _get(d, 'composed', 'cpu_us_per_step'),
        'composed_recording_steps_per_s': cpr,
        'composed_recording_cpu_us_per_step': _get(d, 'composed', 'recording', 'cpu_us_per_step'),
        'composed_recording_matches_simulate': _get(
            d, 'composed', 'recording', 'matches_simulate'
        ),
        'composed_recording_lost_messages': _get(
            d, 'composed', 'recording', 'recorder_lost_messages'
        ),
        'core_steps_per_s': _get(d, 'core', 'steps_per_s'),
        'batch_speedup_vs_solve_ivp': _get(d, 'batch', 'speedup'),
        'batch_agreement': _get(d, 'batch', 'agreement'),
        'field_speedup_vs_solve_ivp': _get(d, 'field', 'speedup'),
        'field_agreement': _get(d, 'field', 'agreement'),
        'realtime': rt_idle,
        'realtime_loaded': rt_load,
        'realtime_no_fifo': _rt(d.get('realtime_no_fifo')),
        'realtime_loaded_no_fifo': _rt(d.get('realtime_loaded_no_fifo')),
        'realtime_loaded_unpinned': _rt(d.get('realtime_loaded_unpinned')),
        'peak_rss_mb': _get(d, mem_src, 'peak_rss_mb'),
        'peak_rss_source': mem_src if isinstance(d.get(mem_src), Mapping) else None,
        'memory_growth': _get(d, 'realtime', 'memory_growth'),
        'composed_peak_rss_mb': _get(d, 'composed', 'peak_rss_mb'),
        'recorder_msgs_per_s': _get(d, *rec_path, 'recorder_msgs_per_s'),
        'recorder_lost_messages': _get(d, *rec_path, 'recorder_lost_messages'),
        'recorder_source': rec_src if isinstance(d.get(rec_src), Mapping) else None,
        'check_s_per_million_messages': _get(d, 'check', 'check', 's_per_million_messages'),
        'bag_read_s_per_million_messages': _get(d, 'check', 'bag_read', 's_per_million_messages'),
        'bridge_none_steps_per_s': _get(d, 'bridge', 'steps_per_s', 'none'),
        'bridge_idle_steps_per_s': _get(d, 'bridge', 'steps_per_s', 'idle'),
        'bridge_client_steps_per_s': _get(d, 'bridge', 'steps_per_s', 'client'),
        'bridge_idle_over_none': _get(d, 'bridge', 'idle_over_none'),
        'bridge_client_over_none': _get(d, 'bridge', 'client_over_none'),
        'bridge_idle_cpu_us_per_step': _get(d, 'bridge', 'bridge_cpu_us_per_step', 'idle'),
        'bridge_client_cpu_us_per_step': _get(d, 'bridge', 'bridge_cpu_us_per_step', 'client'),
        'bridge_client_messages': _get(d, 'bridge', 'client_messages'),
        'bridge_forwarded_messages': _get(d, 'bridge', 'bridge_forwarded'),
        'bridge_matches_simulate': _get(d, 'bridge', 'matches_simulate'),
        'robust_single_process_trajectories_per_s': _get(
            d, 'robust', 'sweep', 'single_process', 'trajectories_per_s'
        ),
        'robust_local_processes_trajectories_per_s': _get(
            d, 'robust', 'sweep', 'local_processes', 'trajectories_per_s'
        ),
        'robust_dask_local_cluster_2_trajectories_per_s': _get(
            d, 'robust', 'sweep', 'dask_local_cluster_2', 'trajectories_per_s'
        ),
        'robust_linear_2_8_corners_s': _get(d, 'robust', 'linear_2_8_corners', 'seconds'),
    }
    for key, bench in (
        ('pingpong_roundtrips_per_s', 'pingpong'),
        ('multiprocess_steps_per_s', 'lockstep'),
        ('skeleton_steps_per_s', 'skeleton'),
        ('multiprocess_vs_skeleton', 'lockstep' if mp is None else 'skeleton'),
        ('composed_steps_per_s', 'composed'),
        ('composed_recording_steps_per_s', 'composed'),
        ('core_steps_per_s', 'core'),
        ('batch_speedup_vs_solve_ivp', 'batch'),
        ('field_speedup_vs_solve_ivp', 'field'),
        ('realtime', 'realtime'),
        ('realtime_loaded', 'realtime_loaded'),
        ('peak_rss_mb', mem_src),
        ('memory_growth', 'realtime'),
        ('recorder_msgs_per_s', rec_src),
        ('check_s_per_million_messages', 'check'),
        ('bridge_client_over_none', 'bridge'),
    ):
        if out[key] is None:
            _missing(notes, key, bench, d)
    if out['check_s_per_million_messages'] is None and _get(d, 'check', 'check_note'):
        notes['check_s_per_million_messages'] = d['check']['check_note']
    out['ratios'] = {
        'multiprocess_over_pingpong': _ratio(mp, pp),
        'multiprocess_over_unpinned_pingpong': _ratio(mp, pp_free),
        'multiprocess_over_typed_unpinned_pingpong': _ratio(mp, pp_typed),
        'composed_over_pingpong': _ratio(cp, pp),
        'composed_over_inprocess_pingpong': _ratio(cp, pp_in),
        'composed_real_time_factor': _ratio(cp, 1000.0),
        'composed_recording_over_composed': _ratio(cpr, cp),
        'inprocess_over_multiprocess_pingpong': _ratio(pp_in, pp),
    }
    out['targets'] = _targets(out)
    out['notes'] = notes
    return out


def _targets(out: Mapping[str, Any]) -> list[dict[str, Any]]:
    r = out['ratios']
    agree = _get(out, 'batch_agreement', 'holds')
    t = [
        _target(
            'multiprocess lockstep',
            f'>= {TARGET_MULTIPROCESS_RATIO:g} x pingpong',
            r['multiprocess_over_pingpong'],
            lambda x: x >= TARGET_MULTIPROCESS_RATIO,
            'x pingpong',
        ),
        _target(
            'multiprocess lockstep vs skeleton',
            f'>= {TARGET_MULTIPROCESS_RATIO:g} x skeleton',
            out['multiprocess_vs_skeleton'],
            lambda x: x >= TARGET_MULTIPROCESS_RATIO,
            'x skeleton',
        ),
        _target(
            'composed lockstep',
            f'>= {TARGET_COMPOSED_STEPS:g} steps/s',
            out['composed_steps_per_s'],
            lambda x: x >= TARGET_COMPOSED_STEPS,
            'steps/s',
        ),
        _target(
            'composed lockstep, recorder in the container',
            f'>= {TARGET_COMPOSED_STEPS:g} steps/s',
            out['composed_recording_steps_per_s'],
            lambda x: x >= TARGET_COMPOSED_STEPS,
            'steps/s',
        ),
        _target(
            'batch vs solve_ivp',
            f'>= {TARGET_BATCH_SPEEDUP:g} x',
            out['batch_speedup_vs_solve_ivp'],
            lambda x: x >= TARGET_BATCH_SPEEDUP,
            'x',
        ),
        {
            'name': 'batch = solve_ivp trajectories',
            'target': 'max |d theta| <= bound from rtol/atol',
            'measured': _get(out, 'batch_agreement', 'max_abs_theta_diff_rad'),
            'unit': 'rad',
            'pass': agree if isinstance(agree, bool) else None,
        },
    ]
    for label, key in (('idle', 'realtime'), ('one core loaded', 'realtime_loaded')):
        rt = out[key] or {}
        t += [
            _target(
                f'real time p99 period error ({label})',
                f'<= {TARGET_P99_PERIOD_US:g} us',
                rt.get('p99_period_error_us'),
                lambda x: x <= TARGET_P99_PERIOD_US,
                'us',
            ),
            _target(
                f'real time max period error ({label})',
                f'<= {TARGET_MAX_PERIOD_US:g} us',
                rt.get('max_period_error_us'),
                lambda x: x <= TARGET_MAX_PERIOD_US,
                'us',
            ),
            _target(
                f'real time missed steps ({label})',
                '0',
                rt.get('missed_steps'),
                lambda x: x == 0,
                'steps',
            ),
        ]
    return t
