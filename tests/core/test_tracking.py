"""Tests of servo_ros.core.tracking (Han 1999 eq. (8)-(17))."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy import signal

from servo_ros.core.fourier import example_profile, odd_extension, partial_sum
from servo_ros.core.tracking import (
    closed_loop_bandwidth,
    compare_with_simulation,
    delta_max_allowed,
    en_exact,
    en_small_phase,
    first_order_loop,
    harmonic_error_waveform,
    harmonic_errors,
    response_series,
    tracking_spec,
)
from servo_ros.errors import ConfigError

L = 2.0
W = math.pi / L


def unity(w: np.ndarray) -> np.ndarray:
    return np.ones_like(w, dtype=np.complex128)


def second_order(wn: float, zeta: float):  # type: ignore[no-untyped-def]
    def T(w: np.ndarray) -> np.ndarray:
        s = 1j * w
        return np.asarray(wn**2 / (s * s + 2.0 * zeta * wn * s + wn**2), dtype=np.complex128)

    return T


def parabola(t: np.ndarray) -> np.ndarray:
    return t * (L - t)


def test_unity_loop_has_no_harmonic_error() -> None:
    p = example_profile()
    spec = tracking_spec(p, p.l, 0.01, unity)
    assert spec.nu is not None and spec.meets_spec
    assert np.all(spec.delta == 0.0) and np.all(spec.phi == 0.0) and np.all(spec.E == 0.0)
    assert spec.harmonic_error <= 1e-15 * spec.rmax
    assert spec.predicted_max_error == pytest.approx(spec.truncation_error, rel=1e-9)
    assert spec.omega_s == pytest.approx(spec.nu * math.pi / p.l, rel=1e-15)
    assert spec.omega_h is None and spec.bandwidth_ok
    # T = 1: the steady part of the third term is the l1 tail of b_N, N = nu+1..nu_max = 200
    tail = float(np.sum(np.abs(p.coefficients(200)[spec.nu :])))
    assert spec.third_steady_estimate == pytest.approx(tail, rel=1e-9)


def test_eq15_amplitude_and_phase_identity() -> None:
    # eq. (15) rewrites s_nu(R) - s_nu(C); E_N = b_N |1 - T| and theta_N = arg(1 - T)
    b = example_profile().coefficients(12)
    T = second_order(9.0, 0.3)
    h = harmonic_errors(b, L, T)
    tn = T(np.arange(1, 13) * W)
    assert np.max(np.abs(h.E - b * np.abs(1.0 - tn))) <= 1e-15
    t = np.linspace(0.0, 3.0 * L, 1201)
    direct = partial_sum(b, L, t) - response_series(h, t)
    assert np.max(np.abs(harmonic_error_waveform(h, t) - direct)) <= 1e-15
    assert np.max(np.abs(np.tan(h.theta_paper) - np.tan(h.theta))) <= 1e-9
    # near resonance g cos(phi) > 1: the printed arctan picks the wrong branch (off by pi)
    wrong = (1.0 - h.gain * np.cos(h.phi)) < 0.0
    assert np.any(wrong)
    diff = np.abs(h.theta[wrong] - h.theta_paper[wrong])
    assert np.allclose(diff, math.pi, atol=1e-12)


def test_small_phase_limit_of_en() -> None:
    # E = b sqrt(D^2 + 2 g (1 - cos phi)) with g = 1 - D; sqrt(D^2 + x) - D <= x / (2D)
    b, d = 0.7, 0.02
    g = 1.0 - d
    assert en_exact(b, d, 0.0) == pytest.approx(en_small_phase(b, d), rel=1e-15)
    prev = math.inf
    for phi in (1e-1, 1e-2, 1e-3, 1e-4, 1e-6):
        gap = abs(float(en_exact(b, d, phi)) - float(en_small_phase(b, d)))
        assert gap <= b * g * phi * phi / (2.0 * d) * (1.0 + 1e-9) + 4e-16 * b  # + rounding
        assert gap < prev
        prev = gap


def test_small_phase_never_overestimates() -> None:
    # |1 - T| >= |1 - |T|| (reverse triangle inequality): |b_N Delta_N| <= |E_N| for any loop
    rng = np.random.default_rng(2)
    b = rng.normal(size=200)
    tn = rng.uniform(0.0, 2.0, 200) * np.exp(1j * rng.uniform(-math.pi, math.pi, 200))
    e = en_exact(b, 1.0 - np.abs(tn), np.angle(tn))
    assert np.all(np.abs(en_small_phase(b, 1.0 - np.abs(tn))) <= np.abs(e) * (1 + 1e-12))


def test_bounds_chain_and_zero_phase_loop() -> None:
    # zero phase: T real and 0 <= T <= 1, so E_N = b_N Delta_N exactly
    p = example_profile()

    def zero_phase(w: np.ndarray) -> np.ndarray:
        return np.asarray(1.0 / (1.0 + (w / 300.0) ** 2), dtype=np.complex128)

    spec = tracking_spec(p, p.l, 0.01, zero_phase)
    assert spec.max_abs_phi == 0.0
    assert np.max(np.abs(spec.E - spec.E_small_phase)) <= 1e-18
    # triangle inequality chain of eq. (16)-(17); b_N of the bump satisfy |b_N| <= |b_1|
    assert spec.b1_dominant
    assert spec.harmonic_error <= spec.sum_abs_E * (1 + 1e-12)
    assert spec.sum_abs_E <= spec.bound_eq16 * (1 + 1e-12)
    assert spec.sum_abs_b_delta <= spec.bound_eq17 * (1 + 1e-12)
    assert spec.predicted_max_error <= spec.error_budget * (1 + 1e-12)
    assert spec.eq17_met == (spec.delta_max_actual <= spec.delta_max_allowed_eq17)
    # printed formula of eq. (17)
    nu = spec.nu
    assert nu is not None
    allowed = 0.01 * spec.rmax / (3.0 * nu * spec.b[0])
    assert spec.delta_max_allowed_eq17 == pytest.approx(allowed, rel=1e-15)
    assert delta_max_allowed(0.01, spec.rmax, nu, 0.0) == math.inf


def test_eq17_unsafe_for_first_order_loop_and_pure_sine() -> None:
    # R = A sin(w t): nu = 1; first-order loop with w/a = 0.14 gives Delta = 0.0097 < 0.01 =
    # eps_r/3, so eq. (17) passes, but the true error is A |1 - T| = A 0.14/sqrt(1.0196)
    amp, eps = 0.01, 0.03
    a = W / 0.14
    spec = tracking_spec(lambda t: amp * np.sin(W * t), L, eps, first_order_loop(a))
    assert spec.nu == 1
    assert spec.delta_max_actual == pytest.approx(1.0 - 1.0 / math.sqrt(1.0 + 0.14**2), rel=1e-12)
    assert spec.eq17_met and not spec.meets_spec
    exact = amp * 0.14 / math.sqrt(1.0 + 0.14**2)
    assert spec.harmonic_error == pytest.approx(exact, rel=1e-6)  # grid of 6401 points
    assert spec.sum_abs_E == pytest.approx(exact, rel=1e-12)
    assert spec.harmonic_error > 10.0 * spec.tolerance
    assert any('unsafe' in n for n in spec.notes)


def test_first_order_bandwidth() -> None:
    # -3 dB relative to |T(j w_lo)| = 1 - O((w_lo/a)^2)
    bw = closed_loop_bandwidth(first_order_loop(37.0), w_lo=1e-4, w_hi=1e4)
    assert bw == pytest.approx(37.0, rel=1e-9)
    assert closed_loop_bandwidth(first_order_loop(37.0), w_lo=0.01, w_hi=10.0) is None


def _simulate_first_order(profile, l: float, a: float, periods: int, dt: float):  # type: ignore[no-untyped-def]
    t = np.arange(0.0, periods * 2.0 * l + 0.5 * dt, dt)
    u = odd_extension(profile, l, t)
    _, y, _ = signal.lsim(([a], [1.0, a]), u, t)
    return t, np.asarray(y)


def test_first_order_prediction_matches_simulation() -> None:
    # R = t (l - t): b_N = 8 l^2 / (pi^3 N^3) (odd N); |R''| = 2 everywhere
    a, dt = 20.0, 1e-3
    T = first_order_loop(a)
    nu = tracking_spec(parabola, L, 0.01, T).nu
    assert nu is not None
    t, y = _simulate_first_order(parabola, L, a, 5, dt)
    cmp = compare_with_simulation(parabola, L, T, t, y, n_terms=nu)

    def tail(n0: int, n1: int) -> float:
        # sum_{n0<N<=n1} |T_N| |b_N| + sum_{N>n1} |b_N| (<= 8 l^2 / (2 pi^3 n1^2))
        n = np.arange(n0 + 1, n1 + 1, dtype=np.float64)
        bn = np.where(n % 2 == 1, 8.0 * L**2 / (math.pi**3 * n**3), 0.0)
        rest = 8.0 * L**2 / (2.0 * math.pi**3 * n1**2)
        return float(np.sum(bn * np.abs(T(n * W)))) + rest

    # the comparison's own tail estimate stops at 16 nu; the closed form bounds it
    assert cmp.tail_estimate <= tail(nu, 16 * nu)
    assert cmp.tail_estimate >= tail(nu, 16 * nu) - 8.0 * L**2 / (
        2.0 * math.pi**3 * (16 * nu) ** 2
    )
    # tolerance: the dropped harmonics N > nu, plus the lsim input interpolation error
    # ||h||_1 dt^2 max|R''| / 8 = dt^2 / 4, plus the transient exp(-a t_start) max|C|, rounding
    tol = tail(nu, 10**6) + dt * dt / 4.0 + math.exp(-a * cmp.t_start) + 1e-10
    assert cmp.waveform_max_deviation <= tol
    assert abs(cmp.measured_max_error - cmp.predicted_max_error) <= cmp.waveform_max_deviation
    # the loop sees the whole input: measured error = sum_N b_N (1 - T_N) sin(..), so it is
    # the harmonic prediction up to sum_{N>nu} |b_N| |1 - T_N| (<= tail with |1 - T| <= 1)
    n = np.arange(nu + 1, 10**6 + 1, dtype=np.float64)
    bn = np.where(n % 2 == 1, 8.0 * L**2 / (math.pi**3 * n**3), 0.0)
    harm_tail = float(np.sum(bn * np.abs(1.0 - T(n * W)))) + 8.0 * L**2 / (2 * math.pi**3 * 1e12)
    assert cmp.harmonic_tail_estimate <= harm_tail
    gap = abs(cmp.measured_max_error - cmp.predicted_harmonic_error)
    assert gap <= harm_tail + dt * dt / 4.0 + math.exp(-a * cmp.t_start) + 1e-10
    # with many harmonics the prediction is the simulation
    fine = compare_with_simulation(parabola, L, T, t, y, n_terms=1000, n_tail=1000)
    assert fine.waveform_max_deviation <= tail(1000, 10**6) + dt * dt / 4.0 + 1e-10


def test_first_interval_includes_transient() -> None:
    # first-order loop from rest: C(t) = C_ss(t) - C_ss(0) exp(-a t); the method's transient
    # third is C_ss(0) exp(-a t), here evaluated from 2000 harmonics (tail < 1e-8 rad)
    p = example_profile()
    a, dt = 15.0, 1e-3
    T = first_order_loop(a)
    t, y = _simulate_first_order(p, p.l, a, 3, dt)
    cmp = compare_with_simulation(p, p.l, T, t, y, n_terms=2000, n_tail=2000)
    h = harmonic_errors(p.coefficients(2000), p.l, T)
    tt = t[t <= p.l]
    c_ss = response_series(h, tt)
    c0 = float(response_series(h, np.array([0.0]))[0])
    expected = np.max(np.abs(p(tt) - (c_ss - c0 * np.exp(-a * tt))))
    assert cmp.first_interval_max_error is not None
    assert cmp.first_interval_max_error == pytest.approx(expected, abs=1e-8)


def test_ramp_spec_is_honest_and_json() -> None:
    spec = tracking_spec(lambda t: t, L, 0.01, first_order_loop(50.0), nu_max=50)
    assert spec.nu is None and not spec.meets_spec and spec.n_eval == 50
    assert 'no nu exists' in spec.nu_reason
    d = spec.to_dict()
    assert d['nu'] is None and isinstance(d['b'], list) and len(d['b']) == 50
    json.dumps(d, allow_nan=False)
    ok = tracking_spec(example_profile(), 2.0, 0.03, first_order_loop(1000.0)).to_dict()
    assert ok['meets_spec'] is True and isinstance(ok['nu'], int)
    json.loads(json.dumps(ok, allow_nan=False))


def test_validation() -> None:
    with pytest.raises(ConfigError, match='shape'):
        harmonic_errors(np.ones(3), L, lambda w: np.ones(2, dtype=np.complex128))
    t = np.linspace(0.0, 3.0, 31)
    with pytest.raises(ConfigError, match='period'):
        compare_with_simulation(parabola, L, unity, t, t, n_terms=3)
    with pytest.raises(ConfigError, match="'a'"):
        first_order_loop(-1.0)
