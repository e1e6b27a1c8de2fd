"""The reproduction rows are computed from their inputs: change an input, the row follows.

Each test feeds a row builder of ``servo_ros.reproduction`` numbers of its own and checks the
printed text and the verdict against values worked out here by hand; a row typed as a fixed
string would keep its old text and fail.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from numpy.typing import NDArray

from servo_ros.core import fourier, tracking
from servo_ros.core import wang1979 as w
from servo_ros.core.simulate import ARCSEC
from servo_ros.reproduction import han1999, wang1979
from servo_ros.reproduction.rows import check, fmt, method

L = 2.0
EPS_R = 0.01
AMPLITUDE = math.radians(1.0)


def _first_order(w_: NDArray[np.float64]) -> NDArray[np.complex128]:
    """A closed loop 1/(1 + s/100): cheap, enough to build a spec (100 rad/s bandwidth)."""
    out: NDArray[np.complex128] = 1.0 / (1.0 + 1j * np.asarray(w_) / 100.0)
    return out


@pytest.fixture(scope='module')
def spec() -> tracking.TrackingSpec:
    prof = fourier.example_profile(amplitude=AMPLITUDE, l=L)
    return tracking.tracking_spec(prof, L, EPS_R, _first_order)


@pytest.fixture(scope='module')
def ramp() -> tracking.TrackingSpec:
    return tracking.tracking_spec(lambda x: 0.01 * np.asarray(x), L, EPS_R, _first_order)


def _cmp(deviation: float, tail: float) -> tracking.SimulationComparison:
    return tracking.SimulationComparison(
        period=2 * L,
        t_start=0.0,
        t_end=4 * L,
        measured_max_error=40.0 * ARCSEC,
        measured_max_error_full=41.0 * ARCSEC,
        predicted_max_error=42.0 * ARCSEC,
        waveform_max_deviation=deviation * ARCSEC,
        tail_estimate=tail * ARCSEC,
        predicted_harmonic_error=30.0 * ARCSEC,
        harmonic_tail_estimate=1.0 * ARCSEC,
        first_interval_max_error=None,
        n_terms=14,
    )


def _row(rows: list, start: str):  # type: ignore[no-untyped-def,type-arg]
    (r,) = [r for r in rows if r.item.startswith(start)]
    return r


def test_budget_row_is_the_sum_of_two_thirds_not_two_thirds(
    spec: tracking.TrackingSpec, ramp: tracking.TrackingSpec
) -> None:
    s = replace(
        spec, truncation_error=11.05 * ARCSEC, harmonic_error=38.93 * ARCSEC,
        error_budget=49.98 * ARCSEC,
    )  # fmt: skip
    r = _row(han1999.spec_rows(s, _cmp(1.0, 2.0), ramp, double_ten=6.4), 'predicted')
    # eps_r Rmax = 1 % of 1 deg = 36 arcsec; the truncation and harmonic thirds allow 2/3 of it
    # (Rmax is the largest sample of the profile on the spec's grid: 2e-8 below the peak)
    assert spec.tolerance == pytest.approx(EPS_R * AMPLITUDE / 3.0, rel=1e-6)
    assert '38.93 + truncation 11.05 = 49.98 arcsec' in r.reason
    assert '2/3 of eps_r Rmax = 24 arcsec' in r.reason
    assert r.verdict == 'n/a'


def test_spec_row_compares_the_double_ten_bandwidth_with_omega_s(
    spec: tracking.TrackingSpec, ramp: tracking.TrackingSpec
) -> None:
    assert spec.omega_s is not None
    ws = spec.omega_s
    low = _row(han1999.spec_rows(spec, _cmp(1.0, 2.0), ramp, double_ten=0.5 * ws), 'does')
    high = _row(han1999.spec_rows(spec, _cmp(1.0, 2.0), ramp, double_ten=2.0 * ws), 'does')
    assert f'{0.5 * ws:.4g} rad/s is below omega_s' in low.reason
    assert f'{2.0 * ws:.4g} rad/s is not below omega_s' in high.reason
    # the thirds, each against eps_r Rmax / 3 = 12 arcsec
    bad = replace(spec, truncation_error=13.0 * ARCSEC, harmonic_error=5.0 * ARCSEC)
    r = _row(han1999.spec_rows(bad, _cmp(1.0, 2.0), ramp, double_ten=1.0), 'does')
    assert 'truncation 13 > 12 and harmonic 5 <= 12 arcsec (eps_r Rmax / 3 each' in r.reason


def test_simulation_row_verdict_follows_the_deviation(
    spec: tracking.TrackingSpec, ramp: tracking.TrackingSpec
) -> None:
    ok = _row(han1999.spec_rows(spec, _cmp(1.0, 2.0), ramp, double_ten=1.0), 'simulated')
    bad = _row(han1999.spec_rows(spec, _cmp(3.0, 2.0), ramp, double_ten=1.0), 'simulated')
    assert (ok.verdict, bad.verdict) == ('matches', 'differs')
    assert ok.computed == '40 arcsec'
    assert ok.printed == '42 arcsec (predicted, nu terms)'
    assert 'differ by 3 arcsec, beyond the 2 arcsec' in bad.reason


def test_absent_nu_and_bandwidth_do_not_raise(
    spec: tracking.TrackingSpec, ramp: tracking.TrackingSpec
) -> None:
    none = replace(spec, nu=None, omega_s=None, omega_h=None, bandwidth_ok=True)
    rows = han1999.spec_rows(none, _cmp(1.0, 2.0), ramp, double_ten=1.0)
    assert _row(rows, 'nu for').computed == 'none'
    assert _row(rows, 'omega_s').computed == 'none rad/s'
    no_h = replace(spec, omega_h=None, bandwidth_ok=True)
    r = _row(han1999.spec_rows(no_h, _cmp(1.0, 2.0), ramp, double_ten=1.0), 'omega_s')
    assert 'stays above -3 dB' in r.reason


def test_row_helpers() -> None:
    assert fmt(None) == 'none'
    assert fmt(None, none='not reached') == 'not reached'
    assert fmt(21.9911, '.4g') == '21.99'
    assert check('p', 'i', 'a', 'b', True, why_match='m', why_differ='d').verdict == 'matches'
    r = check('p', 'i', 'a', 'b', False, why_match='m', why_differ='d')
    assert (r.verdict, r.reason) == ('differs', 'd')
    assert method('p', 'i', 'c', 'r').verdict == 'n/a'


def test_eq31_verdict_is_computed() -> None:
    chk = w.check_printed_p()
    pp = np.asarray(w.P_PRINTED)
    differs = wang1979.p_row(w.p_eq26(), pp, chk)
    assert differs.verdict == 'differs'
    assert differs.printed == 'P11 = 1.3630, P22 = 7.2200'  # Wang 1979 eq. (31)
    # a P equal to the printed one to 4 decimals matches
    near = pp + 4e-5
    assert wang1979.p_row(near, pp, chk).verdict == 'matches'
    assert wang1979.p_row(pp + np.diag([0.0, 6e-5, 0.0]), pp, chk).verdict == 'differs'


def test_plane_rows_give_each_p_its_reason() -> None:
    eq26 = wang1979.plane_row(0.0, 40.0, 'P_eq26', 18.7)
    printed = wang1979.plane_row(6.0, 80.0, 'P_printed', 90.8)
    assert (eq26.verdict, printed.verdict) == ('differs', 'differs')
    assert 'printed V' not in eq26.reason
    assert 'eq. (26)' in eq26.reason
    assert eq26.reason.startswith('below the reading')
    assert 'printed V' in printed.reason
    assert printed.reason.startswith('above the reading')
    # 10 % of a figure reading: 36 and 44 are in, 35.9 is out
    assert wang1979.plane_row(0.0, 40.0, 'P_eq26', 36.0).verdict == 'matches'
    assert wang1979.plane_row(0.0, 40.0, 'P_eq26', 44.0).verdict == 'matches'
    assert wang1979.plane_row(0.0, 40.0, 'P_eq26', 35.9).verdict == 'differs'


def test_region_row_reason_follows_the_side() -> None:
    low = wang1979.region_row('P_eq26', 15.4)
    high = wang1979.region_row('P_eq26', 50.0)
    assert low.verdict == high.verdict == 'differs'
    assert 'off the two planes' in low.reason
    assert 'above' in high.reason
    assert wang1979.region_row('P_printed', 36.42).verdict == 'matches'
