"""Tests of servo_ros.core.fourier (Han 1999 eq. (1)-(2), (10)-(12))."""

from __future__ import annotations

import math

import numpy as np
import pytest

from servo_ros.core.fourier import (
    SampledProfile,
    error_floor,
    example_profile,
    odd_extension,
    partial_sum,
    sine_coefficients,
    sine_series,
    truncation_order,
)
from servo_ros.errors import ConfigError

L = 2.0
W = math.pi / L
N40 = np.arange(1, 41, dtype=np.float64)


def parabola(t: np.ndarray) -> np.ndarray:
    return t * (L - t)


def parabola_b(n: np.ndarray) -> np.ndarray:
    # classical: t (l - t) = sum_{N odd} 8 l^2 / (pi^3 N^3) sin(N pi t / l)
    return np.where(n % 2 == 1, 8.0 * L**2 / (math.pi**3 * n**3), 0.0)


def test_parabola_coefficients_closed_form() -> None:
    b = sine_coefficients(parabola, L, 40)
    assert np.max(np.abs(b - parabola_b(N40))) <= 1e-12 * L**2


def test_pure_sine_has_one_coefficient() -> None:
    b = sine_coefficients(lambda t: 0.3 * np.sin(3 * W * t), L, 12)
    expected = np.zeros(12)
    expected[2] = 0.3
    assert np.max(np.abs(b - expected)) <= 1e-14


def test_triangle_exact_closed_form_and_quadrature() -> None:
    tri = SampledProfile(np.array([0.0, 1.0, 2.0]), np.array([0.0, 1.0, 0.0]))
    exact = sine_coefficients(tri, L, 40)
    # triangle of height 1 with apex at l/2: b_N = 8 sin(N pi / 2) / (pi N)^2
    closed = 8.0 * np.sin(N40 * math.pi / 2.0) / (math.pi * N40) ** 2
    assert np.max(np.abs(exact - closed)) <= 1e-14
    # quadrature of the same triangle as a callable; 64 panels put the kink on an edge
    quad = sine_coefficients(lambda t: 1.0 - np.abs(t - 1.0), L, 40)
    assert np.max(np.abs(exact - quad)) <= 1e-10


def test_sampled_exact_equals_quadrature_of_interpolant() -> None:
    t = np.linspace(0.0, L, 301)
    prof = SampledProfile(t, np.sin(W * t) + 0.2 * t * (L - t) ** 2)
    exact = sine_coefficients(prof, L, 150)
    quad = sine_coefficients(prof, L, 150, breakpoints=tuple(t))
    assert np.max(np.abs(exact - quad)) <= 1e-10


def test_sampled_parabola_converges_to_closed_form() -> None:
    # |b_N(interp) - b_N| <= (2/l) int |R - R_h| <= 2 max |R - R_h| <= 2 h^2/8 max|R''| = h^2/2
    for n_seg in (10, 100, 1000):
        t = np.linspace(0.0, L, n_seg + 1)
        b = sine_coefficients(SampledProfile(t, parabola(t)), L, 40)
        h = L / n_seg
        assert np.max(np.abs(b - parabola_b(N40))) <= h * h / 2.0


def test_sampled_jumps_closed_form() -> None:
    # constant 1: square wave, b_N = 4/(pi N) for odd N
    const = SampledProfile(np.array([0.0, L]), np.array([1.0, 1.0]))
    b = sine_coefficients(const, L, 40)
    assert np.max(np.abs(b - np.where(N40 % 2 == 1, 4.0 / (math.pi * N40), 0.0))) <= 1e-14
    # unit step at t = 1: b_N = (2/l) int_1^2 sin(N w t) dt = 2 (cos(N pi/2) - cos(N pi)) / (N pi)
    step = SampledProfile(np.array([0.0, 1.0, 1.0, L]), np.array([0.0, 0.0, 1.0, 1.0]))
    b = sine_coefficients(step, L, 40)
    closed = 2.0 * (np.cos(N40 * math.pi / 2.0) - np.cos(N40 * math.pi)) / (N40 * math.pi)
    assert np.max(np.abs(b - closed)) <= 1e-14
    assert step(np.array([1.0]))[0] == 1.0  # right-continuous at the jump


def test_bump_closed_form_and_shape() -> None:
    p = example_profile()
    amp = math.radians(1.0)
    assert p.l == 2.0
    assert p(np.array([0.0, p.l]))[0] == 0.0 and abs(p(np.array([p.l]))[0]) <= 1e-18
    assert p(np.array([2.0 * p.l / 3.0]))[0] == pytest.approx(amp, rel=1e-14)
    quad = sine_coefficients(p, p.l, 300)
    assert np.max(np.abs(quad - p.coefficients(300))) <= 1e-12 * amp


def test_partial_sum_and_phases() -> None:
    t = np.linspace(-3.0, 7.0, 501)
    a = np.array([0.5, -0.2, 0.1])
    ph = np.array([0.3, -1.0, 2.0])
    direct = sum(a[i] * np.sin((i + 1) * W * t + ph[i]) for i in range(3))
    assert np.max(np.abs(sine_series(a, L, t, phases=ph) - direct)) <= 1e-14
    ends = partial_sum(parabola_b(N40), L, np.array([0.0, L]))
    assert np.max(np.abs(ends)) <= 1e-13  # every s_nu vanishes at 0 and l


