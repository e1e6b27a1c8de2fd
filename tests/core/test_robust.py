"""Robustness over the tolerance box: linear worst case, Monte Carlo batch, layouts."""

from __future__ import annotations

import math
import os
from dataclasses import replace

import numpy as np
import pytest

from servo_ros.core.analysis import analyze
from servo_ros.core.config import Scenario, load_scenario
from servo_ros.core.design import DesignTargets, design_loop
from servo_ros.core.params import Allocation
from servo_ros.core.robust import (
    McTask,
    RobustOptions,
    histogram,
    large_layer,
    mc_chunk,
    montecarlo_layer,
    set_loop,
)
from servo_ros.core.robust_linear import (
    FIGURES,
    closed_loop_poles,
    linear_worst_case,
    robust_stability_margin,
    spectral_radius,
)
from servo_ros.core.robust_mc import simulate_sets
from servo_ros.core.simulate import settle_time, simulate
from servo_ros.core.sweep import Layout, LayoutKind, Runner, parse_dask, run_tasks
from servo_ros.core.uncertain import UncertainBox, UncertainParam, load_box, loop_at, sample_chunk
from servo_ros.errors import ConfigError


@pytest.fixture(scope='module')
def scn() -> Scenario:
    return load_scenario('large_step')


@pytest.fixture(scope='module')
def box(scn: Scenario) -> UncertainBox:
    return load_box(scn)


def _relative_box(scn: Scenario, tol: dict[str, float]) -> UncertainBox:
    ctl = scn.values['controller']
    out = []
    for name, t in tol.items():
        v = float(ctl[name])  # type: ignore[arg-type]
        out.append(UncertainParam(name, v, v * (1 - t), v * (1 + t)))
    return UncertainBox(tuple(out))


def test_batch_over_sets_equals_simulate_bit_for_bit(scn: Scenario, box: UncertainBox) -> None:
    sets = sample_chunk(box, 5, 0)[:3]
    loops = [loop_at(scn, box, x) for x in sets]
    loops.append(replace(loops[0], allocation=Allocation.CONVENTIONAL))
    m = len(loops)
    dur = 1.5
    got = simulate_sets(
        loops, np.full(m, scn.theta0), np.zeros(m), profile=scn.profile, duration=dur
    )
    for i, loop in enumerate(loops):
        tr = simulate(loop, theta0=scn.theta0, profile=scn.profile, duration=dur)
        st = settle_time(tr.t, tr.error)
        assert (st is None) == bool(got.diverged[i])
        if st is not None:
            assert got.settle_time_s[i] == st
        h = loop.sample_period
        assert got.amplifier_saturation_s[i] == np.count_nonzero(tr.amp_sat) * h
        assert got.integral_saturation_s[i] == np.count_nonzero(tr.int_sat) * h
        assert got.power_saturation_s[i] == np.count_nonzero(tr.power_sat) * h
        assert got.peak_error_rad[i] == np.max(np.abs(tr.error))
        over = max(0.0, float(np.max(-np.sign(tr.error[0]) * tr.error)))
        assert got.overshoot_pct[i] == 100.0 * over / abs(tr.error[0])
    assert not got.diverged[0] and got.diverged[3]  # the conventional loop does not settle


def test_tiny_box_gives_the_designs_margins(scn: Scenario) -> None:
    tiny = _relative_box(scn, {'km_over_j': 1e-12, 'kg': 1e-12})
    worst = linear_worst_case(tiny, lambda x: loop_at(scn, tiny, x), maxfev=0)
    wc = float(scn.values['controller']['design_crossover'])  # type: ignore[arg-type]
    pm = float(scn.values['controller']['design_phase_margin'])  # type: ignore[arg-type]
    d = design_loop(
        replace(scn.loop, prewarp_frequency=wc), DesignTargets(wc, pm, stages=5)
    ).analysis
    f = worst.figures
    assert f['phase_margin_deg'].value == pytest.approx(d.phase_margin_deg, abs=1e-6)
    assert f['gain_margin_db'].value == pytest.approx(d.gain_margin_db, abs=1e-6)
    assert f['gain_reduction_margin_db'].value == pytest.approx(
        d.gain_reduction_margin_db, abs=1e-6
    )
    assert f['crossover_min_rad_s'].value == pytest.approx(d.crossover, rel=1e-9)
    assert f['bandwidth_max_rad_s'].value == pytest.approx(d.bandwidth, rel=1e-9)
    assert f['spectral_radius'].value == pytest.approx(d.spectral_radius, abs=1e-12)


