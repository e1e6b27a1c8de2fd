"""Robustness of the loop over its tolerance box (issue 14): linear, in the large, Monte Carlo.

Three layers, each reported with the parameter set that is worst:

- **linear** (:mod:`~servo_ros.core.robust_linear`): worst phase, gain and gain-reduction
  margins, crossover and bandwidth over the box, and the robust stability margin;
- **in the large** (Wang 1979, Sec. V): ``c*`` of the loop's Lyapunov function along the real
  switched field (:func:`~servo_ros.core.certify.loop_region`) and ``V(x0)`` of the scenario's
  switch-on state, per sampled set; ``c*/V(x0) >= 1`` certifies the start.  The smallest ratio
  is re-certified with the full search;
- **Monte Carlo** (:mod:`~servo_ros.core.robust_mc`): the scenario over N sampled sets.

The large and Monte Carlo layers are also run for the other gain allocation (Wang 1979,
Sec. III), so integral-first versus conventional is compared over the box, not at one point.
The sampled layers are split in chunks of :data:`~servo_ros.core.uncertain.CHUNK` sets
seeded by chunk index (:func:`~servo_ros.core.uncertain.sample_chunk`) and spread by
:func:`~servo_ros.core.sweep.run_tasks`: the same seed gives the same numbers, bit for bit,
on any layout.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from servo_ros.core.certify import loop_lyapunov, loop_region
from servo_ros.core.config import Scenario
from servo_ros.core.loop import analysis_state
from servo_ros.core.params import Allocation, LoopParams
from servo_ros.core.region import SearchOptions
from servo_ros.core.robust_linear import (
    closed_loop_poles,
    linear_worst_case,
    robust_stability_margin,
    spectral_radius,
)
from servo_ros.core.robust_mc import METRICS, SetMetrics, simulate_sets
from servo_ros.core.sweep import Layout, Runner, SweepOutcome, blas_single_thread
from servo_ros.core.uncertain import CHUNK, UncertainBox, loop_at, sample_chunk, sample_sets
from servo_ros.errors import ConfigError, check_int_range

__all__ = [
    'HIST_BINS',
    'McTask',
    'RegionTask',
    'RobustOptions',
    'histogram',
    'large_layer',
    'linear_layer',
    'mc_chunk',
    'montecarlo_layer',
    'region_chunk',
    'robust_analysis',
    'set_loop',
]

F64 = NDArray[np.float64]
Progress = Callable[[str], None]


@dataclass(frozen=True)
class RobustOptions:
    """What ``servo-ros robust`` computes.

    Parameters
    ----------
    samples : int
        Parameter sets of the Monte Carlo (0: skip it).
    seed : int
        Seed of the sample (:func:`~servo_ros.core.uncertain.sample_chunk`).
    region_samples : int
        Sets (the first ones of the same sample) whose ``c*`` is searched (0: skip).
    region_directions : int
        Ray directions of each of those ``c*`` searches (the worst is re-certified with the
        default search, 8192 directions and the sampling verification).
    linear_maxfev : int
        Loop analyses per local search of the linear worst case (0: corners only).
    compare : bool
        Also run the large and Monte Carlo layers for the other gain allocation.
    recertify_directions : int
        Directions of the full search (with its sampling verification) that re-certifies the
        set of smallest ``c*/V(x0)`` (0: none).
    """

    samples: int = 2000
    seed: int = 0
    region_samples: int = 32
    region_directions: int = 256
    linear_maxfev: int = 60
    compare: bool = True
    recertify_directions: int = 8192

    def __post_init__(self) -> None:
        check_int_range('samples', self.samples, 0, 100_000_000)
        check_int_range('seed', self.seed, 0, 2**63 - 1)
        check_int_range('region_samples', self.region_samples, 0, 1_000_000)
        check_int_range('region_directions', self.region_directions, 16, 10_000_000)
        check_int_range('linear_maxfev', self.linear_maxfev, 0, 100_000)
        if self.recertify_directions:
            check_int_range('recertify_directions', self.recertify_directions, 16, 10_000_000)


def _other(a: Allocation) -> Allocation:
    return Allocation.CONVENTIONAL if a is Allocation.INTEGRAL_FIRST else Allocation.INTEGRAL_FIRST


def _loop(scn: Scenario, box: UncertainBox, x: F64, allocation: Allocation) -> LoopParams:
    loop = loop_at(scn, box, x)
    return loop if loop.allocation is allocation else replace(loop, allocation=allocation)


def _starts(scn: Scenario, box: UncertainBox, sets: F64) -> tuple[F64, F64]:
    m = sets.shape[0]
    th = sets[:, box.names.index('initial_theta')] if 'initial_theta' in box.names else None
    om = sets[:, box.names.index('initial_omega')] if 'initial_omega' in box.names else None
    return (
        np.full(m, scn.theta0) if th is None else th.copy(),
        np.full(m, scn.omega0) if om is None else om.copy(),
    )


def set_loop(
    scn: Scenario, box: UncertainBox, values: Mapping[str, float], allocation: Allocation
) -> tuple[LoopParams, float, float]:
    """The loop and switch-on state ``(loop, theta0 [rad], omega0 [rad/s])`` of a parameter
    set given by name (a ``worst_set`` of the robust JSON), for ``allocation``; a parameter
    not named takes its nominal value.

    Raises
    ------
    ConfigError
        A name is not a parameter of the box.
    """
    unknown = sorted(set(values) - set(box.names))
    if unknown:
        msg = f'parameter set names {unknown}, not in the tolerance box {list(box.names)}'
        raise ConfigError(msg)
    x = np.array([values.get(n, nom) for n, nom in zip(box.names, box.nominal, strict=True)])
    th, om = _starts(scn, box, x[None, :])
    return _loop(scn, box, x, allocation), float(th[0]), float(om[0])


# -- the tasks (module level: they are pickled to the workers) --------------------------------
@dataclass(frozen=True)
class McTask:
    """One chunk of the Monte Carlo: sets ``chunk * CHUNK ..`` of the sample, ``count`` of them."""

    scenario: Scenario
    box: UncertainBox
    seed: int
    chunk: int
    count: int
    allocation: Allocation


def mc_chunk(task: McTask) -> SetMetrics:
    """Simulate one chunk of the Monte Carlo (one vectorised batch)."""
    sets = sample_chunk(task.box, task.seed, task.chunk)[: task.count]
    loops = [_loop(task.scenario, task.box, x, task.allocation) for x in sets]
    th, om = _starts(task.scenario, task.box, sets)
    scn = task.scenario
    return simulate_sets(loops, th, om, profile=scn.profile, duration=scn.duration)


@dataclass(frozen=True)
class RegionTask:
    """``c*`` and ``V(x0)`` of sets ``start .. start + count - 1`` of the sample."""

    scenario: Scenario
    box: UncertainBox
    seed: int
    start: int
    count: int
    allocation: Allocation
    directions: int


def _cstar_v0(
    scn: Scenario, loop: LoopParams, theta0: float, omega0: float, opts: SearchOptions
) -> tuple[float, float]:
    lyap = loop_lyapunov(loop)
    ref, rate, _ = scn.profile.sample(0.0)
    x0 = analysis_state(
        loop,
        delta=theta0 - ref,
        omega=omega0 - rate,
        u_c=0.0,
        lead=(0.0,) * loop.derivative.n_states,
    )
    v0 = float(lyap.V(x0[None, :])[0])
    return float(loop_region(loop, lyap, options=opts).c_star), v0


def _fast_options(directions: int) -> SearchOptions:
    return SearchOptions(n_directions=directions, n_grid=128, n_refine=2, n_verify=0)


def region_chunk(task: RegionTask) -> tuple[F64, F64]:
    """``(c*, V(x0))`` per set of the task, arrays of shape (count,)."""
    sets = sample_sets(task.box, task.count, task.seed, task.start)
    th, om = _starts(task.scenario, task.box, sets)
    opts = _fast_options(task.directions)
    out = [
        _cstar_v0(task.scenario, _loop(task.scenario, task.box, x, task.allocation), t, o, opts)
        for x, t, o in zip(sets, th, om, strict=True)
    ]
    return np.array([c for c, _ in out]), np.array([v for _, v in out])


# -- the layers ---------------------------------------------------------------------------------
def linear_layer(
    scn: Scenario, box: UncertainBox, opts: RobustOptions, progress: Progress | None = None
) -> dict[str, object]:
    """Worst-case margins, crossover, bandwidth, spectral radius and the robust margin."""

    def build(x: F64) -> LoopParams:
        return loop_at(scn, box, x)

    if progress:
        progress(f'linear: {2 ** len(box.params)} corners and local searches')
    worst = linear_worst_case(box, build, maxfev=opts.linear_maxfev)
    if progress:
        progress('linear: robust stability margin (bisection on the growth of the box)')
    rsm = robust_stability_margin(box, build)
    f = worst.figures
    out: dict[str, object] = {
        'worst_phase_margin_deg': f['phase_margin_deg'].to_dict(),
        'worst_gain_margin_db': f['gain_margin_db'].to_dict(),
        'worst_gain_reduction_margin_db': f['gain_reduction_margin_db'].to_dict(),
        'crossover_min_rad_s': f['crossover_min_rad_s'].to_dict(),
        'crossover_max_rad_s': f['crossover_max_rad_s'].to_dict(),
        'bandwidth_min_rad_s': f['bandwidth_min_rad_s'].to_dict(),
        'bandwidth_max_rad_s': f['bandwidth_max_rad_s'].to_dict(),
        'worst_spectral_radius': f['spectral_radius'].to_dict(),
        'robust_stability_margin': rsm.to_dict(),
        'corners': worst.corners,
        'evaluations': worst.evaluations,
        'corner_values': {k: list(v) for k, v in worst.corner_values.items()},
    }
    x = np.array(list(f['spectral_radius'].set.values()))
    loop = build(x)
    out['worst_set_radius_python_control'] = float(np.max(np.abs(closed_loop_poles(loop))))
    out['worst_set_radius_code'] = spectral_radius(loop)
    return out


def _ratio_summary(
    box: UncertainBox,
    cstar: F64,
    v0: F64,
    opts: RobustOptions,
    scn: Scenario,
    allocation: Allocation,
) -> dict[str, object]:
    with np.errstate(divide='ignore'):  # a start at the origin (V0 = 0): trivially inside
        ratio = np.where(v0 > 0.0, cstar / np.where(v0 > 0.0, v0, 1.0), np.inf)
    i = int(np.argmin(ratio))
    x = sample_sets(box, 1, opts.seed, i)[0]
    th, om = _starts(scn, box, x[None, :])
    recert = math.nan
    if opts.recertify_directions:
        full = SearchOptions(n_directions=opts.recertify_directions)
        full_c, full_v = _cstar_v0(scn, _loop(scn, box, x, allocation), th[0], om[0], full)
        recert = full_c / full_v if full_v > 0.0 else math.inf
    return {
        'value': float(ratio[i]),
        'worst_set': box.as_dict(x),
        'worst_index': i,
        'c_star': float(cstar[i]),
        'v0': float(v0[i]),
        'recertified_value': recert,
        'median': float(np.percentile(ratio, 50, method='inverted_cdf')),
        'max': float(np.max(ratio)),
        'certified_starts': int(np.count_nonzero(ratio >= 1.0)),
    }


def large_layer(
    scn: Scenario,
    box: UncertainBox,
    opts: RobustOptions,
    runner: Runner,
    progress: Progress | None = None,
) -> dict[str, object]:
    """``c*``, ``V(x0)`` and the smallest ``c*/V(x0)`` over the first sets of the sample."""
    n = opts.region_samples
    allocs = [scn.loop.allocation] + ([_other(scn.loop.allocation)] if opts.compare else [])
    per = 4
    tasks = [
        RegionTask(scn, box, opts.seed, s, min(per, n - s), a, opts.region_directions)
        for a in allocs
        for s in range(0, n, per)
    ]

    def tick(done: int, total: int) -> None:
        if progress:
            progress(f'in the large: c* of {n} sets x {len(allocs)} allocations ({done}/{total})')

    res = runner.run(region_chunk, tasks, progress=tick)
    k = len(tasks) // len(allocs)
    out: dict[str, object] = {}
    for j, a in enumerate(allocs):
        parts = res.results[j * k : (j + 1) * k]
        ok = [p for p in parts if p is not None]
        summary: dict[str, object] = {'allocation': a.value, 'sets': n}
        if ok:
            cstar = np.concatenate([p[0] for p in ok])
            v0 = np.concatenate([p[1] for p in ok])
            summary['min_cstar_over_v0'] = _ratio_summary(box, cstar, v0, opts, scn, a)
        nominal_c, nominal_v = _cstar_v0(
            scn,
            _loop(scn, box, box.nominal, a),
            scn.theta0,
            scn.omega0,
            _fast_options(opts.region_directions),
        )
        summary['nominal'] = {
            'c_star': nominal_c,
            'v0': nominal_v,
            'cstar_over_v0': nominal_c / nominal_v if nominal_v > 0.0 else math.inf,
        }
        own = tasks[j * k : (j + 1) * k]
        summary['missing_sets'] = sum(
            t.count for t, p in zip(own, parts, strict=True) if p is None
        )
        if j == 0:
            out.update(summary)
        else:
            out[a.value] = summary
    out['search_directions'] = opts.region_directions
    return out


def _percentiles(v: F64, box: UncertainBox, seed: int, worst: int) -> dict[str, object]:
    return {
        'p50': float(np.percentile(v, 50, method='inverted_cdf')),
        'p95': float(np.percentile(v, 95, method='inverted_cdf')),
        'max': float(np.max(v)),
        'worst_index': worst,
        'worst_set': box.as_dict(sample_sets(box, 1, seed, worst)[0]),
    }


HIST_BINS = 40
"""Bins of each Monte Carlo figure's histogram (``montecarlo.histograms``)."""