def test_odd_extension_is_odd_periodic() -> None:
    p = example_profile()
    t = np.linspace(0.0, p.l, 201)
    assert np.array_equal(odd_extension(p, p.l, t[1:]), p(t[1:]))
    for shift in (-2, 1, 3):
        ext = odd_extension(p, p.l, t + shift * 2.0 * p.l)
        assert np.max(np.abs(ext - odd_extension(p, p.l, t))) <= 1e-15
    assert np.max(np.abs(odd_extension(p, p.l, -t) + odd_extension(p, p.l, t))) <= 1e-15
    # the extension is what the series converges to, also outside [0, l]
    tt = np.linspace(-5.0, 9.0, 301)
    series = partial_sum(p.coefficients(4000), p.l, tt)
    # tail bound: sum_{N>4000} 81 A/(pi N)^3 <= 81 A / (2 pi^3 4000^2)
    tail = 81.0 * p.amplitude / (2.0 * math.pi**3 * 4000.0**2)
    assert np.max(np.abs(series - odd_extension(p, p.l, tt))) <= tail + 1e-15


def test_truncation_order_minimal_for_bump() -> None:
    p = example_profile()
    res = truncation_order(p, p.l, 0.01)
    assert res.nu is not None and res.uniform and res.floor == 0.0
    assert res.rmax == pytest.approx(p.amplitude, rel=1e-6)  # grid misses the peak slightly
    assert res.tolerance == pytest.approx(0.01 * res.rmax / 3.0, rel=1e-15)
    assert res.errors[res.nu - 1] <= res.tolerance < res.errors[res.nu - 2]
    assert np.all(res.errors[: res.nu - 1] > res.tolerance)  # "smallest" nu
    assert res.omega_s == pytest.approx(res.nu * math.pi / p.l, rel=1e-15)
    # independent check on a finer grid with the closed-form coefficients
    t = np.linspace(0.0, p.l, 40001)
    b = p.coefficients(res.nu)
    err_nu = np.max(np.abs(p(t) - partial_sum(b, p.l, t)))
    err_prev = np.max(np.abs(p(t) - partial_sum(b[:-1], p.l, t)))
    assert err_prev > res.tolerance
    assert err_nu == pytest.approx(res.sup_error, rel=1e-3)


def test_ramp_has_no_truncation_order() -> None:
    res = truncation_order(lambda t: t, L, 0.01, nu_max=200, margin=0.2)
    assert res.nu is None and not res.uniform and res.omega_s is None
    assert 'no nu exists' in res.reason and 'R(l)' in res.reason
    assert res.floor == L  # s_nu(l) = 0, R(l) = l
    assert np.all(res.errors >= L * (1.0 - 1e-12))
    # away from t = l the series converges: remainder of sum (-1)^(N+1) (2l/(pi N)) sin(N w t)
    # is <= (2l/pi) / ((nu+1) sin(pi m / (2l))) by Abel summation
    bound = (2.0 * L / math.pi) / (201.0 * math.sin(math.pi * 0.2 / (2.0 * L)))
    assert res.sup_error_interior is not None and res.sup_error_interior <= bound


def test_step_and_interior_jump_have_no_truncation_order() -> None:
    step = truncation_order(lambda t: np.ones_like(t), L, 0.05)
    assert step.nu is None and step.floor == 1.0
    pulse = SampledProfile(
        np.array([0.0, 0.6, 0.6, 1.4, 1.4, L]), np.array([0.0, 0.0, 1.0, 1.0, 0.0, 0.0])
    )
    res = truncation_order(pulse, L, 0.05)
    assert res.nu is None and res.floor == 0.5  # half of the unit jump
    assert error_floor(pulse, L) == 0.5
    assert np.all(res.errors >= 0.5 * (1.0 - 1e-12))


def test_small_endpoint_offset_is_flagged() -> None:
    p = example_profile()
    off = 1e-7  # well below eps_r Rmax / 3 = 5.8e-5 rad
    res = truncation_order(lambda t: p(t) + off, p.l, 0.01)
    assert not res.uniform and res.floor == pytest.approx(off, rel=1e-9)
    assert np.all(res.errors >= off * (1.0 - 1e-9))  # the floor holds for every nu
    assert res.nu is not None and 'non-uniformly' in res.reason


def test_validation() -> None:
    tri = SampledProfile(np.array([0.0, 1.0, 2.0]), np.array([0.0, 1.0, 0.0]))
    with pytest.raises(ConfigError, match='last sample time'):
        sine_coefficients(tri, 3.0, 5)
    with pytest.raises(ConfigError, match='non-decreasing'):
        SampledProfile(np.array([0.0, 2.0, 1.0]), np.zeros(3))
    with pytest.raises(ConfigError, match='at most twice'):
        SampledProfile(np.array([0.0, 1.0, 1.0, 1.0, 2.0]), np.zeros(5))
    with pytest.raises(ConfigError, match='eps_r'):
        truncation_order(parabola, L, 0.0)
    with pytest.raises(ConfigError, match='identically zero'):
        truncation_order(np.zeros_like, L, 0.1)
    with pytest.raises(ConfigError, match='shape'):
        sine_coefficients(lambda t: np.zeros(3), L, 5)