def test_worst_case_is_no_better_than_nominal(scn: Scenario, box: UncertainBox) -> None:
    worst = linear_worst_case(box, lambda x: loop_at(scn, box, x), maxfev=0)
    nominal = analyze(scn.loop)
    f = worst.figures
    assert worst.corners == 64
    assert f['phase_margin_deg'].value <= nominal.phase_margin_deg
    assert f['gain_margin_db'].value <= nominal.gain_margin_db
    assert f['gain_reduction_margin_db'].value <= nominal.gain_reduction_margin_db
    assert f['crossover_min_rad_s'].value <= nominal.crossover <= f['crossover_max_rad_s'].value
    assert f['spectral_radius'].value >= nominal.spectral_radius
    # the lowest loop gain (km_over_j, kg, integral_gain at their low ends) is the worst
    # gain-reduction margin of a conditionally stable loop
    s = f['gain_reduction_margin_db'].set
    lo, _ = box.bounds()
    assert [s['km_over_j'], s['kg'], s['integral_gain']] == [lo[0], lo[2], lo[3]]
    # ... and km_over_j scales the loop gain only: the margin drops by its ratio exactly
    # (with kg and integral_gain)
    drop = 20 * math.log10(0.8 * 0.95 * 0.95)
    assert f['gain_reduction_margin_db'].value < nominal.gain_reduction_margin_db + drop + 1.0


def test_corner_values_are_the_corners_analyses_and_bound_the_worst(
    scn: Scenario, box: UncertainBox
) -> None:
    worst = linear_worst_case(box, lambda x: loop_at(scn, box, x), maxfev=20)
    corners = box.corners()
    for name, (_, sign) in FIGURES.items():
        vals = np.array(worst.corner_values[name])
        assert vals.shape == (corners.shape[0],)
        w = worst.figures[name]
        # the worst over corners, nominal and local search is at least as bad as every corner
        assert sign * w.value <= np.min(sign * vals) + 1e-12, name
        if w.at_corner and sign * w.value < sign * w.nominal:
            assert w.value == vals[int(np.argmin(sign * vals))], name
    # a corner's value is that corner's own analysis
    a = analyze(loop_at(scn, box, corners[5]))
    assert worst.corner_values['phase_margin_deg'][5] == a.phase_margin_deg
    assert worst.corner_values['spectral_radius'][5] == a.spectral_radius


def test_histogram_counts_every_finite_value_and_the_others_apart() -> None:
    v = np.array([1.0, 2.0, 2.5, np.inf, np.nan, 4.0])
    h = histogram(v, bins=3)
    counts, edges = np.histogram([*v[:3].tolist(), 4.0], bins=3)
    assert h == {'edges': edges.tolist(), 'counts': counts.tolist(), 'nonfinite': 2}
    assert sum(h['counts']) == 4  # type: ignore[arg-type]
    assert histogram(np.array([np.inf, np.inf])) == {'edges': [], 'counts': [], 'nonfinite': 2}


def test_set_loop_rebuilds_a_sampled_set(scn: Scenario, box: UncertainBox) -> None:
    x = sample_chunk(box, 3, 0)[7]
    named = box.as_dict(x)
    loop, th0, om0 = set_loop(scn, box, named, scn.loop.allocation)
    assert loop == loop_at(scn, box, x)
    assert (th0, om0) == (scn.theta0, scn.omega0)
    nominal, _, _ = set_loop(scn, box, {}, Allocation.CONVENTIONAL)
    assert nominal == replace(loop_at(scn, box, box.nominal), allocation=Allocation.CONVENTIONAL)
    with pytest.raises(ConfigError, match=r"\['nope'\], not in the tolerance box"):
        set_loop(scn, box, {'nope': 1.0}, scn.loop.allocation)


def test_robust_stability_margin_of_a_gain_box(scn: Scenario) -> None:
    # km_over_j is a pure loop gain: the box km (1 +- 0.2 k) is lost when the gain drops by
    # the gain-reduction margin, k* = (1 - 10^(-GRM/20)) / 0.2
    b = _relative_box(scn, {'km_over_j': 0.2})
    grm = analyze(scn.loop).gain_reduction_margin_db
    expect = (1.0 - 10 ** (-grm / 20.0)) / 0.2
    m = robust_stability_margin(b, lambda x: loop_at(scn, b, x), rel_tol=1e-4, maxfev=0)
    assert m.bounded
    assert m.factor == pytest.approx(expect, rel=2e-3)
    assert m.worst_radius >= 1.0
    assert m.worst_set['km_over_j'] < 0.46


def test_python_control_poles_match_the_code(scn: Scenario) -> None:
    for loop in (scn.loop, replace(scn.loop, computation_delay=True)):
        assert float(np.max(np.abs(closed_loop_poles(loop)))) == pytest.approx(
            spectral_radius(loop), abs=1e-9
        )