def histogram(v: F64, bins: int = HIST_BINS) -> dict[str, object]:
    """Counts of the finite values of ``v`` over ``bins`` equal bins from their min to max.

    Returns ``{'edges': [bins + 1 values], 'counts': [bins ints], 'nonfinite': n}``: a
    run that did not settle has settle time inf, an unstable one peak error inf; they are
    counted apart.  The same values give the same bins on any layout.
    """
    finite = v[np.isfinite(v)]
    if not finite.size:
        return {'edges': [], 'counts': [], 'nonfinite': int(v.size)}
    counts, edges = np.histogram(finite, bins=bins)
    return {
        'edges': edges.tolist(),
        'counts': counts.tolist(),
        'nonfinite': int(v.size - finite.size),
    }


def _mc_summary(
    res: SweepOutcome, tasks: list[McTask], box: UncertainBox, seed: int
) -> dict[str, object]:
    ok = [(t, r) for t, r in zip(tasks, res.results, strict=True) if r is not None]
    missing = sum(t.count for t, r in zip(tasks, res.results, strict=True) if r is None)
    out: dict[str, object] = {
        'trajectories': sum(t.count for t in tasks),
        'computed': sum(t.count for t, _ in ok),
        'missing': missing,
    }
    if res.errors:
        out['missing_reasons'] = list(res.errors)
    if not ok:
        return out
    idx = np.concatenate([np.arange(t.chunk * CHUNK, t.chunk * CHUNK + t.count) for t, _ in ok])
    m = SetMetrics.concat([r for _, r in ok])
    out['histograms'] = {name: histogram(m.column(name)) for name in METRICS}
    for name in METRICS:
        v = m.column(name)
        v = np.where(np.isnan(v), np.inf, v) if name == 'settle_time_s' else v
        worst = int(np.argmax(v)) if not np.all(np.isnan(v)) else 0
        if name == 'overshoot_pct' and np.any(np.isnan(v)):
            worst = int(np.nanargmax(v)) if not np.all(np.isnan(v)) else 0
        out[name] = _percentiles(v, box, seed, int(idx[worst]))
    div = np.nonzero(m.diverged)[0]
    out['diverged'] = {
        'count': int(div.size),
        'fraction': float(div.size / m.diverged.size),
        'worst_index': int(idx[div[0]]) if div.size else None,
        'worst_set': box.as_dict(sample_sets(box, 1, seed, int(idx[div[0]]))[0])
        if div.size
        else None,
    }
    return out


