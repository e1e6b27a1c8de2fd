"""Tests of the frequency-domain analysis (servo_ros.core.analysis)."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import control
import numpy as np
import pytest
from numpy.typing import NDArray
from scipy.optimize import brentq

from servo_ros.core.analysis import (
    LoopAnalysis,
    analyze,
    closed_loop_response,
    continuous_loop,
    open_loop_response,
)
from servo_ros.core.params import (
    DerivativeKind,
    Discretization,
    IntegralForm,
    LoopParams,
)

C128 = NDArray[np.complex128]

# Phase margins are read by linear interpolation of the unwrapped phase on the 40000-point
# geometric grid of analyze(): spacing d(ln w) = ln(1e8)/40000 = 4.6e-4 (continuous grid),
# interpolation error <= d(ln w)^2/8 max|phi''| ~ 3e-8 rad = 2e-6 deg.  Crossover and
# phase-crossing frequencies are refined by Brent's method (xtol 1e-12, rtol 1e-13).
PM_TOL_DEG = 1e-5
W_RTOL = 1e-9


def _continuous_tf(params: LoopParams) -> control.TransferFunction:
    """L(s) = Km/J Kg G(s) D(s)/s^2 with python-control (test-local, from the block list)."""
    s = control.tf('s')
    ip = params.effective_integral
    if ip.form is IntegralForm.FULL:
        g = ip.gain * (ip.tau_zero * s + 1) / (ip.tau_pole * s + 1)
    else:
        g = ip.feedthrough + 1 / (ip.r1c * s)
    d = params.derivative
    if d.kind is DerivativeKind.IDEAL_PD:
        dd = 1 + d.td * s
    else:
        dd = ((1 + d.lead_a * d.lead_t * s) / (1 + d.lead_t * s)) ** d.lead_stages
    return params.plant.km_over_j * params.effective_kg * g * dd / s**2


def _sampled_reference(params: LoopParams, w: NDArray[np.float64]) -> C128:
    """The sampled loop from python-control's discretisation of each block (test-local).

    Every block is discretised on its own (ZOH for the plant paths and the integral
    correction, Tustin prewarped or ZOH for the lead stage) and evaluated at
    z = exp(j w h); the product avoids high-order polynomials, which lose all accuracy.
    """
    s = control.tf('s')
    h = params.sample_period
    z = np.exp(1j * w * h)
    ip = params.effective_integral
    if ip.form is IntegralForm.FULL:
        g_ct = ip.gain * (ip.tau_zero * s + 1) / (ip.tau_pole * s + 1)
    else:
        g_ct = ip.feedthrough + 1 / (ip.r1c * s)
    b = params.plant.km_over_j
    g = control.sample_system(g_ct, h, 'zoh')(z)
    p_theta = control.sample_system(b / s**2, h, 'zoh')(z)
    d = params.derivative
    if d.kind is DerivativeKind.IDEAL_PD:
        path = p_theta + d.td * control.sample_system(b / s, h, 'zoh')(z)
    else:
        stage = (1 + d.lead_a * d.lead_t * s) / (1 + d.lead_t * s)
        if params.discretization is Discretization.TUSTIN:
            sd = control.sample_system(
                stage, h, 'tustin', prewarp_frequency=params.prewarp_frequency
            )
        else:
            sd = control.sample_system(stage, h, 'zoh')
        path = sd(z) ** d.lead_stages * p_theta
    out: C128 = params.effective_kg * g * path
    if params.computation_delay:
        out = out / z
    return out


def _variants(default: LoopParams, paper: LoopParams) -> list[LoopParams]:
    return [
        default,
        paper,
        replace(default, computation_delay=True),
        replace(default, discretization=Discretization.ZOH),
        replace(paper, integral=replace(paper.integral, form=IntegralForm.FULL)),
        replace(default, sample_period=4e-3),
    ]


def test_continuous_response_equals_python_control(
    default_loop: LoopParams, paper_loop: LoopParams, conventional_loop: LoopParams
) -> None:
    w = np.geomspace(1e-2, 1e4, 300)
    for params in (default_loop, paper_loop, conventional_loop):
        ref = _continuous_tf(params)(1j * w)
        got = open_loop_response(params, w, sampled=False)
        np.testing.assert_allclose(got, ref, rtol=1e-12)


def test_sampled_response_equals_blockwise_python_control(
    default_loop: LoopParams, paper_loop: LoopParams
) -> None:
    for params in _variants(default_loop, paper_loop):
        w = np.geomspace(1.0, 0.9 * math.pi / params.sample_period, 300)
        # python-control evaluates each block as a polynomial ratio: the double root z = 1
        # of the ZOH plant loses eps/(w h)^2 relative (2e-16/1e-6 = 2e-10 at w = 1 rad/s) and
        # its zero z = -1 amplifies coefficient rounding by 1/|z + 1| towards Nyquist
        # (~1e-8 at 0.99 pi/h), so the comparison stops at 0.9 pi/h with rtol 1e-8
        np.testing.assert_allclose(
            open_loop_response(params, w), _sampled_reference(params, w), rtol=1e-8
        )


def test_sampled_lags_the_continuous_loop_by_the_holds(
    default_loop: LoopParams, paper_loop: LoopParams
) -> None:
    # Two held (ZOH) blocks are in cascade: the integral correction and the plant.  Each
    # lags by w h/2 where it behaves like an integrator (the plant always, the integral stage
    # below its zero 1/0.22 rad/s), so arg(L_sampled/L) lies between -w h/2 and -w h, and
    # |L_sampled/L| = 1 + O(w h); Tustin lead stages add no lag at the prewarp point.
    for params in (default_loop, paper_loop):
        h = params.sample_period
        for w in (0.05, 0.5, 5.0, 30.0, 100.0, 300.0):
            ratio = complex(
                open_loop_response(params, np.array([w]))[0]
                / open_loop_response(params, np.array([w]), sampled=False)[0]
            )
            assert -1.1 * w * h <= np.angle(ratio) <= -0.45 * w * h
            assert abs(abs(ratio) - 1.0) <= w * h


@pytest.mark.parametrize('sampled', [True, False])
@pytest.mark.parametrize('which', ['default', 'paper', 'conventional'])
def test_crossover_and_phase_margin_definitions(
    which: str, sampled: bool, request: pytest.FixtureRequest
) -> None:
    params: LoopParams = request.getfixturevalue(f'{which}_loop')
    a = analyze(params, sampled=sampled)
    assert isinstance(a, LoopAnalysis)
    assert a.sampled is sampled
    lc = complex(open_loop_response(params, np.array([a.crossover]), sampled=sampled)[0])
    assert abs(lc) == pytest.approx(1.0, abs=1e-9)
    assert a.phase_margin_deg == pytest.approx(180.0 + math.degrees(np.angle(lc)), abs=PM_TOL_DEG)
    # the crossover is the last |L| = 1 crossing: |L| < 1 above it on a grid
    hi = 0.99 * math.pi / params.sample_period if sampled else 1e4
    w = np.geomspace(a.crossover * 1.001, hi, 2000)
    assert np.all(np.abs(open_loop_response(params, w, sampled=sampled)) < 1.0)


@pytest.mark.parametrize('which', ['default', 'paper', 'conventional'])
def test_continuous_margins_equal_python_control(
    which: str, request: pytest.FixtureRequest
) -> None:
    params: LoopParams = request.getfixturevalue(f'{which}_loop')
    a = analyze(params, sampled=False)
    gm, pm, _sm, wpc, wgc, _wms = control.stability_margins(_continuous_tf(params))
    assert a.crossover == pytest.approx(wgc, rel=W_RTOL)
    assert a.phase_margin_deg == pytest.approx(pm, abs=PM_TOL_DEG)
    # the loop is conditionally stable: the only phase crossing lies below the crossover and
    # python-control reports it as gm < 1 (a gain *reduction* margin)
    assert wpc < a.crossover
    assert gm < 1.0
    assert a.phase_crossover_low == pytest.approx(wpc, rel=1e-8)
    assert a.gain_reduction_margin_db == pytest.approx(-20.0 * math.log10(gm), abs=1e-6)
    assert math.isnan(a.phase_crossover_high)
    assert a.gain_margin_db == math.inf


# analyze() as it was before python-control took over the continuous margins and bandwidth
# (hand-written grid + Brent refinement, commit 6525d85), printed with repr: (crossover,
# phase margin, gain-reduction margin, low phase crossing, -3 dB bandwidth, double-ten
# bandwidth, resonance peak).  No upper phase crossing in the continuous loops.
PREVIOUS_CONTINUOUS = {
    'default': (35.10593754996376, 66.03997418104916, 17.761809875139562, 7.537165366023572,
                62.48632997939798, 6.409299523920789, 3.012341931939674),
    'paper': (34.40389215151584, 66.26636442429381, 20.40775607276672, 6.741998624632424,
              45.69438405672793, 6.58261367639354, 2.458501461306607),
    'conventional': (35.10593754996383, 66.03997418104916, 17.761809875139562,
                     7.537165366023572, 62.486329979398015, 6.409299523920789,
                     3.012341931939674),
}  # fmt: skip
# the sampled analysis at the same commit (still hand-written: the module docstring says
# why), with the upper gain margin and phase crossing
PREVIOUS_SAMPLED = {
    'default': (35.0, 64.99999999999852, 17.654503782405186, 7.5767403171813426,
                64.42517527464724, 6.407083121007365, 3.054016573391581, 31.921425679728586,
                412.7766048172778),
    'paper': (34.33497070605699, 65.22225051623462, 20.311064051529577, 6.774343787545865,
              46.348400764129345, 6.578038261104814, 2.497810027754633, math.inf, math.nan),
}  # fmt: skip


def _check_previous(a: LoopAnalysis, prev: tuple[float, ...]) -> None:
    wc, pm, grm, w_lo, bw, dt, peak = prev[:7]
    assert a.crossover == pytest.approx(wc, rel=W_RTOL)
    assert a.phase_margin_deg == pytest.approx(pm, abs=PM_TOL_DEG)
    # the tolerances of test_continuous_margins_equal_python_control
    assert a.gain_reduction_margin_db == pytest.approx(grm, abs=1e-6)
    assert a.phase_crossover_low == pytest.approx(w_lo, rel=1e-8)
    # |T| = 1/sqrt(2) to 1e-9 (test_bandwidth_and_resonance) on a slope |T|/w ~ 1e-2 s/rad
    # moves the -3 dB frequency by ~1e-7 rad/s: rel 1e-9 of 50-65 rad/s
    assert a.bandwidth == pytest.approx(bw, rel=1e-9)
    assert a.double_ten_bandwidth == pytest.approx(dt, rel=1e-9)
    assert a.resonance_db == pytest.approx(peak, abs=1e-6)


@pytest.mark.parametrize('which', ['default', 'paper', 'conventional'])
def test_continuous_analysis_equals_previous_values(
    which: str, request: pytest.FixtureRequest
) -> None:
    params: LoopParams = request.getfixturevalue(f'{which}_loop')
    a = analyze(params, sampled=False)
    _check_previous(a, PREVIOUS_CONTINUOUS[which])
    assert math.isnan(a.phase_crossover_high)
    assert a.gain_margin_db == math.inf


@pytest.mark.parametrize('which', ['default', 'paper'])
def test_sampled_analysis_equals_previous_values(
    which: str, request: pytest.FixtureRequest
) -> None:
    params: LoopParams = request.getfixturevalue(f'{which}_loop')
    a = analyze(params)
    prev = PREVIOUS_SAMPLED[which]
    _check_previous(a, prev)
    gm, w_hi = prev[7:]
    if math.isnan(w_hi):
        assert math.isnan(a.phase_crossover_high)
        assert a.gain_margin_db == math.inf
    else:
        assert a.phase_crossover_high == pytest.approx(w_hi, rel=1e-8)
        assert a.gain_margin_db == pytest.approx(gm, abs=1e-6)


def test_continuous_loop_equals_the_previous_direct_formula(
    default_loop: LoopParams, paper_loop: LoopParams, conventional_loop: LoopParams
) -> None:
    # the hand-written L(jw) that continuous_loop() replaced, block by block in complex
    # arithmetic; rtol 1e-12 as in test_continuous_response_equals_python_control
    w = np.geomspace(1e-2, 1e4, 300)
    s = 1j * w
    for params in (default_loop, paper_loop, conventional_loop):
        ip = params.effective_integral
        if ip.form is IntegralForm.FULL:
            g = ip.gain * (ip.tau_zero * s + 1.0) / (ip.tau_pole * s + 1.0)
        else:
            g = ip.feedthrough + 1.0 / (ip.r1c * s)
        d = params.derivative
        if d.kind is DerivativeKind.IDEAL_PD:
            dd = 1.0 + d.td * s
        else:
            dd = ((1.0 + d.lead_a * d.lead_t * s) / (1.0 + d.lead_t * s)) ** d.lead_stages
        direct = params.plant.km_over_j * params.effective_kg * g * dd / (s * s)
        np.testing.assert_allclose(continuous_loop(params)(s), direct, rtol=1e-12)
        got = open_loop_response(params, w, sampled=False)
        np.testing.assert_allclose(got, direct, rtol=1e-12)


@pytest.mark.parametrize('which', ['default', 'paper'])
def test_sampled_phase_crossings(which: str, request: pytest.FixtureRequest) -> None:
    params: LoopParams = request.getfixturevalue(f'{which}_loop')
    a = analyze(params)
    lo = complex(open_loop_response(params, np.array([a.phase_crossover_low]))[0])
    # arg L = -180 deg (mod 360) at the crossing
    assert abs(math.remainder(math.degrees(np.angle(lo)) + 180.0, 360.0)) <= 1e-6
    assert a.gain_reduction_margin_db == pytest.approx(20.0 * math.log10(abs(lo)), abs=1e-9)
    assert a.gain_reduction_margin_db > 0.0
    if math.isnan(a.phase_crossover_high):
        assert a.gain_margin_db == math.inf
    else:
        hi = complex(open_loop_response(params, np.array([a.phase_crossover_high]))[0])
        assert abs(math.remainder(math.degrees(np.angle(hi)) + 180.0, 360.0)) <= 1e-6
        assert a.gain_margin_db == pytest.approx(-20.0 * math.log10(abs(hi)), abs=1e-9)
        assert a.crossover < a.phase_crossover_high < math.pi / params.sample_period


@pytest.mark.parametrize('sampled', [True, False])
@pytest.mark.parametrize('which', ['default', 'paper'])
def test_double_ten_bandwidth_definition(
    which: str, sampled: bool, request: pytest.FixtureRequest
) -> None:
    params: LoopParams = request.getfixturevalue(f'{which}_loop')
    a = analyze(params, sampled=sampled)
    wdt = a.double_ten_bandwidth
    assert 0.0 < wdt < a.crossover

    def violation(w: NDArray[np.float64]) -> NDArray[np.float64]:
        T = closed_loop_response(params, w, sampled=sampled)
        out: NDArray[np.float64] = np.maximum(
            np.abs(np.abs(T) - 1.0) - 0.1, np.abs(np.angle(T)) - math.radians(10.0)
        )
        return out

    # Zhang et al. 2001's "double ten": amplitude error <= 10 % and phase error <= 10 deg up to wdt
    assert abs(violation(np.array([wdt]))[0]) <= 1e-9
    assert np.all(violation(np.geomspace(1e-3, wdt * (1 - 1e-7), 3000)) <= 0.0)
    assert violation(np.array([wdt * 1.001]))[0] > 0.0


@pytest.mark.parametrize('which', ['default', 'paper'])
def test_bandwidth_and_resonance(which: str, request: pytest.FixtureRequest) -> None:
    params: LoopParams = request.getfixturevalue(f'{which}_loop')
    a = analyze(params)
    tb = complex(closed_loop_response(params, np.array([a.bandwidth]))[0])
    assert abs(tb) == pytest.approx(1.0 / math.sqrt(2.0), abs=1e-9)
    w = np.geomspace(1e-3, 0.99 * math.pi / params.sample_period, 20000)
    T = np.abs(closed_loop_response(params, w))
    assert np.all(T[w > a.bandwidth * 1.001] < 1.0 / math.sqrt(2.0))
    # the peak: the reported one is the max of a 40000-point grid, this grid has 20000
    peak_db = 20.0 * math.log10(float(np.max(T)))
    assert a.resonance_db >= peak_db - 1e-6
    assert a.resonance_db == pytest.approx(peak_db, abs=1e-3)


def _paper_l(w: float, *, full: bool) -> complex:
    """Wang 1979 loop: L(jw) = 0.46*356*(1 + 0.1 jw) G(jw)/(jw)^2, G from eq. (4)-(5) or G(s)."""
    s = 1j * w
    g = 200.0 * (0.22 * s + 1.0) / (22.0 * s + 1.0) if full else 2.0 + 1.0 / (0.11 * s)
    return 0.46 * 356.0 * (1.0 + 0.1 * s) * g / (s * s)


@pytest.mark.parametrize('full', [False, True])
def test_paper_crossover_and_phase_margin_by_independent_formula(
    paper_loop: LoopParams, full: bool
) -> None:
    params = paper_loop
    if full:
        params = replace(params, integral=replace(params.integral, form=IntegralForm.FULL))
    wc = brentq(lambda w: abs(_paper_l(w, full=full)) - 1.0, 1.0, 1e3, xtol=1e-14)
    pm = 180.0 + math.degrees(np.angle(_paper_l(wc, full=full)))
    a = analyze(params, sampled=False)
    # computed: wc = 34.404 rad/s, PM = 66.27 deg (R3 neglected) / 66.34 deg (full G(s))
    assert a.crossover == pytest.approx(wc, rel=W_RTOL)
    assert a.phase_margin_deg == pytest.approx(pm, abs=PM_TOL_DEG)
    assert 34.0 < wc < 35.0
    assert 66.0 < pm < 66.5


def test_allocation_does_not_change_the_linear_loop(
    default_loop: LoopParams, conventional_loop: LoopParams
) -> None:
    # Wang 1979 sec. III: moving the static gain between amplifier and integral stage leaves
    # the linear loop unchanged; only the saturation behaviour differs
    w = np.geomspace(1e-2, 3000.0, 200)
    for sampled in (True, False):
        np.testing.assert_allclose(
            open_loop_response(conventional_loop, w, sampled=sampled),
            open_loop_response(default_loop, w, sampled=sampled),
            rtol=1e-12,
        )
    a, b = analyze(default_loop), analyze(conventional_loop)
    assert b.crossover == pytest.approx(a.crossover, rel=W_RTOL)
    assert b.phase_margin_deg == pytest.approx(a.phase_margin_deg, abs=PM_TOL_DEG)
    # the poles are those of similar matrices (x1 = Kg delta is rescaled by K = 200)
    np.testing.assert_allclose(
        np.sort_complex(np.array(b.poles_continuous)),
        np.sort_complex(np.array(a.poles_continuous)),
        rtol=1e-9,
    )


def test_discrete_poles_do_not_depend_on_the_allocation(
    default_loop: LoopParams, conventional_loop: LoopParams
) -> None:
    a, b = analyze(default_loop), analyze(conventional_loop)
    np.testing.assert_allclose(
        np.sort_complex(np.array(b.poles_discrete)),
        np.sort_complex(np.array(a.poles_discrete)),
        rtol=1e-9,
    )
    assert b.spectral_radius == pytest.approx(a.spectral_radius, rel=1e-9)


def test_poles_and_to_dict(default_loop: LoopParams) -> None:
    a = analyze(default_loop)
    assert len(a.poles_continuous) == default_loop.n_states
    assert all(p.real < 0.0 for p in a.poles_continuous)
    assert a.spectral_radius == pytest.approx(max(abs(p) for p in a.poles_discrete), rel=1e-15)
    assert a.spectral_radius < 1.0
    d = a.to_dict()
    back = json.loads(json.dumps(d))
    assert back['crossover'] == a.crossover
    p0 = a.poles_continuous[0]
    assert back['poles_continuous'][0] == [p0.real, p0.imag]