def _die_on_two(i: int) -> int:
    if i == 2:
        os._exit(3)
    return i * i


def _short(scn: Scenario) -> Scenario:
    return replace(scn, duration=1.4)


def test_layouts_give_identical_numbers(scn: Scenario, box: UncertainBox) -> None:
    short = _short(scn)
    opts = RobustOptions(
        samples=300, region_samples=5, region_directions=64, recertify_directions=0
    )
    results = []
    larges = []
    pytest.importorskip('distributed')  # its defaults first: config.set restores to them
    dask = pytest.importorskip('dask')
    lost = None
    for layout in (Layout(), Layout(LayoutKind.PROCESSES, workers=2), parse_dask('local:2')):
        # a task that kills its worker is given up after 2 deaths (default 4): see below
        with (
            dask.config.set({'distributed.scheduler.allowed-failures': 1}),
            Runner(replace(layout, retries=1)) as runner,
        ):
            out = montecarlo_layer(short, box, opts, runner)
            larges.append(large_layer(short, box, replace(opts, compare=False), runner))
            if layout.kind is LayoutKind.DASK_LOCAL:
                lost = runner.run(_die_on_two, list(range(4)))
        assert out['missing'] == 0 and out['computed'] == 300
        out.pop('layout')
        results.append(out)
    assert results[0] == results[1] == results[2]
    # c* (SLSQP, matrix products: one BLAS thread in every layout) bit for bit too
    assert larges[0] == larges[1] == larges[2]
    assert larges[0]['missing_sets'] == 0
    sc = results[0]['settle_time_s']
    assert isinstance(sc, dict) and sc['p50'] <= sc['p95'] <= sc['max']
    assert results[0]['conventional']['diverged']['count'] == 300  # type: ignore[index]
    # a lost Dask worker: the task is retried, then reported by index; the others are kept
    assert lost is not None and lost.missing == (2,)
    assert lost.results == [0, 1, None, 9]
    assert lost.errors[0].startswith('KilledWorker') and '_die_on_two-2-' in lost.errors[0]


def test_chunk_matches_the_first_sets(scn: Scenario, box: UncertainBox) -> None:
    short = replace(scn, duration=0.05)
    a = mc_chunk(McTask(short, box, 1, 0, 10, Allocation.INTEGRAL_FIRST))
    b = mc_chunk(McTask(short, box, 1, 0, 4, Allocation.INTEGRAL_FIRST))
    assert np.array_equal(a.peak_error_rad[:4], b.peak_error_rad)
    assert np.array_equal(a.power_saturation_s[:4], b.power_saturation_s)


@pytest.mark.parametrize('retries', [1, 2])
def test_a_lost_worker_is_retried_then_reported(retries: int) -> None:
    # the lost worker breaks the pool under the other tasks too: they are retried, only the
    # task that kills its worker every time is missing
    tasks = list(range(8))
    out = run_tasks(_die_on_two, tasks, Layout(LayoutKind.PROCESSES, 2, retries=retries))
    assert out.missing == (2,)
    assert out.results == [i * i if i != 2 else None for i in tasks]
    assert out.retried >= 1
    assert 'lost' in out.errors[0]


def test_tasks_that_shared_a_worker_with_the_culprit_are_kept() -> None:
    # One worker: the culprit (value 2, first in line) dies with the others queued on its
    # worker, twice, and Dask gives them all up (a death counts against every task the worker
    # held).  Tried again alone, the innocent ones are kept; only the culprit is missing.
    pytest.importorskip('distributed')
    dask = pytest.importorskip('dask')
    tasks = [2, 0, 1, 3]
    with (
        dask.config.set({'distributed.scheduler.allowed-failures': 1}),
        Runner(replace(parse_dask('local:1'), retries=0)) as runner,
    ):
        out = runner.run(_die_on_two, tasks)
    assert out.missing == (0,)
    assert out.results == [None, 0, 1, 9]
    assert out.errors[0].startswith('KilledWorker') and out.retried >= 1


@pytest.mark.parametrize(
    ('text', 'err'),
    [('local:x', 'local:N'), ('local:0', 'workers'), ('tcp://a b', 'scheduler address')],
)
def test_bad_dask_addresses(text: str, err: str) -> None:
    with pytest.raises(ConfigError, match=err):
        parse_dask(text)


def test_unreachable_scheduler_is_a_config_error() -> None:
    with (
        pytest.raises(ConfigError, match='cannot reach the Dask scheduler'),
        Runner(parse_dask('tcp://127.0.0.1:1')),
    ):
        pass