def montecarlo_layer(
    scn: Scenario,
    box: UncertainBox,
    opts: RobustOptions,
    runner: Runner,
    progress: Progress | None = None,
) -> dict[str, object]:
    """The scenario over ``opts.samples`` sets, for the configured (and the other) allocation."""
    n = opts.samples
    allocs = [scn.loop.allocation] + ([_other(scn.loop.allocation)] if opts.compare else [])
    out: dict[str, object] = {'allocation': scn.loop.allocation.value}
    for j, a in enumerate(allocs):
        tasks = [
            McTask(scn, box, opts.seed, c, min(CHUNK, n - c * CHUNK), a)
            for c in range(math.ceil(n / CHUNK))
        ]

        def tick(done: int, total: int, a: Allocation = a) -> None:
            if progress:
                progress(f'Monte Carlo ({a.value}): chunk {done}/{total} of {CHUNK} sets')

        res = runner.run(mc_chunk, tasks, progress=tick)
        summary = _mc_summary(res, tasks, box, opts.seed)
        if j == 0:
            out.update(summary)
            out['layout'] = res.layout
        else:
            out[a.value] = {'allocation': a.value, **summary}
    return out


def robust_analysis(
    scn: Scenario,
    box: UncertainBox,
    opts: RobustOptions,
    layout: Layout,
    *,
    progress: Progress | None = None,
) -> dict[str, object]:
    """Every layer of the robustness analysis, JSON-ready (keys of ``servo-ros robust``)."""
    out: dict[str, object] = {
        'scenario': scn.name,
        'params_files': [str(f) for f in scn.files[2:]],  # after the shipped two
        'duration': scn.duration,
        'allocation': scn.loop.allocation.value,
        'samples': opts.samples,
        'seed': opts.seed,
        'chunk_size': CHUNK,
        'box': box.to_dict(),
    }
    # the Runner first: an unreachable scheduler fails before any work; one BLAS thread here
    # as in the tasks, so the figures computed in this process do not depend on the machine
    with Runner(layout) as runner, blas_single_thread():
        out['linear'] = linear_layer(scn, box, opts, progress)
        if opts.region_samples:
            out['large'] = large_layer(scn, box, opts, runner, progress)
        if opts.samples:
            out['montecarlo'] = montecarlo_layer(scn, box, opts, runner, progress)
    return out
