"""Tests of servo_ros.core.lead (Zhang et al. 2001, Zhang, Yao, Meng 2001)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from servo_ros.core.lead import (
    EQ11_N,
    FIG2_N_OPT,
    FIG2_STEP_GAIN_DB,
    PRINTED_EQ11,
    LeadDesign,
    LeadStage,
    cost_index,
    cost_index_cascade,
    default_concern_frequency,
    identical_stages,
    magnitude_rise_db,
    min_order,
    optimal_order,
    reproduce_eq11,
    reproduce_fig2,
    stage_from_center,
    stage_ratio,
    verify_theorem1,
    verify_theorem2,
)
from servo_ros.errors import ConfigError

WM = 2.0 * math.pi * 40.0  # 40 Hz crossover of Zhang et al. 2001 Fig. 2 and Sec. 4 [rad/s]
PHI120 = math.radians(120.0)
PHI108 = math.radians(108.0)
# Tight tolerance for identities that hold exactly in real arithmetic (double rounding only).
EXACT = 1e-12


# --- single stage: geometry of eq. (1) -------------------------------------------------------


@pytest.mark.parametrize(('a', 'T'), [(1.5, 0.01), (2.1651807, 0.0027), (10.0, 1e-4), (50.0, 2.0)])
def test_stage_phase_at_centre_is_phi_m_and_is_the_maximum(a: float, T: float) -> None:
    s = LeadStage(a=a, T=T)
    g = s.frequency_response(s.omega_m)
    assert np.angle(g) == pytest.approx(s.phi_m, abs=EXACT)
    assert abs(g) == pytest.approx(math.sqrt(a), rel=EXACT)  # geometric mean of 1 and a
    w = s.omega_m * np.array([0.9, 0.99, 1.01, 1.1])
    assert np.all(np.angle(s.frequency_response(w)) < s.phi_m)


def test_stage_fields_and_polynomials() -> None:
    s = LeadStage(a=4.0, T=0.5)
    assert s.aT == 2.0
    assert s.omega_m == pytest.approx(1.0)  # 1/(0.5 * 2)
    assert s.phi_m == pytest.approx(math.asin(3.0 / 5.0), abs=EXACT)
    assert s.num == (2.0, 1.0) and s.den == (0.5, 1.0)
    w = np.array([0.1, 1.0, 7.0])
    ratio = np.polyval(s.num, 1j * w) / np.polyval(s.den, 1j * w)
    assert np.allclose(s.frequency_response(w), ratio, rtol=EXACT)


@pytest.mark.parametrize('phi', [0.01, 0.3, math.radians(21.6), 1.5])
def test_stage_ratio_inverts_phi_m(phi: float) -> None:
    # Theorem 1: a = (1 + sin)/(1 - sin) is the inverse of phi_m = arcsin((a-1)/(a+1)).
    st = stage_from_center(stage_ratio(phi), WM)
    assert st.phi_m == pytest.approx(phi, rel=1e-12)
    assert st.omega_m == pytest.approx(WM, rel=EXACT)
    assert math.isclose(st.T, 1.0 / (math.sqrt(st.a) * WM), rel_tol=EXACT)  # eq. (2)


# --- cascade ---------------------------------------------------------------------------------


@pytest.mark.parametrize(('phi0_deg', 'n'), [(60.0, 1), (108.0, 5), (120.0, 5), (170.0, 2)])
def test_cascade_phase_at_centre_is_phi0(phi0_deg: float, n: int) -> None:
    phi0 = math.radians(phi0_deg)
    d = identical_stages(phi0, WM, n)
    assert d.n == n and len(set(d.stages)) == 1
    assert float(d.phase_rad(WM)) == pytest.approx(phi0, abs=1e-12)
    # eq. (8) as intended: A(omega_m) = n * 20 log10 sqrt(a) = 10 n log10 a.
    assert float(d.magnitude_db(WM)) == pytest.approx(10.0 * n * math.log10(d.stages[0].a))
    w = WM * np.array([0.1, 1.0, 3.0, 30.0])
    poly = np.polyval(d.num, 1j * w) / np.polyval(d.den, 1j * w)
    assert np.allclose(d.frequency_response(w), poly, rtol=1e-10)
    assert d.num[-1] == 1.0 and d.den[-1] == 1.0 and len(d.num) == n + 1


def test_magnitude_rise_matches_frequency_response_for_unequal_stages() -> None:
    a = (1.3, 2.0, 7.5)
    stages = tuple(stage_from_center(x, WM) for x in a)
    d = LeadDesign(stages=stages, phi0=sum(s.phi_m for s in stages), omega_m=WM)
    for w in (0.5 * WM, WM, 3.0 * WM):
        assert magnitude_rise_db(a, WM, w) == pytest.approx(float(d.magnitude_db(w)), rel=1e-12)


def test_min_order_and_concern_frequency() -> None:
    assert [min_order(math.radians(x)) for x in (45, 89.9, 90, 120, 179.9, 180)] == [
        1,
        1,
        2,
        2,
        2,
        3,
    ]
    assert default_concern_frequency(WM) == pytest.approx(3.0 * WM)  # Zhang et al. 2001 Sec. 3


# --- eq. (10) --------------------------------------------------------------------------------


@pytest.mark.parametrize('n', [2, 5, 9])
def test_cost_index_first_term_is_one_stage_magnitude(n: int) -> None:
    # The printed eq. (10) first term equals 20 log10 |G_i(j omega)| of ONE stage; the
    # cascade variant is n times that.  Both checked against the frequency response.
    w = 3.0 * WM
    d = identical_stages(PHI120, WM, n)
    one = 20.0 * math.log10(abs(complex(d.stages[0].frequency_response(w))))
    assert cost_index(n, w, phi0=PHI120, omega_m=WM) == pytest.approx(one + 1.5 * n, rel=1e-12)
    casc = cost_index_cascade(n, w, phi0=PHI120, omega_m=WM, weight_db=0.7)
    assert casc == pytest.approx(float(d.magnitude_db(w)) + 0.7 * n, rel=1e-12)


def test_fig2_printed_eq10_gives_n5() -> None:
    # Zhang et al. 2001 Fig. 2(a): omega_m = 40 Hz, omega0 = 120 Hz, phi0 = 120 deg -> n = 5.
    r = reproduce_fig2('printed')
    assert r.ratio == pytest.approx(3.0, rel=EXACT)  # 120 Hz / 40 Hz, unit-free
    assert r.n_opt == FIG2_N_OPT and not r.at_boundary
    assert r.n_values[0] == 2 and len(r.table) == len(r.n_values)
    j = dict(zip(r.n_values, r.cost, strict=True))
    assert j[4] > j[5] < j[6]


def test_fig2_cascade_variant_gives_n3_not_n5() -> None:
    # With the whole cascade's rise in J (n times the printed first term) the optimum moves
    # to n = 3: the cascade rise falls by < 1 dB per stage beyond n = 3 while each stage
    # costs 1.5 dB.  So the Fig. 2(a) claim is reproduced only by eq. (10) as printed.
    r = reproduce_fig2('cascade')
    assert r.n_opt == 3
    assert r.decrements_db[r.n_values.index(3)] < 1.5


def test_fig2b_each_stage_beyond_5_gains_less_than_0p3_db() -> None:
    # Zhang et al. 2001 Fig. 2(b): for n >= 5 each extra stage lowers A(omega0) by < 0.3 dB.
    r = reproduce_fig2()
    assert r.gain_beyond(5) < FIG2_STEP_GAIN_DB
    assert r.decrements_db[r.n_values.index(4)] > FIG2_STEP_GAIN_DB  # so 5 is the threshold
    assert all(d > 0.0 for d in r.decrements_db)


def test_fig2_hz_rad_mixup_would_break_fig2b() -> None:
    # Mixing units (omega_m = 40 taken as rad/s, omega0 = 120 Hz converted: ratio 6 pi):
    # eq. (10) as printed still gives n = 5, but the 5 -> 6 gain exceeds 0.3 dB, contradicting
    # Fig. 2(b); with the unit-free ratio 3 both claims hold.
    r = optimal_order(PHI120, 40.0, 2.0 * math.pi * 120.0)
    assert r.n_opt == 5
    assert r.gain_beyond(5) > FIG2_STEP_GAIN_DB


# --- Theorems 1 and 2, numerically -----------------------------------------------------------


@pytest.mark.parametrize(
    ('phi0_deg', 'ratio', 'n'),
    [(120.0, 3.0, 5), (108.0, 3.0, 5), (170.0, 1.5, 2), (120.0, 10.0, 3)],
)
def test_theorem1_identical_split_beats_random_and_optimised_splits(
    phi0_deg: float, ratio: float, n: int
) -> None:
    phi0 = math.radians(phi0_deg)
    chk = verify_theorem1(phi0, WM, ratio * WM, n, samples=4000, seed=7)
    assert chk.n_feasible > 100
    assert chk.random_margin_db > 0.0  # no random split is better
    assert max(abs(x - phi0 / n) for x in chk.start_split) > 0.04  # started away (>2 deg)
    assert chk.optimiser_success
    # SLSQP with ftol 1e-15 on a smooth strictly convex problem: phi_i to ~1e-6 rad or better.
    assert chk.max_deviation_rad < 1e-6
    assert chk.optimiser_rise_db == pytest.approx(chk.identical_rise_db, abs=1e-9)
    assert chk.holds()


def test_theorem1_also_holds_below_centre() -> None:
    # Outside the paper's statement (omega0 > omega_m): still optimal, ln f is convex.
    assert verify_theorem1(PHI120, WM, 0.3 * WM, 4, samples=2000, seed=3).holds()


def test_theorem1_by_perturbation_through_frequency_response() -> None:
    # Independent of the module's rise formula: move lead between two stages and evaluate
    # the cascade |G(j omega)| from the stages' transfer functions.
    w = 3.0 * WM
    base = float(identical_stages(PHI120, WM, 5).magnitude_db(w))
    for delta in (1e-3, 0.05, 0.2):
        phis = [PHI120 / 5 + delta, PHI120 / 5 - delta] + [PHI120 / 5] * 3
        st = tuple(stage_from_center(stage_ratio(p), WM) for p in phis)
        d = LeadDesign(stages=st, phi0=PHI120, omega_m=WM)
        assert float(d.phase_rad(WM)) == pytest.approx(PHI120, abs=1e-12)
        assert float(d.magnitude_db(w)) > base


@pytest.mark.parametrize('ratio', [1.0, 3.0, 10.0, 100.0, 0.3])
def test_theorem2_rise_strictly_decreasing(ratio: float) -> None:
    # ratio 1 is the proof's case (eq. (8)); > 1 is the stated extension; 0.3 lies outside it.
    chk = verify_theorem2(PHI120, WM, ratio * WM, n_max=40)
    assert chk.n_values == tuple(range(2, 41))
    assert chk.strictly_decreasing


def test_theorem2_at_centre_matches_eq8_and_its_limit() -> None:
    # At omega_m: A = 10 n log10((1 + sin(phi0/n))/(1 - sin(phi0/n))) (eq. (8) as meant),
    # i.e. (10/ln 10) g(n) with g of eq. (9); as n -> inf, g(n) -> 2 phi0, so A decreases to
    # 20 phi0 / ln 10 from above.
    chk = verify_theorem2(PHI120, WM, WM, n_max=60)
    for n, a_db in zip(chk.n_values, chk.rise_db, strict=True):
        s = math.sin(PHI120 / n)
        assert a_db == pytest.approx(10.0 * n * math.log10((1 + s) / (1 - s)), rel=1e-12)
    limit = 20.0 * PHI120 / math.log(10.0)
    assert all(x > limit for x in chk.rise_db)
    assert chk.rise_db[-1] - limit < 0.01  # O(1/n^2) convergence: ~(phi0/n)^2/3 relative


# --- eq. (11): printed vs computed -----------------------------------------------------------


def test_eq11_order_from_eq10_is_5() -> None:
    # Sec. 4: phi0 = 108 deg at 40 Hz, no resonance -> omega = 3 omega_m, eq. (10) gives n = 5.
    assert reproduce_eq11().n_from_eq10 == EQ11_N == 5
    assert optimal_order(PHI108, WM, 3.0 * WM, variant='cascade').n_opt == 3


def test_eq11_computed_stage_versus_printed() -> None:
    e = reproduce_eq11()
    st = e.stage
    assert e.design.n == 5 and float(e.design.phase_rad(WM)) == pytest.approx(PHI108, abs=1e-12)
    # a = (1 + sin 21.6 deg)/(1 - sin 21.6 deg); T = 1/(sqrt(a) omega_m); aT = sqrt(a)/omega_m.
    s = math.sin(math.radians(21.6))
    assert st.a == pytest.approx((1 + s) / (1 - s), rel=EXACT)
    assert st.aT == pytest.approx(math.sqrt(st.a) / WM, rel=EXACT)
    paT, pT = PRINTED_EQ11
    half = 0.00005  # half a unit in the 2nd significant figure of 0.0057 and 0.0027
    # T: printed 0.0027, computed 0.002704 -> agrees to the printing precision.
    assert abs(st.T - pT) <= half and e.T_within_print
    # aT: printed 0.0057, computed 0.005855 (would print 0.0059): off by 2.7 %, i.e. more than
    # three times the rounding; the paper's value is not the Theorem-1 stage at 40 Hz.
    assert abs(st.aT - paT) > 3 * half and not e.aT_within_print
    assert abs(st.aT - 0.0059) <= half
    # The ratio a itself lies within the rounding of the printed pair:
    # 0.00565/0.00275 = 2.055 < a = 2.165 < 0.00575/0.00265 = 2.170.
    assert (paT - half) / (pT + half) < st.a < (paT + half) / (pT - half)


def test_eq11_printed_stages_lead_less_than_108_deg_at_40hz() -> None:
    e = reproduce_eq11()
    paT, pT = PRINTED_EQ11
    # Independent evaluation: phase of (1 + j 0.0057 w)/(1 + j 0.0027 w) at w = 2 pi 40.
    one = math.atan(paT * WM) - math.atan(pT * WM)
    assert e.printed_stage_phase == pytest.approx(one, abs=EXACT)
    assert e.printed_total_phase == pytest.approx(5 * one, abs=EXACT)
    assert math.degrees(e.printed_total_phase) < 108.0 - 3.0  # ~104.6 deg: 3.4 deg short
    # Centre of the printed stage 1/sqrt(0.0057 * 0.0027) ~ 254.9 rad/s ~ 40.6 Hz, a ~ 2.11.
    assert e.printed_center == pytest.approx(1.0 / math.sqrt(paT * pT), rel=EXACT)
    assert 40.5 < e.printed_center / (2 * math.pi) < 40.7
    assert e.printed_a == pytest.approx(paT / pT, rel=EXACT)
    # Over the rounding box the total lead spans ~101..108.3 deg: 108 deg only at the corner.
    lo, hi = e.printed_total_phase_range
    assert lo < e.printed_total_phase < hi
    assert math.degrees(lo) < 102.0 and 108.0 < math.degrees(hi) < 108.5


# --- validation ------------------------------------------------------------------------------


def _msg(exc: pytest.ExceptionInfo[ConfigError]) -> str:
    return str(exc.value)


def test_identical_stages_rejects_too_few_stages() -> None:
    with pytest.raises(ConfigError) as exc:
        identical_stages(math.pi, WM, 2)
    m = _msg(exc)
    assert "'phi0'" in m and "'n' = 2" in m and '(0, pi/2)' in m and 'n >= 3' in m
    assert isinstance(exc.value, ValueError)


@pytest.mark.parametrize(
    ('call', 'name', 'rng'),
    [
        (lambda: stage_ratio(math.pi / 2), 'phi_stage', '(0, 1.5708)'),
        (lambda: stage_ratio(0.0), 'phi_stage', '(0, 1.5708)'),
        (lambda: LeadStage(a=1.0, T=1.0), 'a', '(1, inf)'),
        (lambda: LeadStage(a=2.0, T=0.0), 'T', '> 0'),
        (lambda: LeadStage(a=float('nan'), T=1.0), 'a', 'finite'),
        (lambda: stage_from_center(2.0, -1.0), 'omega_m', '> 0'),
        (lambda: identical_stages(PHI120, WM, 0), 'n', '[1, 10000]'),
        (lambda: identical_stages(-1.0, WM, 3), 'phi0', '> 0'),
        (lambda: cost_index(5, WM, phi0=PHI120, omega_m=WM, weight_db=-1.0), 'weight_db', '[0'),
        (lambda: cost_index(5, 0.0, phi0=PHI120, omega_m=WM), 'omega', '> 0'),
        (lambda: optimal_order(PHI120, WM, WM, n_max=1), 'n_max', '[2, 10000]'),
        (lambda: magnitude_rise_db([2.0, 0.5], WM, WM), 'a_values', '(1, inf)'),
        (lambda: verify_theorem1(1.0, WM, WM, 1), 'n', '[2, 10000]'),
        (lambda: verify_theorem2(PHI120, WM, WM, n_max=2), 'n_max', '[3, 10000]'),
    ],
)
def test_validation_messages_name_parameter_and_range(call: object, name: str, rng: str) -> None:
    assert callable(call)
    with pytest.raises(ConfigError) as exc:
        call()
    assert f"'{name}'" in _msg(exc) and rng in _msg(exc)


def test_optimal_order_rejects_unknown_variant() -> None:
    with pytest.raises(ConfigError, match="'variant'"):
        optimal_order(PHI120, WM, WM, variant='total')  # type: ignore[arg-type]


def test_lead_design_rejects_inconsistent_fields() -> None:
    st = (stage_from_center(2.0, WM),)
    with pytest.raises(ConfigError, match="'phi0'"):
        LeadDesign(stages=st, phi0=st[0].phi_m + 1e-6, omega_m=WM)
    with pytest.raises(ConfigError, match="'omega_m'"):
        LeadDesign(stages=st, phi0=st[0].phi_m, omega_m=WM * (1 + 1e-6))
    with pytest.raises(ConfigError, match="'stages'"):
        LeadDesign(stages=(), phi0=0.5, omega_m=WM)
